"""Pose trajectories of primitives and the small rotation helpers they share (pure numpy).

Quaternions are ``(x, y, z, w)`` (pybullet's order), unit norm. A palm frame P has its
origin at the centre of the gel surface and its z axis along the gel's outward normal,
pointing at the object (it coincides with the sensor frame S of the palm's GelSlim).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.errors import InputError
from tacdex.sim.transforms import quat_from_matrix


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """3 x 3 rotation matrix of a quaternion (x, y, z, w) (normalised first)."""
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation (shortest arc) at fractions ``s`` in [0, 1] -> (N, 4)."""
    a = np.asarray(q0, dtype=float) / np.linalg.norm(q0)
    b = np.asarray(q1, dtype=float) / np.linalg.norm(q1)
    s = np.atleast_1d(np.asarray(s, dtype=float))
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 1.0 - 1e-12:
        out = a[None] + s[:, None] * (b - a)[None]
    else:
        theta = math.acos(min(dot, 1.0))
        out = (np.sin((1 - s) * theta)[:, None] * a + np.sin(s * theta)[:, None] * b) / math.sin(
            theta
        )
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def rot_z(yaw_rad: float) -> np.ndarray:
    """Rotation about the world z axis by ``yaw_rad`` (rad)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def axis_angle(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rotation matrix about the unit ``axis`` by ``angle_rad`` (Rodrigues)."""
    u = np.asarray(axis, dtype=float)
    u = u / np.linalg.norm(u)
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(angle_rad) * k + (1 - math.cos(angle_rad)) * (k @ k)


def frame_from_z(z_axis: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation whose z column is ``z_axis`` and x column is ``x_hint`` made orthogonal."""
    z = np.asarray(z_axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, dtype=float) - (np.asarray(x_hint, dtype=float) @ z) * z
    if np.linalg.norm(x) < 1e-9:
        raise InputError(f"x_hint {x_hint!r} is parallel to z_axis {z_axis!r}")
    x = x / np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True)
class PoseTrajectory:
    """A sequence of N poses.

    Attributes:
        positions_m: (N, 3) positions in the world (m).
        quaternions_xyzw: (N, 4) unit orientations (x, y, z, w).
    """

    positions_m: np.ndarray
    quaternions_xyzw: np.ndarray

    def __post_init__(self) -> None:
        p, q = np.asarray(self.positions_m), np.asarray(self.quaternions_xyzw)
        if p.ndim != 2 or p.shape[1] != 3 or q.shape != (p.shape[0], 4) or p.shape[0] < 1:
            raise InputError(
                f"need (N, 3) positions and (N, 4) quaternions, got {p.shape}, {q.shape}"
            )
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            raise InputError("trajectory contains non-finite values")

    def __len__(self) -> int:
        return int(self.positions_m.shape[0])

    @classmethod
    def from_matrices(cls, positions_m: np.ndarray, rotations: np.ndarray) -> PoseTrajectory:
        """Build from (N, 3) positions and (N, 3, 3) rotation matrices."""
        quats = np.array([quat_from_matrix(r) for r in rotations])
        return cls(np.asarray(positions_m, dtype=float), quats)

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) rotation matrices."""
        return np.array([matrix_from_quat(q) for q in self.quaternions_xyzw])

    def matrices(self) -> np.ndarray:
        """(N, 4, 4) homogeneous poses."""
        out = np.tile(np.eye(4), (len(self), 1, 1))
        out[:, :3, :3] = self.rotations()
        out[:, :3, 3] = self.positions_m
        return out


@dataclass(frozen=True)
class PrimitivePlan:
    """Nominal trajectories of one primitive execution (all sampled at the same N steps).

    Attributes:
        primitive: ``"push"``, ``"pull"``, ``"pivot"`` or ``"grasp"``.
        object: the box pose trajectory (its centre).
        palms: one pose trajectory per palm (palm frame P, see the module docstring).
        phase: (N,) int phase label per sample (primitive-specific, documented there).
        full_press: (N, palms) bool or None (none anywhere): the palm presses as deep as
            its gel allows, whatever force the plan asks of it, on the step that arrives at
            the sample (the convention of the phase labels, see
            :meth:`tacdex.control.timeline.Timeline.phase_at`).
    """

    primitive: str
    object: PoseTrajectory
    palms: tuple[PoseTrajectory, ...]
    phase: np.ndarray
    full_press: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.object)
        if any(len(p) != n for p in self.palms) or np.asarray(self.phase).shape != (n,):
            raise InputError("object, palm and phase trajectories must have the same length")
        if self.full_press is not None and np.shape(self.full_press) != (n, len(self.palms)):
            raise InputError(
                f"full_press must be (samples, palms) = ({n}, {len(self.palms)}),"
                f" got {np.shape(self.full_press)}"
            )

    def __len__(self) -> int:
        return len(self.object)

    def palm_in_object(self, palm: int) -> np.ndarray:
        """(N, 4, 4) pose of palm ``palm`` in the object frame along the plan."""
        x_wo = self.object.matrices()
        x_wp = self.palms[palm].matrices()
        return np.linalg.inv(x_wo) @ x_wp
