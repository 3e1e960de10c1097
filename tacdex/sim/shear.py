"""Tangential gel displacement with per-point stick/slip memory (a brush model).

Each gel surface point in contact remembers where it stuck to the object: its tangential
displacement u (m) from its rest position. While it sticks it follows the object's rigid
motion relative to the sensor; its elastic shear traction is k_t |u|, and once that would
exceed friction x local pressure (mu p) the point slips: u is pulled back onto the friction
limit and the point re-sticks there. A point entering the contact sticks where the gel's
elastic field has already carried it; a point leaving the contact relaxes (u = 0). Low-
pressure rim points slip first, so partial slip grows from the edge inward until gross
slip, when the total shear force reaches mu x the normal force.

The memory is kept per image pixel and updated only at the pixels in contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ShearResult:
    """Shear state of the contact pixels after one update.

    Attributes:
        u_m: N x 2 tangential surface displacement (m) of the contact pixels.
        slip: N bool, contact pixels that slipped at this update.
        force_n: (f_x, f_y) total shear force the object applies to the gel (N), in S.
    """

    u_m: np.ndarray
    slip: np.ndarray
    force_n: np.ndarray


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
        self.u = np.zeros((H * W, 2), dtype=np.float32)
        self.in_contact = np.zeros(H * W, dtype=bool)
        self._idx = np.zeros(0, dtype=np.int64)
        self._x = x_m.astype(np.float32)
        self._y = y_m.astype(np.float32)
        self.k_t = float(k_t)
        self.pixel_area = float(pixel_area_m2)

    def reset(self) -> None:
        """Forget every anchor: the gel is at rest."""
        self.u[self._idx] = 0.0
        self.in_contact[self._idx] = False
        self._idx = np.zeros(0, dtype=np.int64)

    def update(
        self,
        idx: np.ndarray,
        pressure_pa: np.ndarray,
        friction: float,
        delta_SO: np.ndarray,
        carried_m: np.ndarray,
    ) -> ShearResult:
        """Advance the memory by one object motion and return the contact's shear state.

        Args:
            idx: flat image indices (row * W + col) of the pixels in contact now.
            pressure_pa: their contact pressure (Pa).
            friction: object-gel Coulomb coefficient.
            delta_SO: 4 x 4 motion of the object in S since the last update
                (X_SO_now @ inv(X_SO_prev)).
            carried_m: N x 2 displacement (m) the gel's elastic field gave these pixels at the
                last update; newly touching pixels stick there.
        """
        rows, cols = np.divmod(idx, self.width)
        x = self._x[cols]
        y = self._y[rows]
        was = self.in_contact[idx]
        u = np.where(was[:, None], self.u[idx], carried_m.astype(np.float32))
        px = x + u[:, 0]
        py = y + u[:, 1]
        R = delta_SO[:2, :2].astype(np.float32)
        t = delta_SO[:2, 3].astype(np.float32)
        nx = np.where(was, R[0, 0] * px + R[0, 1] * py + t[0] - x, u[:, 0])
        ny = np.where(was, R[1, 0] * px + R[1, 1] * py + t[1] - y, u[:, 1])
        norm = np.sqrt(nx * nx + ny * ny)
        u_max = np.float32(friction / self.k_t) * pressure_pa.astype(np.float32)
        slip = norm > u_max
        scale = np.where(slip, u_max / np.maximum(norm, np.float32(1e-12)), np.float32(1.0))
        out = np.stack([nx * scale, ny * scale], axis=1)
        # Pixels that left the contact relax; the current ones keep their new anchors.
        self.u[self._idx] = 0.0
        self.in_contact[self._idx] = False
        self.u[idx] = out
        self.in_contact[idx] = True
        self._idx = idx
        k = self.k_t * self.pixel_area
        force = out.sum(axis=0, dtype=np.float64) * k
        return ShearResult(u_m=out, slip=slip, force_n=force)
