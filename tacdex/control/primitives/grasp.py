"""Grasp primitive: two palms squeeze the box along one body axis, lift it 5 cm, move and
rotate it to the goal + 5 cm, place it and let go.

The grasp axis must be horizontal in both the start and the goal placement (otherwise one
palm would be under the box, in the table). Palm 0 is on the face at -axis, palm 1 on +axis,
each at its face centre with z pointing into the box; they ride rigidly with the box from
squeeze to place. Position is interpolated linearly and orientation by slerp, about 125
samples per metre (a rotation counts its arc at the box's half diagonal).
Phases: 0 approach, 1 lift, 2 transport, 3 place, 4 release.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.control.placements import Box, PlanarPose, face_axis
from tacdex.control.primitives.trajectory import (
    PoseTrajectory,
    PrimitivePlan,
    frame_from_z,
    matrix_from_quat,
    quat_from_matrix,
    slerp,
)
from tacdex.errors import ConfigError

LIFT_M: float = 0.05
APPROACH_M: float = 0.02
SAMPLES_PER_M: float = 125.0
PHASES: tuple[str, ...] = ("approach", "lift", "transport", "place", "release")


def grasp_axis_ok(axis: int, *faces: int) -> bool:
    """True when body ``axis`` is horizontal (not the down axis) on every placement ``faces``."""
    return all(face_axis(f)[0] != axis for f in faces)


def _count(length_m: float, per_m: float) -> int:
    return max(2, 1 + math.ceil(per_m * length_m - 1e-9))


def grasp_plan(
    box: Box,
    start: PlanarPose,
    goal: PlanarPose,
    axis: int,
    lift_m: float = LIFT_M,
    approach_m: float = APPROACH_M,
    per_m: float = SAMPLES_PER_M,
) -> PrimitivePlan:
    """Grasp the box along body ``axis`` (0, 1, 2) at ``start`` and place it at ``goal``."""
    if axis not in (0, 1, 2):
        raise ConfigError("axis", axis, "a body axis 0, 1 or 2")
    if not grasp_axis_ok(axis, start.face, goal.face):
        raise ConfigError(
            "axis", axis, "an axis horizontal in both placements (a palm would be in the table)"
        )
    for name, v in (("lift_m", lift_m), ("approach_m", approach_m), ("per_m", per_m)):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(name, v, "a finite value > 0")
    half = 0.5 * box.extent(axis)
    e = np.zeros(3)
    e[axis] = 1.0
    up = np.array([0.0, 0.0, 1.0])
    c0, c1 = start.position(box), goal.position(box)
    r0, r1 = start.rotation(), goal.rotation()
    q0, q1 = quat_from_matrix(r0), quat_from_matrix(r1)
    # Palm frames in the object frame: z into the box, x along the body axis that is up.
    up_body = r0.T @ up
    x_p = [frame_from_z(e, up_body), frame_from_z(-e, up_body)]
    x_op = [(-half * e, x_p[0]), (half * e, x_p[1])]

    seg_pos: list[np.ndarray] = []
    seg_rot: list[np.ndarray] = []
    seg_gap: list[np.ndarray] = []
    phase: list[np.ndarray] = []

    def add(pos: np.ndarray, rot: np.ndarray, gap: np.ndarray, label: int) -> None:
        skip = 1 if seg_pos else 0  # consecutive phases share their boundary sample
        seg_pos.append(pos[skip:])
        seg_rot.append(rot[skip:])
        seg_gap.append(gap[skip:])
        phase.append(np.full(len(pos) - skip, label, dtype=np.int64))

    n = _count(approach_m, per_m)
    s = np.linspace(0.0, 1.0, n)
    add(np.repeat(c0[None], n, 0), np.repeat(r0[None], n, 0), approach_m * (1 - s), 0)
    n = _count(lift_m, per_m)
    s = np.linspace(0.0, 1.0, n)
    add(c0[None] + s[:, None] * lift_m * up, np.repeat(r0[None], n, 0), np.zeros(n), 1)
    dist = float(np.linalg.norm(c1 - c0))
    ang = 2.0 * math.acos(min(1.0, abs(float(q0 @ q1))))
    n = _count(max(dist, 0.5 * float(np.linalg.norm(box.size_m)) * ang), per_m)
    s = np.linspace(0.0, 1.0, n)
    pos = (c0 + lift_m * up)[None] + s[:, None] * (c1 - c0)[None]
    add(pos, np.array([matrix_from_quat(q) for q in slerp(q0, q1, s)]), np.zeros(n), 2)
    n = _count(lift_m, per_m)
    s = np.linspace(0.0, 1.0, n)
    add(c1[None] + (1 - s)[:, None] * lift_m * up, np.repeat(r1[None], n, 0), np.zeros(n), 3)
    n = _count(approach_m, per_m)
    s = np.linspace(0.0, 1.0, n)
    add(np.repeat(c1[None], n, 0), np.repeat(r1[None], n, 0), approach_m * s, 4)

    obj_pos = np.concatenate(seg_pos)
    obj_rot = np.concatenate(seg_rot)
    gap = np.concatenate(seg_gap)
    palms = []
    for j, (p_o, r_o) in enumerate(x_op):
        sign = -1.0 if j == 0 else 1.0
        pos = np.array(
            [c + r @ (p_o + sign * g * e) for c, r, g in zip(obj_pos, obj_rot, gap, strict=True)]
        )
        palms.append(PoseTrajectory.from_matrices(pos, obj_rot @ r_o))
    obj = PoseTrajectory.from_matrices(obj_pos, obj_rot)
    return PrimitivePlan("grasp", obj, tuple(palms), np.concatenate(phase))
