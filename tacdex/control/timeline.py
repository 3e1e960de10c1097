"""Timing of a primitive plan: sample times, pose interpolation, the palms' view shifts.

:class:`Timeline` turns a :class:`~tacdex.control.primitives.trajectory.PrimitivePlan` into
poses at any time (linear positions, slerp orientations) from nominal speeds;
:func:`contact_span` keeps the samples where the palms hold the box; :func:`view_shifts`
moves each palm in its own plane so box edges are in its camera's view.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
from scipy.spatial.transform import Rotation

from tacdex.control.placements import Box
from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan


def view_shifts(plan: PrimitivePlan, box: Box) -> list[tuple[float, float]]:
    """Per-palm shift (x, y) in the palm frame that brings box edges into the camera's view.

    Pull: a corner of the top face (edges 7 mm and 4 mm from the centre), observing the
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
        sy = float(face[:, 1].max()) - 0.004 if plan.primitive == "pull" else 0.0
        out.append((sx, sy))
    return out


class Timeline:
    """Sample times of a plan: durations from the object's and palms' motion per sample.

    Poses between samples are interpolated piecewise (linear positions, slerp of the
    consecutive sample orientations, as :class:`scipy.spatial.transform.Slerp` does) with
    precomputed quaternions, so one query costs a few microseconds: the live loop asks for
    every palm's pose at every physics step.
    """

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
        self.full_press = None if plan.full_press is None else np.asarray(plan.full_press, bool)
        self.duration_s = float(self.t[-1])
        self._times = [float(v) for v in self.t]
        self._obj = _Track(objs)
        self._palms = [_Track(p) for p in palms]

    def _pose(self, track: _Track, t: float) -> np.ndarray:
        t = min(max(float(t), 0.0), self.duration_s)
        times = self._times
        i = bisect.bisect_right(times, t) - 1
        if i >= len(times) - 1:
            return track.pose(len(times) - 1, len(times) - 1, 0.0)
        i = max(i, 0)
        span = times[i + 1] - times[i]
        u = (t - times[i]) / span if span > 0 else 0.0
        return track.pose(i, i + 1, u)

    def object(self, t: float) -> np.ndarray:
        """Planned box pose at plan time ``t`` (s)."""
        return self._pose(self._obj, t)

    def palm(self, j: int, t: float) -> np.ndarray:
        """Planned pose of palm ``j`` at plan time ``t`` (s)."""
        return self._pose(self._palms[j], t)

    def _sample_at(self, t: float) -> int:
        """The sample a step arrives at: the first at or after plan time ``t`` (s)."""
        i = int(np.searchsorted(self.t, min(max(t, 0.0), self.duration_s)))
        return min(i, len(self.phase) - 1)

    def phase_at(self, t: float) -> int:
        """Plan phase label at plan time ``t`` (s): that of the sample the step arrives at."""
        return int(self.phase[self._sample_at(t)])

    def full_press_at(self, t: float) -> tuple[bool, ...]:
        """Per palm, whether the plan asks it to press as deep as its gel allows at plan
        time ``t`` (s) (:attr:`PrimitivePlan.full_press`, as :meth:`phase_at`)."""
        if self.full_press is None:
            return (False,) * len(self.palms)
        return tuple(bool(v) for v in self.full_press[self._sample_at(t)])


class _Track:
    """Samples of one pose trajectory as positions and sign-continuous unit quaternions."""

    def __init__(self, mats: np.ndarray) -> None:
        q = Rotation.from_matrix(mats[:, :3, :3]).as_quat()  # (x, y, z, w)
        for i in range(1, len(q)):  # shortest arc between consecutive samples
            if float(q[i] @ q[i - 1]) < 0.0:
                q[i] = -q[i]
        self.q = [tuple(float(v) for v in row) for row in q]
        self.p = [tuple(float(v) for v in row) for row in mats[:, :3, 3]]

    def pose(self, i: int, k: int, u: float) -> np.ndarray:
        """Pose at fraction ``u`` in [0, 1] from sample ``i`` to sample ``k``."""
        a, b = self.q[i], self.q[k]
        dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
        if dot > 1.0 - 1e-12 or u <= 0.0:
            wa, wb = 1.0 - u, u
        else:
            th = math.acos(min(dot, 1.0))
            sin_th = math.sin(th)
            wa, wb = math.sin((1.0 - u) * th) / sin_th, math.sin(u * th) / sin_th
        x, y, z, w = (wa * a[m] + wb * b[m] for m in range(4))
        n = math.sqrt(x * x + y * y + z * z + w * w)
        x, y, z, w = x / n, y / n, z / n, w / n
        pa, pb = self.p[i], self.p[k]
        return np.array(
            [
                [
                    1 - 2 * (y * y + z * z),
                    2 * (x * y - z * w),
                    2 * (x * z + y * w),
                    pa[0] + u * (pb[0] - pa[0]),
                ],
                [
                    2 * (x * y + z * w),
                    1 - 2 * (x * x + z * z),
                    2 * (y * z - x * w),
                    pa[1] + u * (pb[1] - pa[1]),
                ],
                [
                    2 * (x * z - y * w),
                    2 * (y * z + x * w),
                    1 - 2 * (x * x + y * y),
                    pa[2] + u * (pb[2] - pa[2]),
                ],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )


def contact_span(plan: PrimitivePlan) -> slice:
    """Samples of the plan during which the palms hold the box (grasp: lift to place)."""
    if plan.primitive != "grasp":
        return slice(0, len(plan))
    idx = np.flatnonzero((plan.phase >= 1) & (plan.phase <= 3))
    return slice(int(idx[0]), int(idx[-1]) + 1)


def slice_plan(plan: PrimitivePlan, span: slice) -> PrimitivePlan:
    """The samples ``span`` of a plan: object, palms, phase and full-press flags alike."""

    def cut(p: PoseTrajectory) -> PoseTrajectory:
        return PoseTrajectory(p.positions_m[span], p.quaternions_xyzw[span])

    return PrimitivePlan(
        plan.primitive,
        cut(plan.object),
        tuple(cut(p) for p in plan.palms),
        np.asarray(plan.phase)[span],
        None if plan.full_press is None else np.asarray(plan.full_press)[span],
    )
