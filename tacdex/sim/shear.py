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
        x = self._xc[rows_cols[1]]
        y = self._yr[rows_cols[0]]
        if touching:
            at = self._pos[idx]
            was = at >= 0
            ux = self._ux[at]
            uy = self._uy[at]
        else:
            was = np.zeros(len(idx), bool)
            ux = np.zeros(len(idx), np.float32)
            uy = np.zeros(len(idx), np.float32)
        new = ~was
        any_new = bool(new.any())
        if any_new:  # newly touching pixels stick where the elastic field carried them
            carried = carried_m(new) if callable(carried_m) else np.asarray(carried_m)[new]
            carried = np.asarray(carried, dtype=np.float32)
            ux[new] = carried[:, 0]
            uy[new] = carried[:, 1]
        R = delta_SO[:2, :2].astype(np.float32)
        t = delta_SO[:2, 3].astype(np.float32)
        px = x + ux
        py = y + uy
        # Sticking points follow the object's motion: n = R (x + u) + t - x.
        nx = R[0, 0] * px
        nx += R[0, 1] * py
        nx += t[0]
        nx -= x
        ny = R[1, 0] * px
        ny += R[1, 1] * py
        ny += t[1]
        ny -= y
        if any_new:
            nx[new] = ux[new]
            ny[new] = uy[new]
        norm = nx * nx
        norm += ny * ny
        np.sqrt(norm, out=norm)
        u_max = np.float32(friction / self.k_t) * np.asarray(pressure_pa, dtype=np.float32)
        slip = norm > u_max
        if slip.any():
            scale = np.where(slip, u_max / np.maximum(norm, np.float32(1e-12)), np.float32(1.0))
            nx *= scale
            ny *= scale
        out = np.empty((len(idx), 2), np.float32)
        out[:, 0] = nx
        out[:, 1] = ny
        # Pixels that left the contact relax; the current ones keep their new anchors.
        self._pos[self._idx] = -1
        self._pos[idx] = np.arange(len(idx), dtype=np.int32)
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
