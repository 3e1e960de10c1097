"""Tangential gel displacement with per-point stick/slip memory (a brush model).

Each gel surface point in contact remembers where it stuck to the object: its tangential
displacement u (m) from its rest position. While it sticks it follows the object's rigid
motion relative to the sensor; its elastic shear traction is k_t |u|, and once that would
exceed friction x local pressure (mu p) the point slips: u is pulled back onto the friction
limit and the point re-sticks there. A point entering the contact sticks where the gel's
elastic field has already carried it; a point leaving the contact relaxes (u = 0). Low-
pressure rim points slip first, so partial slip grows from the edge inward until gross
slip, when the total shear force reaches mu x the normal force.

Each update also measures the contact's tangent stiffness: the work the change of the
generalised shear load (f_x, f_y, m_z) does on the object's rigid tangential motion since
the last update, over the work it would do if every contact point stuck (k_t sum |delta|^2).
It is 1 while the contact sticks, falls as partial slip grows (Mindlin), and is ~0 once
further motion no longer raises the load: gross slip, also where a sliding object keeps
re-sticking fresh gel at its leading edge (the load is then saturated below mu N).

The memory is kept per image pixel and updated only at the pixels in contact.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass
class ShearResult:
    """Shear state of the contact pixels after one update.

    Attributes:
        u_m: N x 2 tangential surface displacement (m) of the contact pixels.
        slip: N bool, contact pixels that slipped at this update.
        force_n: (f_x, f_y) total shear force the object applies to the gel (N), in S.
        stiffness_ratio: the contact's tangent stiffness over its full-stick value for this
            update's motion (1 stick, ~0 sliding); NaN without a previous contact or without
            tangential motion (rms rigid displacement of the contact under
            :data:`MIN_MOTION_M`).
    """

    u_m: np.ndarray
    slip: np.ndarray
    force_n: np.ndarray
    stiffness_ratio: float = float("nan")


#: Least rms rigid tangential displacement (m) of the contact points between updates for
#: which the tangent stiffness is measured.
MIN_MOTION_M = 1e-6


class ShearMemory:
    """Per-pixel tangential displacement memory of the gel surface (m).

    Args:
        shape: image (H, W) in pixels.
        x_m, y_m: sensor-frame coordinates (m) of the pixel columns (W,) and rows (H,).
        k_t: shear stiffness (Pa per m of displacement).
        pixel_area_m2: area of one pixel on the gel (m^2).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        x_m: np.ndarray,
        y_m: np.ndarray,
        k_t: float,
        pixel_area_m2: float,
    ) -> None:
        H, W = shape
        self.width = W
        # Sensor-frame x (m) of each column and y of each row (small tables: the contact's
        # coordinates are gathered from them, not from two frame-sized maps).
        self._xc = np.ascontiguousarray(x_m, dtype=np.float32)
        self._yr = np.ascontiguousarray(y_m, dtype=np.float32)
        # Where each pixel sits in the last update's contact list (-1: not in contact).
        self._pos = np.full(H * W, -1, dtype=np.int32)
        self.k_t = float(k_t)
        self.pixel_area = float(pixel_area_m2)
        self._idx = np.zeros(0, dtype=np.int64)
        self.reset()

    def reset(self) -> None:
        """Forget every anchor: the gel is at rest."""
        # The pixels in contact at the last update and their anchor displacements (m);
        # every other pixel is relaxed (u = 0).
        self._pos[self._idx] = -1
        self._idx = np.zeros(0, dtype=np.int64)
        self._ux = np.zeros(0, dtype=np.float32)
        self._uy = np.zeros(0, dtype=np.float32)
        # Generalised shear load (f_x, f_y, m_z about S's origin) at the last update (N, N m).
        self._load = np.zeros(3)

    def update(
        self,
        idx: np.ndarray,
        pressure_pa: np.ndarray,
        friction: float,
        delta_SO: np.ndarray,
        carried_m: np.ndarray | Callable[[np.ndarray], np.ndarray],
        rows_cols: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> ShearResult:
        """Advance the memory by one object motion and return the contact's shear state.

        Args:
            idx: flat image indices (row * W + col) of the pixels in contact now (distinct).
            pressure_pa: their contact pressure (Pa).
            friction: object-gel Coulomb coefficient.
            delta_SO: 4 x 4 motion of the object in S since the last update
                (X_SO_now @ inv(X_SO_prev)).
            carried_m: N x 2 displacement (m) the gel's elastic field gave these pixels at the
                last update; newly touching pixels stick there. Or a function of the N-bool
                mask of the newly touching pixels that returns theirs (n_new x 2), so only
                those are looked up.
            rows_cols: the pixels' (rows, cols) when known (else derived from ``idx``).
        """
        idx = np.asarray(idx, dtype=np.int64)
        touching = len(self._idx) > 0  # the last update had a contact
        if rows_cols is None:
            rows_cols = np.divmod(idx, self.width)
        # where each pixel sat in the last contact list: -1 for a newly touching pixel,
        # which sticks where the gel's elastic field carried it
        at = self._pos[idx]
        new = at < 0
        carried = np.zeros((0, 2), np.float32)
        if new.any():
            carried = carried_m(new) if callable(carried_m) else np.asarray(carried_m)[new]
            carried = np.ascontiguousarray(carried, dtype=np.float32)
        R = delta_SO[:2, :2].astype(np.float32)
        t = delta_SO[:2, 3].astype(np.float32)
        x, y, nx, ny, out, slip = _brush_step(
            np.asarray(rows_cols[0], np.int64),
            np.asarray(rows_cols[1], np.int64),
            self._xc,
            self._yr,
            at,
            self._ux,
            self._uy,
            carried,
            R,
            t,
            np.float32(friction / self.k_t),
            np.ascontiguousarray(pressure_pa, dtype=np.float32),
        )
        # Pixels that left the contact relax; the current ones keep their new anchors.
        _move_anchors(self._pos, self._idx, idx)
        self._idx, self._ux, self._uy = idx, nx, ny
        k = self.k_t * self.pixel_area
        load = k * np.array(
            [
                nx.sum(dtype=np.float64),
                ny.sum(dtype=np.float64),
                float(np.dot(x, ny)) - float(np.dot(y, nx)),
            ]
        )
        ratio = float("nan")
        if touching and len(idx):
            ratio = self._stiffness_ratio(load - self._load, delta_SO, x, y, k)
        self._load = load
        return ShearResult(u_m=out, slip=slip, force_n=load[:2], stiffness_ratio=ratio)

    @staticmethod
    def _stiffness_ratio(
        d_load: np.ndarray, delta_SO: np.ndarray, x: np.ndarray, y: np.ndarray, k: float
    ) -> float:
        """Work of the load change ``d_load`` on the rigid motion ``delta_SO`` over the
        work of the full-stick load change (k per point) on it, NaN without motion."""
        t = delta_SO[:2, 3]
        theta = math.atan2(delta_SO[1, 0], delta_SO[0, 0])
        # Rigid increment at each point (small rotation): t + theta z x (x, y).
        sx = float(x.sum(dtype=np.float64))
        sy = float(y.sum(dtype=np.float64))
        sr2 = float(np.dot(x, x)) + float(np.dot(y, y))
        n = len(x)
        tx, ty = float(t[0]), float(t[1])
        sq = n * (tx * tx + ty * ty) + 2.0 * theta * (tx * -sy + ty * sx) + theta * theta * sr2
        if sq <= n * MIN_MOTION_M**2:
            return float("nan")
        return float(d_load[0] * tx + d_load[1] * ty + d_load[2] * theta) / (k * sq)


@njit(
    "Tuple((f4[::1], f4[::1], f4[::1], f4[::1], f4[:, ::1], b1[::1]))(i8[:], i8[:], f4[::1], "
    "f4[::1], i4[:], f4[:], f4[:], f4[:, :], f4[:, :], f4[:], f4, f4[:])",
    cache=True,
    nogil=True,
)
def _brush_step(rows, cols, xc, yr, at, ux_prev, uy_prev, carried, R, t, u_per_pa, pressure):
    """The brush model's update at each contact pixel, in float32 as the numpy expressions
    ``n = R (x + u) + t - x`` (a sticking point follows the object), ``n = carried`` for a
    newly touching one (``at < 0``), then ``n *= u_max / |n|`` where ``|n| > u_max = mu p /
    k_t`` (the point slips back onto the friction limit); the same operations in the same
    order, so the result is the numpy one bit for bit (``tests/sim/test_shear.py``).

    Returns the pixels' sensor-frame x, y (m), the new displacements n_x, n_y (m) and as
    N x 2, and the slip flags.
    """
    n = len(rows)
    x = np.empty(n, np.float32)
    y = np.empty(n, np.float32)
    nx = np.empty(n, np.float32)
    ny = np.empty(n, np.float32)
    out = np.empty((n, 2), np.float32)
    slip = np.empty(n, np.bool_)
    r00, r01, r10, r11 = R[0, 0], R[0, 1], R[1, 0], R[1, 1]
    t0, t1 = t[0], t[1]
    tiny = np.float32(1e-12)
    j = 0
    for i in range(n):
        xi = xc[cols[i]]
        yi = yr[rows[i]]
        a = at[i]
        if a >= 0:
            px = xi + ux_prev[a]
            py = yi + uy_prev[a]
            vx = r00 * px + r01 * py + t0 - xi
            vy = r10 * px + r11 * py + t1 - yi
        else:
            vx = carried[j, 0]
            vy = carried[j, 1]
            j += 1
        norm = np.sqrt(vx * vx + vy * vy)
        u_max = u_per_pa * pressure[i]
        s = norm > u_max
        if s:
            scale = u_max / max(norm, tiny)
            vx = vx * scale
            vy = vy * scale
        x[i] = xi
        y[i] = yi
        nx[i] = vx
        ny[i] = vy
        out[i, 0] = vx
        out[i, 1] = vy
        slip[i] = s
    return x, y, nx, ny, out, slip


@njit("void(i4[::1], i8[:], i8[:])", cache=True, nogil=True)
def _move_anchors(pos, old_idx, new_idx):
    """``pos[old_idx] = -1`` then ``pos[new_idx] = arange(len(new_idx))``."""
    for i in range(len(old_idx)):
        pos[old_idx[i]] = -1
    for i in range(len(new_idx)):
        pos[new_idx[i]] = i
