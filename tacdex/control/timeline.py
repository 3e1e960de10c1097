"""Timing of a primitive plan: sample times, pose interpolation, the palms' view shifts.

:class:`Timeline` turns a :class:`~tacdex.control.primitives.trajectory.PrimitivePlan` into
poses at any time (linear positions, slerp orientations) from nominal speeds;
:func:`contact_span` keeps the samples where the palms hold the box; :func:`view_shifts`
moves each palm in its own plane so box edges are in its camera's view.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from tacdex.control.placements import Box
from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan


def view_shifts(plan: PrimitivePlan, box: Box) -> list[tuple[float, float]]:
    """Per-palm shift (x, y) in the palm frame that brings box edges into the camera's view.

    Pull: a corner of the top face (edges 7 mm and 6 mm from the centre), observing the
    full planar pose; grasp and pivot: the face's upper edge 7 mm from the centre; push: none.
    The edges stay in view for box size errors of +-20 % and pose errors of a few mm.
    """
    from tacdex.control.object_belief import contact_face

    out = []
    for j in range(len(plan.palms)):
        if plan.primitive == "push":
            out.append((0.0, 0.0))
            continue
        X_SO = np.linalg.inv(plan.palm_in_object(j)[0])
        face = contact_face(box.size_m, X_SO)
        sx = float(face[:, 0].max()) - 0.007
        sy = float(face[:, 1].max()) - 0.006 if plan.primitive == "pull" else 0.0
        out.append((sx, sy))
    return out


class Timeline:
    """Sample times of a plan: durations from the object's and palms' motion per sample."""

    def __init__(self, plan: PrimitivePlan, speed_m_s: float, turn_rate_rad_s: float) -> None:
        objs = plan.object.matrices()
        palms = [p.matrices() for p in plan.palms]
        dt = [0.0]
        for i in range(1, len(plan)):
            moves = [np.linalg.norm(objs[i, :3, 3] - objs[i - 1, :3, 3])]
            moves += [np.linalg.norm(p[i, :3, 3] - p[i - 1, :3, 3]) for p in palms]
            ang = Rotation.from_matrix(objs[i, :3, :3] @ objs[i - 1, :3, :3].T).magnitude()
            dt.append(max(max(moves) / speed_m_s, ang / turn_rate_rad_s, 1e-3))
        self.t = np.cumsum(dt)
        self.objs = objs
        self.palms = palms
        self.phase = np.asarray(plan.phase)
        self.duration_s = float(self.t[-1])
        self._slerp_obj = Slerp(self.t, Rotation.from_matrix(objs[:, :3, :3]))
        self._slerp_palms = [Slerp(self.t, Rotation.from_matrix(p[:, :3, :3])) for p in palms]

    def _pose(self, mats: np.ndarray, slerp: Slerp, t: float) -> np.ndarray:
        t = min(max(t, 0.0), self.duration_s)
        X = np.eye(4)
        X[:3, :3] = slerp([t]).as_matrix()[0]
        X[:3, 3] = [np.interp(t, self.t, mats[:, k, 3]) for k in range(3)]
        return X

    def object(self, t: float) -> np.ndarray:
        """Planned box pose at plan time ``t`` (s)."""
        return self._pose(self.objs, self._slerp_obj, t)

    def palm(self, j: int, t: float) -> np.ndarray:
        """Planned pose of palm ``j`` at plan time ``t`` (s)."""
        return self._pose(self.palms[j], self._slerp_palms[j], t)

    def phase_at(self, t: float) -> int:
        """Plan phase label at plan time ``t`` (s)."""
        i = int(np.searchsorted(self.t, min(max(t, 0.0), self.duration_s)))
        return int(self.phase[min(i, len(self.phase) - 1)])


def contact_span(plan: PrimitivePlan) -> slice:
    """Samples of the plan during which the palms hold the box (grasp: lift to place)."""
    if plan.primitive != "grasp":
        return slice(0, len(plan))
    idx = np.flatnonzero((plan.phase >= 1) & (plan.phase <= 3))
    return slice(int(idx[0]), int(idx[-1]) + 1)


def slice_plan(plan: PrimitivePlan, span: slice) -> PrimitivePlan:
    def cut(p: PoseTrajectory) -> PoseTrajectory:
        return PoseTrajectory(p.positions_m[span], p.quaternions_xyzw[span])

    return PrimitivePlan(
        plan.primitive,
        cut(plan.object),
        tuple(cut(p) for p in plan.palms),
        np.asarray(plan.phase)[span],
    )
