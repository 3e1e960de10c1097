"""Pull primitive: a palm on top of the box drags it to a planar goal on the same placement.

Linear interpolation of the position and slerp of the orientation, with about 125 waypoints
per metre (the lab's port); a pure rotation counts its arc at the box's half diagonal so it
is sampled too. The palm sits at the centre of the top face, its z axis pointing down into
the box and its x axis along the box heading; it rides rigidly with the box.
Phases: 0 = dragging.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.control.placements import Box, PlanarPose, face_rotation
from tacdex.control.primitives.trajectory import (
    PoseTrajectory,
    PrimitivePlan,
    frame_from_z,
    quat_from_matrix,
    slerp,
)
from tacdex.errors import ConfigError

WAYPOINTS_PER_M: float = 125.0


def pull_waypoint_count(
    box: Box, start: PlanarPose, goal: PlanarPose, per_m: float = WAYPOINTS_PER_M
) -> int:
    """Number of samples (>= 2) for a pull: ``per_m`` per metre of travel, ends included."""
    dist = math.hypot(goal.x_m - start.x_m, goal.y_m - start.y_m)
    dyaw = abs(
        math.atan2(math.sin(goal.yaw_rad - start.yaw_rad), math.cos(goal.yaw_rad - start.yaw_rad))
    )
    arc = 0.5 * math.hypot(*box.size_m[:2]) * dyaw
    return max(2, 1 + math.ceil(per_m * max(dist, arc) - 1e-9))


def pull_plan(
    box: Box, start: PlanarPose, goal: PlanarPose, per_m: float = WAYPOINTS_PER_M
) -> PrimitivePlan:
    """Drag the box from ``start`` to ``goal`` (same placement): linear + slerp."""
    if start.face != goal.face:
        raise ConfigError(
            "goal.face", goal.face, f"the start face {start.face} (pull keeps the placement)"
        )
    if not (math.isfinite(per_m) and per_m > 0):
        raise ConfigError("per_m", per_m, "a finite waypoint density > 0 per m")
    n = pull_waypoint_count(box, start, goal, per_m)
    s = np.linspace(0.0, 1.0, n)
    p0, p1 = start.position(box), goal.position(box)
    positions = p0[None] + s[:, None] * (p1 - p0)[None]
    quats = slerp(quat_from_matrix(start.rotation()), quat_from_matrix(goal.rotation()), s)
    obj = PoseTrajectory(positions, quats)
    h = box.height_on(start.face)
    heading_body = face_rotation(start.face).T @ np.array([1.0, 0.0, 0.0])
    palm_r = [frame_from_z(np.array([0.0, 0.0, -1.0]), r @ heading_body) for r in obj.rotations()]
    palm = PoseTrajectory.from_matrices(positions + np.array([0.0, 0.0, h / 2]), np.array(palm_r))
    return PrimitivePlan("pull", obj, (palm,), np.zeros(n, dtype=np.int64))
