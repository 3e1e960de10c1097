"""Re-planning a primitive from touch: the probing touch that locates the box, and the
push and pivot plans re-made for the box the palms found.

The live loop (:func:`tacdex.control.execution.execute`) calls these: before a grasp, a
push or a pivot it runs :func:`probe_task` (a short press of the top face at a corner) and
re-plans from what it found; during a push it re-plans from the estimated box pose every
``PUSH_REPLAN_FRAMES`` sensor frames (:func:`repushed`); once a pivot's palms have touched
the box it re-plans the turn about the box's own edge (:func:`replanned_pivot`). Poses are
4 x 4 world transforms (``X_WO``: the box O in the world W), lengths in m.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.control.loop_parts import touch_scale
from tacdex.control.placements import Box, PlanarPose, face_rotation
from tacdex.control.tasks import Task
from tacdex.sim.transforms import invert

#: Primitives that first locate the box by a probing touch: a grasp's palms see only the
#: upper edge of the side faces, which leaves the box's yaw and its position along the faces
#: unobserved (a yawed face also touches a flat palm along one side only, so the squeeze
#: holds with a fraction of the planned force); a pusher's view shows no box edge at all,
#: and a pusher cannot correct the box sideways, so a push is re-planned from the probe; a
#: pivot is re-planned from the probe once its palms touch (:func:`replanned_pivot`): it
#: turns the box found about its own edge and slides and turns that edge onto the goal.
PROBED = ("grasp", "push", "pivot")
#: The probing touch: a short press, no object-state correction (the box must not move).
PROBE_CONFIG = {"localise": False, "correction_gain": 1e-3, "release_s": 0.1, "settle_s": 0.05}
#: Object-state control of a push: every this many sensor frames the push is re-planned
#: from the estimated box pose (MPC-style), while the box is further than
#: ``PUSH_REPLAN_STOP_M`` from the goal and the new path is at most ``PUSH_REPLAN_SLACK``
#: (factor, m) times the straight way left (a Dubins path that loops back is refused). A
#: pusher cannot drag the box sideways, so the rigid palm correction of the other primitives
#: would only turn the palm off the face.
PUSH_REPLAN_FRAMES = 9
PUSH_REPLAN_STOP_M = 0.015
PUSH_REPLAN_SLACK = (1.5, 0.02)


def probe_task(task: Task) -> Task:
    """A probing touch before ``task``: palm 0 presses the box's top face at a corner.

    A pull without motion (start = goal = the task's start): the guarded approach measures
    the box's height (its scale), the re-touch brings a corner into the camera's view, the
    press lets the object belief fit both corner edges: the box's full planar pose.
    """
    from tacdex.control.primitives import pull_plan

    start = task.start
    return Task("pull", task.box, start, start, pull_plan(task.box, start, start))


def located_start(X_WO: np.ndarray, face: int) -> PlanarPose:
    """The planar pose on ``face`` of a box found at ``X_WO`` (4 x 4): its centre's (x, y)
    and its yaw (an estimate need not be exactly level, unlike
    :meth:`PlanarPose.from_rotation`)."""
    m = X_WO[:3, :3] @ face_rotation(face).T
    return PlanarPose(float(X_WO[0, 3]), float(X_WO[1, 3]), math.atan2(m[1, 0], m[0, 0]), face)


def located_box(task: Task, X_WO: np.ndarray, size_m: tuple[float, ...]) -> tuple[Box, PlanarPose]:
    """The box found at ``X_WO`` (4 x 4) with extents ``size_m`` (m), of the task's mass, and
    its planar pose on the task's start face (:func:`located_start`)."""
    box = Box(tuple(float(v) for v in size_m), task.box.mass_kg)
    return box, located_start(X_WO, task.start.face)


def replanned_push(task: Task, X_WO: np.ndarray, size_m: tuple[float, ...]) -> Task:
    """The push re-planned from the box found at ``X_WO`` (4 x 4) with extents ``size_m``."""
    from tacdex.control.primitives import push_plan

    box, start = located_box(task, X_WO, size_m)
    return Task("push", box, start, task.goal, push_plan(box, start, task.goal))


def repushed(task: Task, X_WO: np.ndarray) -> Task | None:
    """The push re-planned from the box estimated at ``X_WO`` (4 x 4) to the task's goal,
    keeping the palm's place across the face (:func:`plan_palm_offset_m`), or None near the
    goal, where the new path would loop (see ``PUSH_REPLAN_SLACK``) or where its turns need
    a push line beyond the pad's reach from there (:func:`pad_reaches`)."""
    from tacdex.control.primitives import push_path
    from tacdex.control.primitives.push import (
        face_extents,
        pad_reaches,
        plan_palm_offset_m,
        push_plan_along,
    )

    start = located_start(X_WO, task.start.face)
    goal = task.goal
    way = math.hypot(goal.x_m - start.x_m, goal.y_m - start.y_m)
    if way < PUSH_REPLAN_STOP_M:
        return None
    offset = plan_palm_offset_m(task.plan)
    way_path = push_path((start.x_m, start.y_m, start.yaw_rad), (goal.x_m, goal.y_m, goal.yaw_rad))
    if not pad_reaches(way_path, face_extents(task.box, start.face), offset):
        return None  # turns tighter than the palm, where it sits, can push the box round
    plan = push_plan_along(task.box, start.face, way_path, palm_offset_m=offset)
    path = plan.object.positions_m
    length = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum())
    factor, extra = PUSH_REPLAN_SLACK
    if length > factor * way + extra:
        return None
    return Task("push", task.box, start, goal, plan)


