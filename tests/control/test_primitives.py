"""Primitive planners: closed-form path lengths, geometry invariants, independent slerp."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tacdex.control.placements import (
    FACES,
    Box,
    PlanarPose,
    down_face,
    face_axis,
    face_rotation,
)
from tacdex.control.primitives import (
    dubins_path,
    grasp_plan,
    pivot_plan,
    pivot_result,
    pull_plan,
    push_path,
    push_plan,
)
from tacdex.control.primitives.pivot import PIVOT_DIRECTIONS, pivot_direction
from tacdex.control.primitives.push import (
    GENTLEST_RADIUS_M,
    LOOP_EXTRA_M,
    LOOP_FACTOR,
    PAD_HALF_WIDTH_M,
    PAD_MARGIN_M,
    RADIUS_STEPS,
    corner_friction_wrench,
    pad_reaches,
    plan_palm_offset_m,
    push_line_offset_m,
    push_palm_offset_m,
)
from tacdex.control.primitives.trajectory import PrimitivePlan, matrix_from_quat, quat_from_matrix
from tacdex.errors import ConfigError, InputError

R = 0.125
BOX = Box((0.09, 0.143, 0.052), 0.1)


def _vertices(box: Box, x_wo: np.ndarray) -> np.ndarray:
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    local = 0.5 * signs * np.asarray(box.size_m)
    return local @ x_wo[:3, :3].T + x_wo[:3, 3]


def test_quaternion_helpers_match_scipy() -> None:
    rots = Rotation.random(50, random_state=np.random.default_rng(0).integers(1 << 31))
    for r in rots:
        q = quat_from_matrix(r.as_matrix())
        ref = r.as_quat()
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-9
        np.testing.assert_allclose(matrix_from_quat(q), r.as_matrix(), atol=1e-12)


@pytest.mark.parametrize(
    ("goal", "length"),
    [
        ((1.0, 0.0, 0.0), 1.0),  # straight line
        ((R, R, math.pi / 2), math.pi * R / 2),  # quarter circle to the left
        ((R, -R, -math.pi / 2), math.pi * R / 2),  # quarter circle to the right
        ((0.0, 2 * R, math.pi), math.pi * R),  # U-turn
        ((0.0, -2 * R, -math.pi), math.pi * R),  # U-turn to the right
        ((0.0, 0.0, 0.0), 0.0),  # already there
        ((R + 0.3, R, math.pi / 2), math.pi * R / 2 + 0.3),  # straight then quarter turn
    ],
)
def test_dubins_closed_form_lengths(goal, length) -> None:
    path = dubins_path((0.0, 0.0, 0.0), goal, R)
    assert math.isclose(path.length_m, length, rel_tol=1e-9, abs_tol=1e-12)


def test_dubins_paths_end_at_goal_respect_curvature_and_reverse_symmetry() -> None:
    rng = np.random.default_rng(1)
    for _ in range(40):
        s = (*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
        g = (*rng.uniform(-0.5, 0.5, 2), rng.uniform(-math.pi, math.pi))
        path = dubins_path(s, g, R)
        pts = path.sample(0.0075)
        np.testing.assert_allclose(pts[0], s, atol=1e-12)
        assert np.hypot(*(pts[-1, :2] - g[:2])) < 1e-6
        assert abs(math.remainder(pts[-1, 2] - g[2], 2 * math.pi)) < 1e-6
        step = np.hypot(*np.diff(pts[:, :2], axis=0).T)
        assert step.max() <= 0.0075 + 1e-9
        dth = np.abs(np.diff(pts[:, 2]))
        arc = path.length_m / (len(pts) - 1)
        assert dth.max() <= arc / R + 1e-9  # curvature never exceeds 1/R
        assert path.length_m >= math.hypot(g[0] - s[0], g[1] - s[1]) - 1e-12
        back = dubins_path((g[0], g[1], g[2] + math.pi), (s[0], s[1], s[2] + math.pi), R)
        assert math.isclose(back.length_m, path.length_m, rel_tol=1e-9)


def test_corner_friction_wrench_closed_forms() -> None:
    a, b = 0.045, 0.0715
    # pure translation: the whole friction opposes the motion, no moment
    np.testing.assert_allclose(corner_friction_wrench(a, b, 0.0), [-1.0, 0.0, 0.0], atol=1e-15)
    # a spin about the centre (the yaw rate dominates): no net force, moment -mu m g c with
    # c the corners' distance from the centre
    w = corner_friction_wrench(a, b, 1e12)
    np.testing.assert_allclose(w, [0.0, 0.0, -math.hypot(a, b)], atol=1e-9)
    # a turn: no side force (the box is symmetric), a moment resisting the turn, growing with
    # the curvature; a left turn needs the push on the right of the face centre
    prev = 0.0
    for radius in (1.0, 0.5, 0.2, 0.125):
        _, f_y, m_z = corner_friction_wrench(a, b, 1.0 / radius)
        assert abs(f_y) < 1e-15 and m_z < prev
        prev = m_z
    size = (2 * a, 2 * b, 0.05)
    assert push_line_offset_m(size, 0.125) < push_line_offset_m(size, 0.2) < 0.0
    assert push_line_offset_m(size, -0.2) == pytest.approx(-push_line_offset_m(size, 0.2))


def test_push_path_takes_the_gentlest_turn_that_does_not_loop() -> None:
    s, g = (0.0, 0.0, 0.0), (0.10, 0.02, math.radians(15.0))  # the default push task
    path = push_path(s, g)
    assert R < path.radius_m <= GENTLEST_RADIUS_M
    dist = math.hypot(g[0] - s[0], g[1] - s[1])
    assert path.length_m <= LOOP_FACTOR * dist + LOOP_EXTRA_M
    # every gentler radius of the ladder loops back on this task
    radii = np.geomspace(GENTLEST_RADIUS_M, R, RADIUS_STEPS)
    for r in radii[radii > path.radius_m + 1e-12]:
        assert dubins_path(s, g, float(r)).length_m > LOOP_FACTOR * dist + LOOP_EXTRA_M
    # no gentler radius allowed: the plain shortest path of the turning radius
    assert push_path(s, g, R, R).length_m == dubins_path(s, g, R).length_m
    # a goal only reachable by looping keeps the turning radius
    back = (0.0, 0.05, math.pi)
    assert push_path(s, back).radius_m == R
    with pytest.raises(ConfigError):
        push_path(s, g, R, float("nan"))


def test_push_plan_samples_and_palm_behind_the_box() -> None:
    start, goal = PlanarPose(0.0, 0.0, 0.2, 0), PlanarPose(0.4, 0.1, -0.3, 0)
    plan = push_plan(BOX, start, goal)
    path = push_path((0.0, 0.0, 0.2), (0.4, 0.1, -0.3))
    assert len(plan) == math.ceil(path.length_m / 0.0075 - 1e-9) + 1
    np.testing.assert_allclose(plan.object.matrices()[-1], goal.matrix(BOX), atol=1e-6)
    rel = plan.palm_in_object(0)
    np.testing.assert_allclose(rel, np.repeat(rel[:1], len(plan), 0), atol=1e-9)
    # palm on the -x face, across it where the path's turns need it, z axis along body +x
    offset = push_palm_offset_m(path, BOX.size_m)
    assert offset != 0.0 and plan_palm_offset_m(plan) == pytest.approx(offset, abs=1e-12)
    np.testing.assert_allclose(rel[0, :3, 3], [-BOX.size_m[0] / 2, offset, 0.0], atol=1e-12)
    np.testing.assert_allclose(rel[0, :3, 2], [1.0, 0.0, 0.0], atol=1e-12)
    # a given offset is kept (0: the face centre), one off the face is refused
    centred = push_plan(BOX, start, goal, palm_offset_m=0.0).palm_in_object(0)
    np.testing.assert_allclose(centred[0, :3, 3], [-BOX.size_m[0] / 2, 0.0, 0.0], atol=1e-12)
    with pytest.raises(ConfigError):
        push_plan(BOX, start, goal, palm_offset_m=BOX.size_m[1] / 2)
    with pytest.raises(ConfigError):
        push_plan(BOX, start, PlanarPose(0.4, 0.1, 0.0, 1))


def test_push_palm_sits_where_the_turns_need_the_push_line() -> None:
    size = BOX.size_m
    limit = PAD_HALF_WIDTH_M - PAD_MARGIN_M
    # a straight push needs no moment: the face centre
    assert push_palm_offset_m(dubins_path((0, 0, 0), (0.2, 0, 0), 0.3), size) == 0.0
    # turns one way only: the push line that turn needs (right of centre on a left turn),
    # within the pad's reach of the centre line; the mirror image turns the other way
    left = dubins_path((0, 0, 0), (0.3, 0.15, 1.0), 0.3)
    assert left.word == "LSL" and min(left.segments_m[0], left.segments_m[2]) > 0
    need = push_line_offset_m(size, 0.3)
    assert -limit < need < 0
    assert push_palm_offset_m(left, size) == pytest.approx(need, rel=1e-12)
    right = dubins_path((0, 0, 0), (0.3, -0.15, -1.0), 0.3)
    assert push_palm_offset_m(right, size) == pytest.approx(-need, rel=1e-12)
    # tighter turns need more than the pad reaches: held inside it
    tight = dubins_path((0, 0, 0), (0.3, 0.15, 1.0), 0.125)
    assert push_line_offset_m(size, 0.125) < -limit
    assert push_palm_offset_m(tight, size) == pytest.approx(-limit, rel=1e-12)
    # an S-bend: the mean of its arcs' needs, weighted by their turn angles (by hand)
    s_bend = dubins_path((0, 0, 0), (0.3, 0.02, 0.0), 0.3)
    a1, _, a3 = s_bend.segments_m
    assert s_bend.word in ("LSR", "RSL") and a1 > 0 and a3 > 0
    sign = 1.0 if s_bend.word == "LSR" else -1.0
    by_hand = sign * need * (a1 - a3) / (a1 + a3)
    assert push_palm_offset_m(s_bend, size, 1.0, 0.0) == pytest.approx(by_hand, rel=1e-12)
    # the pad reaches a turn's push line within its half-width of the palm's centre
    assert pad_reaches(left, size, push_palm_offset_m(left, size))
    tight_need = push_line_offset_m(size, 0.125)
    assert not pad_reaches(tight, size, 0.0)
    assert pad_reaches(tight, size, tight_need + 0.5 * PAD_HALF_WIDTH_M)
    assert pad_reaches(dubins_path((0, 0, 0), (0.2, 0, 0), 0.3), size, 0.0)
    for bad in ({"pad_half_width_m": 0.0}, {"margin_m": 2 * PAD_HALF_WIDTH_M}):
        with pytest.raises(ConfigError):
            push_palm_offset_m(left, size, **bad)


def test_pull_plan_is_linear_plus_slerp() -> None:
    start, goal = PlanarPose(0.0, 0.0, 0.0, 2), PlanarPose(0.3, -0.2, 1.2, 2)
    plan = pull_plan(BOX, start, goal)
    dist = math.hypot(0.3, 0.2)
    assert len(plan) == 1 + math.ceil(125 * dist)
    pos = plan.object.positions_m
    step = np.diff(pos, axis=0)
    np.testing.assert_allclose(step, np.repeat(step[:1], len(step), 0), atol=1e-12)
    np.testing.assert_allclose(step.sum(0), goal.position(BOX) - start.position(BOX), atol=1e-12)
    key = Rotation.from_matrix([start.rotation(), goal.rotation()])
    ref = Slerp([0.0, 1.0], key)(np.linspace(0, 1, len(plan))).as_matrix()
    np.testing.assert_allclose(plan.object.rotations(), ref, atol=1e-9)
    rel = plan.palm_in_object(0)
    np.testing.assert_allclose(rel, np.repeat(rel[:1], len(plan), 0), atol=1e-9)
    top = plan.palms[0].positions_m[:, 2] - pos[:, 2]
    np.testing.assert_allclose(top, BOX.height_on(2) / 2)
    np.testing.assert_allclose(
        plan.palms[0].rotations()[:, :, 2], [[0, 0, -1]] * len(plan), atol=1e-12
    )


@pytest.mark.parametrize("face", range(6))
def test_placements_put_the_face_down(face: int) -> None:
    axis, sign = face_axis(face)
    normal = np.zeros(3)
    normal[axis] = sign
    np.testing.assert_allclose(face_rotation(face) @ normal, [0, 0, -1], atol=1e-12)
    pose = PlanarPose(0.1, -0.2, 0.7, face)
    assert down_face(pose.rotation()) == face
    back = PlanarPose.from_rotation(0.1, -0.2, pose.rotation())
    assert back.face == face and math.isclose(back.yaw_rad, 0.7, abs_tol=1e-12)
    assert math.isclose(_vertices(BOX, pose.matrix(BOX))[:, 2].min(), 0.0, abs_tol=1e-12)


@pytest.mark.parametrize("direction", PIVOT_DIRECTIONS)
@pytest.mark.parametrize("face", [0, 3, 4])
def test_pivot_keeps_the_edge_on_the_table(direction: str, face: int) -> None:
    start = PlanarPose(0.05, 0.02, 0.4, face)
    plan = pivot_plan(BOX, start, direction)
    verts = np.array([_vertices(BOX, m) for m in plan.object.matrices()])
    assert verts[:, :, 2].min() >= -1e-9  # never through the table
    on_edge = np.flatnonzero(np.all(np.abs(verts[:, :, 2]) < 1e-9, axis=0))
    assert len(on_edge) == 2  # exactly the pivot edge touches all along
    np.testing.assert_allclose(
        verts[:, on_edge], np.repeat(verts[:1, on_edge], len(plan), 0), atol=1e-9
    )
    end = pivot_result(BOX, start, direction)
    np.testing.assert_allclose(plan.object.matrices()[-1], end.matrix(BOX), atol=1e-9)
    assert face_axis(end.face)[0] != face_axis(face)[0]  # an adjacent face is now down
    for j in range(2):
        rel = plan.palm_in_object(j)
        np.testing.assert_allclose(rel, np.repeat(rel[:1], len(plan), 0), atol=1e-9)
        # the palm origin lies on a box face and its z axis is that face's inward normal
        p, z = rel[0, :3, 3], rel[0, :3, 2]
        k = int(np.argmax(np.abs(z)))
        assert math.isclose(abs(z[k]), 1.0, abs_tol=1e-12)
        assert math.isclose(p[k], -np.sign(z[k]) * BOX.size_m[k] / 2, abs_tol=1e-12)


def test_grasp_lifts_moves_and_places() -> None:
    start, goal = PlanarPose(0.0, 0.0, 0.0, 0), PlanarPose(0.2, 0.1, 1.0, 1)  # flip over
    plan = grasp_plan(BOX, start, goal, axis=0)
    assert np.all(np.diff(plan.phase) >= 0) and set(plan.phase.tolist()) == {0, 1, 2, 3, 4}
    np.testing.assert_allclose(plan.object.matrices()[0], start.matrix(BOX), atol=1e-9)
    np.testing.assert_allclose(plan.object.matrices()[-1], goal.matrix(BOX), atol=1e-9)
    z = plan.object.positions_m[:, 2]
    assert math.isclose(z.max() - BOX.height_on(0) / 2, 0.05, rel_tol=1e-9)
    held = (plan.phase >= 1) & (plan.phase <= 3)
    for j, sign in ((0, -1.0), (1, 1.0)):
        rel = plan.palm_in_object(j)
        np.testing.assert_allclose(rel[held], np.repeat(rel[held][:1], held.sum(), 0), atol=1e-9)
        np.testing.assert_allclose(
            rel[held][0, :3, 3], [sign * BOX.size_m[0] / 2, 0, 0], atol=1e-12
        )
        gap = np.abs(rel[:, 0, 3]) - BOX.size_m[0] / 2
        assert math.isclose(gap[0], 0.02, abs_tol=1e-12)
        assert math.isclose(gap[-1], 0.02, abs_tol=1e-12)
        # the grasp axis stays horizontal at pick and place: palms never under the box
        assert abs(plan.palms[j].rotations()[0][2, 2]) < 1e-9
        assert abs(plan.palms[j].rotations()[-1][2, 2]) < 1e-9
    with pytest.raises(ConfigError):
        grasp_plan(BOX, start, goal, axis=2)  # z is vertical on both placements


def test_faces_names_and_ids() -> None:
    assert len(FACES) == 6 and len(set(FACES)) == 6
    with pytest.raises(ConfigError):
        PlanarPose(0.0, 0.0, 0.0, 6)
    with pytest.raises(ConfigError):
        PlanarPose(0.0, 0.0, 0.0, "top")
    with pytest.raises(ConfigError):
        Box((0.09, 0.0, 0.05))


@pytest.mark.parametrize("ahead", [0.008, -0.008])
@pytest.mark.parametrize("direction", ["+x", "-y"])
def test_pivot_onto_a_goal_pushes_along_flat_and_turns_the_edge_in_place(
    direction: str, ahead: float
) -> None:
    """With a goal, the part of its shift along the tipping direction is pushed flat on a
    face, in steps of at most 1 mm: a goal ahead of where a pure pivot lands first (phase
    0, on the start face), a goal behind last (phase 2, on the face it lands on). In between
    the box turns about its bottom edge (phase 1), which stays on the table, keeps its
    length, slides across and turns in equal steps, and no longer moves along the tipping
    direction; the plan starts at the start and ends exactly on the goal."""
    start = PlanarPose(0.05, 0.02, 0.4, 0)
    land = pivot_result(BOX, start, direction)
    d = pivot_direction(start, direction)[:2]
    across = np.array([-d[1], d[0]])
    x, y = np.array([land.x_m, land.y_m]) + ahead * d + 0.005 * across
    goal = PlanarPose(float(x), float(y), land.yaw_rad + 0.06, land.face)
    plan = pivot_plan(BOX, start, direction, goal=goal)
    X = plan.object.matrices()
    np.testing.assert_allclose(X[0], start.matrix(BOX), atol=1e-9)
    np.testing.assert_allclose(X[-1], goal.matrix(BOX), atol=1e-9)
    assert np.all(np.diff(plan.phase) >= 0) and set(plan.phase.tolist()) <= {0, 1, 2}
    verts = np.array([_vertices(BOX, m) for m in X])
    assert verts[:, :, 2].min() >= -1e-9  # never through the table
    turn = plan.phase == 1
    for phase, sign in ((0, 1.0), (2, -1.0)):
        flat = np.flatnonzero(plan.phase == phase)
        assert (len(flat) > 0) == (sign * ahead > 0)  # a push only towards the goal's side
        if not len(flat):
            continue
        # pushing: a whole face on the table, straight along the tipping direction, towards
        # the goal, at most 1 mm a step, not turning
        assert np.all(np.count_nonzero(np.abs(verts[flat, :, 2]) < 1e-9, axis=1) == 4)
        span = np.r_[flat, flat[-1] + 1] if phase == 0 else np.r_[flat[0] - 1, flat]
        moves = np.diff(X[span, :3, 3], axis=0)
        assert np.linalg.norm(moves, axis=1).max() <= 1e-3 + 1e-12
        np.testing.assert_allclose(moves[:, :2] @ across, 0.0, atol=1e-12)
        assert np.all(sign * (moves[:, :2] @ d) > 0.0)
        np.testing.assert_allclose(X[span, :3, :3], np.repeat(X[span[:1], :3, :3], len(span), 0))
    # turning: the same edge touches the table all along, keeps its length, moves steadily
    on_edge = np.flatnonzero(np.all(np.abs(verts[turn, :, 2]) < 1e-9, axis=0))
    assert len(on_edge) == 2
    length = np.linalg.norm(verts[turn][:, on_edge[0]] - verts[turn][:, on_edge[1]], axis=1)
    np.testing.assert_allclose(length, length[0], atol=1e-12)
    mid = verts[turn][:, on_edge].mean(axis=1)
    steps = np.linalg.norm(np.diff(mid, axis=0), axis=1)
    np.testing.assert_allclose(steps, steps.mean(), rtol=1e-6)
    # the edge does not move along the tipping direction while it turns: the pushes do that
    assert float((mid[-1] - mid[0])[:2] @ d) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ConfigError, match="goal"):
        pivot_plan(BOX, start, direction, goal=start)  # not on the face it lands on


@pytest.mark.parametrize("ahead", [0.008, -0.008])
def test_pivot_onset_is_the_first_part_of_the_turn_only(ahead: float) -> None:
    """The rear palm's onset press (the plan's ``full_press``, read along the timeline as
    the loop does) covers the turn while the box is tilted less than ``PIVOT_ONSET_RAD``
    from its start, never the pushes flat on a face before or after it, and never the top
    palm."""
    from tacdex.control.primitives.pivot import PIVOT_ONSET_RAD
    from tacdex.control.timeline import Timeline, slice_plan

    start = PlanarPose(0.05, 0.02, 0.4, 0)
    land = pivot_result(BOX, start, "+x")
    d = pivot_direction(start, "+x")[:2]
    x, y = np.array([land.x_m, land.y_m]) + ahead * d
    plan = pivot_plan(
        BOX, start, "+x", goal=PlanarPose(float(x), float(y), land.yaw_rad, land.face)
    )
    tl = Timeline(plan, 0.04, 0.8)
    up0 = start.rotation()[:, 2]  # the start's up axis, in the world
    times = np.linspace(0.0, tl.duration_s, 2001)
    press = np.array([tl.full_press_at(float(s)) for s in times])
    assert not press[:, 1].any()
    onset = press[:, 0]
    tilt = np.array([math.acos(np.clip(tl.object(float(s))[:3, :3] @ [0, 0, 1] @ up0, -1, 1))
                     for s in times])  # fmt: skip
    phase = np.array([tl.phase_at(float(s)) for s in times])
    assert not onset[phase != 1].any() and onset.any()
    np.testing.assert_array_equal(onset[phase == 1], tilt[phase == 1] < PIVOT_ONSET_RAD)
    # one interval, from the start of the turn to 20 deg of tilt
    assert np.all(np.diff(np.flatnonzero(onset)) == 1)
    assert tilt[onset].min() < 1e-9
    assert PIVOT_ONSET_RAD - math.radians(0.5) < tilt[onset].max() < PIVOT_ONSET_RAD
    # a slice of the plan keeps its samples' press (the loop runs on slices of plans)
    cut = slice_plan(plan, slice(3, len(plan)))
    np.testing.assert_array_equal(cut.full_press, plan.full_press[3:])
    with pytest.raises(InputError, match="full_press"):
        PrimitivePlan("pivot", plan.object, plan.palms, plan.phase, plan.full_press[:, :1])
