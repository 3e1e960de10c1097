"""The live loop's two rates, its fast pose maths, and the pull's re-touch after sizing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tacdex.control.execution import ExecutionConfig, execute
from tacdex.control.placements import Box, PlanarPose
from tacdex.control.primitives import pull_plan
from tacdex.control.primitives.push import plan_palm_offset_m
from tacdex.control.tasks import Task, default_task
from tacdex.control.timeline import Timeline, contact_span, slice_plan
from tacdex.sim.palm_world import PalmWorld, PalmWorldConfig, _pos_quat

BOX = Box()


def test_timeline_matches_scipy_slerp_and_linear_positions():
    for primitive in ("pull", "pivot", "grasp"):
        task = default_task(primitive)
        tl = Timeline(slice_plan(task.plan, contact_span(task.plan)), 0.04, 0.8)
        for j, mats in enumerate([tl.objs, *tl.palms]):
            ref = Slerp(tl.t, Rotation.from_matrix(mats[:, :3, :3]))
            for t in np.linspace(-0.05, tl.duration_s + 0.05, 41):
                X = tl.object(t) if j == 0 else tl.palm(j - 1, t)
                tc = min(max(t, 0.0), tl.duration_s)
                np.testing.assert_allclose(X[:3, :3], ref([tc]).as_matrix()[0], atol=1e-12)
                p = [np.interp(tc, tl.t, mats[:, k, 3]) for k in range(3)]
                np.testing.assert_allclose(X[:3, 3], p, atol=1e-12)


def test_pose_quaternions_and_measured_poses_match_scipy():
    rng = np.random.default_rng(4)
    mats = Rotation.random(300, random_state=5).as_matrix()
    flips = [np.diag(v) for v in ([1.0, -1, -1], [-1.0, 1, -1], [-1.0, -1, 1])]
    for R in [*mats, *flips]:
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = rng.normal(size=3)
        pos, quat = _pos_quat(X)
        np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), R, atol=1e-12)
        np.testing.assert_allclose(pos, X[:3, 3])
    from tacdex.sim.pybullet_sensor import body_pose

    with PalmWorld(PalmWorldConfig(image_noise=False)) as world:
        world.step(10)
        np.testing.assert_allclose(world.box_pose(), body_pose(world.client, world.box), atol=1e-12)
        np.testing.assert_allclose(world.palm_pose(1), world.palms[1].sensor.X_WS(), atol=1e-12)


def _short_pull(box_scale: float, feedback: str, hook=None):
    start, goal = PlanarPose(0.0, 0.0, 0.0, 0), PlanarPose(0.008, 0.0, 0.0, 0)
    task = Task("pull", BOX, start, goal, pull_plan(BOX, start, goal))
    true_box = Box(tuple(v * box_scale for v in BOX.size_m), BOX.mass_kg)
    cfg = PalmWorldConfig(box_size_m=true_box.size_m, seed=2)
    with PalmWorld(cfg, X_WO=start.matrix(true_box)) as world:
        world.step(24)
        steps0 = world.steps
        result = execute(world, task, ExecutionConfig(feedback=feedback), hook=hook)
        return result, world.steps - steps0, cfg


def test_control_ticks_run_at_the_physics_rate_and_frames_at_the_sensor_rate():
    from threadpoolctl import threadpool_info

    def blas_threads() -> set[int]:
        return {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}

    seen: set[int] = set()
    before = blas_threads()
    r, steps, cfg = _short_pull(1.0, "oracle", hook=lambda d: seen.update(blas_threads()))
    assert seen == {1} and blas_threads() == before  # one BLAS thread in the loop only
    assert r.success
    # one control tick per physics step; a sensor frame every physics_hz / sensor_hz ticks
    assert r.ticks == steps
    assert abs(r.frames - r.ticks * cfg.sensor_hz / cfg.physics_hz) <= 1.0
    assert math.isclose(r.sim_time_s, steps / cfg.physics_hz)
    out = r.as_json()
    assert out["frames"] == r.frames and out["loop_hz"] > 0 and out["frame_hz"] > 0
    frac = out["time_fraction"]
    assert set(frac) == {"render", "estimate", "belief", "qp", "physics", "other"}
    assert all(v >= 0.0 for v in frac.values())
    assert math.isclose(sum(frac.values()), 1.0, abs_tol=1e-3)
    assert frac["estimate"] == 0.0 and frac["render"] > 0.0  # oracle mode runs no estimator


def test_pull_retouches_a_larger_box_and_then_sees_its_corner():
    # the box is 15 % larger than the robot believes: the first touch measures its height,
    # the palm backs off, moves to where the larger box's corner is in view, touches again
    r, _, _ = _short_pull(1.15, "tactile")
    assert r.counts.get("retouch") == 1
    assert r.success
    assert r.pose_est_err_m < 0.002


def test_pull_on_the_nominal_box_needs_no_retouch():
    r, _, _ = _short_pull(1.0, "tactile")
    assert "retouch" not in r.counts  # the believed box's corner is already in view
    assert r.success


def test_probing_touch_locates_a_shifted_yawed_box():
    from dataclasses import replace

    from tacdex.control.replanning import PROBE_CONFIG, probe_task

    task = default_task("grasp")
    # the box is 3 mm / -2 mm off and 4 deg yawed from where the grasp believes it to be
    true = PlanarPose(0.003, -0.002, math.radians(4.0), 0)
    with PalmWorld(PalmWorldConfig(seed=1), X_WO=true.matrix(BOX)) as world:
        world.step(24)
        X_true = world.box_pose()
        r = execute(world, probe_task(task), replace(ExecutionConfig(), **PROBE_CONFIG))
        moved = np.linalg.norm(world.box_pose()[:2, 3] - X_true[:2, 3])
    assert r.estimate is not None and not r.aborted
    assert moved < 0.0005  # the probing press does not push the box around
    err = np.linalg.norm(r.estimate[:2, 3] - X_true[:2, 3])
    yaw = math.atan2(r.estimate[1, 0], r.estimate[0, 0])
    # the corner seen by touch recovers the unknown pose (initial error 3.6 mm / 4 deg)
    assert err < 0.0015 and abs(yaw - math.radians(4.0)) < math.radians(1.5)
    np.testing.assert_allclose(r.size_m, BOX.size_m, rtol=0.02)  # the height measures size


def test_push_is_replanned_from_the_box_found_by_touch():
    from tacdex.control.replanning import replanned_push

    task = default_task("push")
    found = PlanarPose(0.004, -0.003, math.radians(-3.0), 0)
    size = tuple(v * 1.1 for v in BOX.size_m)
    new = replanned_push(task, found.matrix(Box(size)), size)
    assert new.box.size_m == size and new.goal == task.goal
    obj = new.plan.object.matrices()
    np.testing.assert_allclose(obj[0], found.matrix(new.box), atol=1e-9)  # starts at the box
    np.testing.assert_allclose(obj[-1], task.goal.matrix(new.box), atol=1e-6)  # ends at goal
    # the pusher sits on the found box's rear face (its centre is half the x extent behind)
    palm0 = new.plan.palms[0].matrices()[0]
    rear = np.linalg.inv(obj[0]) @ palm0
    np.testing.assert_allclose(rear[0, 3], -size[0] / 2, atol=1e-9)


def test_a_push_is_replanned_from_the_estimate_unless_near_the_goal_or_looping():
    from tacdex.control.replanning import PUSH_REPLAN_STOP_M, repushed

    task = default_task("push")
    box, goal = task.box, task.goal
    # mid-way and a little off the plan: re-planned from there, ending on the goal
    X_mid = task.plan.object.matrices()[len(task.plan) // 2]
    yaw = math.atan2(X_mid[1, 0], X_mid[0, 0]) + math.radians(1.0)
    mid = PlanarPose(X_mid[0, 3], X_mid[1, 3] - 0.001, yaw, 0)
    new = repushed(task, mid.matrix(box))
    obj = new.plan.object.matrices()
    np.testing.assert_allclose(obj[0], mid.matrix(box), atol=1e-9)
    np.testing.assert_allclose(obj[-1], goal.matrix(box), atol=1e-6)
    # the palm keeps its place on the face (a sliding pad would drag the box sideways)
    offset = plan_palm_offset_m(task.plan)
    assert offset != 0.0 and plan_palm_offset_m(new.plan) == pytest.approx(offset, abs=1e-12)
    # within PUSH_REPLAN_STOP_M of the goal: keep the plan
    near = PlanarPose(goal.x_m - 0.8 * PUSH_REPLAN_STOP_M, goal.y_m, goal.yaw_rad, 0)
    assert repushed(task, near.matrix(box)) is None
    # a box beside its goal, heading away: only a loop gets there
    beside = PlanarPose(goal.x_m - 0.03, goal.y_m + 0.03, goal.yaw_rad + math.pi / 2, 0)
    assert repushed(task, beside.matrix(box)) is None


def test_pivot_is_replanned_for_the_box_touched_and_lands_on_the_goal():
    from tacdex.control.loop_parts import touch_scale
    from tacdex.control.replanning import replanned_pivot

    task = default_task("pivot")
    plan0 = task.plan
    X_palms = [p.matrices()[0] for p in plan0.palms]
    # found by a probe: another size and pose; the palms ride it from where they are
    found = PlanarPose(task.start.x_m + 0.003, task.start.y_m - 0.002, math.radians(3.0), 0)
    size = tuple(v * 0.85 for v in BOX.size_m)
    new = replanned_pivot(task, [0.0, 0.0], X_palms, (found.matrix(Box(size)), size))
    obj = new.plan.object.matrices()
    assert new.box.size_m == size and new.goal == task.goal
    np.testing.assert_allclose(obj[0], found.matrix(new.box), atol=1e-9)
    np.testing.assert_allclose(obj[-1], task.goal.matrix(new.box), atol=1e-9)
    for j in range(2):  # palms start where they are and stay fixed on the box
        P = new.plan.palms[j].matrices()
        np.testing.assert_allclose(P[0], X_palms[j], atol=1e-9)
        rel = np.linalg.inv(obj) @ P
        np.testing.assert_allclose(rel, np.repeat(rel[:1], len(rel), 0), atol=1e-9)
    # without a probe: the top palm's touch sizes the box, the rear palm's places it
    surface = [0.004, 0.006]  # both found the box further in than planned: it is smaller
    new = replanned_pivot(task, surface, X_palms)
    s = touch_scale(task, surface)
    np.testing.assert_allclose(new.box.size_m, [v * s for v in BOX.size_m], rtol=1e-12)
    rear = new.plan.object.matrices()[0] @ np.array([-new.box.size_m[0] / 2, 0, 0, 1])
    planned_rear = plan0.object.matrices()[0] @ np.array([-BOX.size_m[0] / 2, 0, 0, 1])
    np.testing.assert_allclose(rear[:2] - planned_rear[:2], [surface[0], 0.0], atol=1e-9)
    np.testing.assert_allclose(
        new.plan.object.matrices()[-1][:2, 3], [task.goal.x_m, task.goal.y_m], atol=1e-9
    )


def test_a_retouch_waits_for_the_old_touch_to_end():
    """Trial 62 of the pull protocol backs off to re-touch; frames of the old touch (the palm
    still leaving it) used to count as the new one, so the palm pressed 2 mm short, lost the
    box and aborted. The new touch now needs a frame out of contact first."""
    from tacdex.control.trials import TrialConfig, run_one

    cfg = TrialConfig(primitive="pull", n=100, feedback="tactile", seed=7)
    r = run_one("pull", "tactile", 7, cfg, 62)
    assert r.counts.get("retouch") == 1 and "abort_lost_contact" not in r.counts
    assert r.success and r.pos_err_m < 0.003