def replanned_pivot(
    task: Task,
    surface: list[float],
    X_palms: list[np.ndarray],
    located: tuple[np.ndarray, tuple[float, ...]] | None = None,
) -> Task:
    """The pivot re-planned for the box the palms touched, landing on the goal.

    ``surface[j]`` is how far past its planned surface palm ``j`` found the box (m) and
    ``X_palms[j]`` its pose there (4 x 4). The box is where the probing touch ``located``
    it (pose X_WO and size) when given; otherwise the top palm's touch gives its scale
    (:func:`touch_scale`) and the rear palm's its position along the tipping direction.
    The box then turns about its own bottom edge, which slides and turns on the table so
    that the box lands on the goal (a box of another size or pose lands elsewhere), and
    the palms ride it rigidly from where they touch it.
    """
    from tacdex.control.primitives.pivot import PIVOT_DIRECTIONS, pivot_direction, pivot_plan
    from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan

    box0, start0 = task.box, task.start
    objs = task.plan.object.matrices()
    moved = objs[-1, :2, 3] - objs[0, :2, 3]
    direction = max(PIVOT_DIRECTIONS, key=lambda k: float(pivot_direction(start0, k)[:2] @ moved))
    if located is not None:
        box, start = located_box(task, *located)
    else:
        d = pivot_direction(start0, direction)
        scale = touch_scale(task, surface)
        box = Box(tuple(v * scale for v in box0.size_m), box0.mass_kg)
        depth0 = float(np.abs(start0.rotation().T @ d) @ np.asarray(box0.size_m))
        rear = start0.position(box0) + (surface[0] - 0.5 * depth0) * d
        centre = rear + 0.5 * scale * depth0 * d
        start = PlanarPose(float(centre[0]), float(centre[1]), start0.yaw_rad, start0.face)
    plan = pivot_plan(box, start, direction, goal=task.goal)
    objs = plan.object.matrices()
    inv0 = invert(objs[0])
    palms = []
    for X_palm in X_palms:
        M = objs @ (inv0 @ X_palm)
        palms.append(PoseTrajectory.from_matrices(M[:, :3, 3], M[:, :3, :3]))
    return Task(
        "pivot",
        box,
        start,
        task.goal,
        PrimitivePlan("pivot", plan.object, tuple(palms), plan.phase, plan.full_press),
    )
