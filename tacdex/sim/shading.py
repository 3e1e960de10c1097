"""Shading of the deformed gel under the sensor's coloured LEDs.

The camera looks at the gel's reflective back side; each LED lights surface patches facing
it (Lambertian). The flat gel shows the background colour; a slope changes each channel by
``sum_k color_k * (max(0, n . l_k) - n0 . l_k)``, with n the surface normal from the
indentation's gradient and n0 = +z. So shading follows the deformed surface, not a texture.

As on a real GelSight-family sensor, colour is a function of the surface gradient alone, so
the renderer tabulates it once in a gradient-to-colour lookup table (the same kind of table
that photometric calibration of a real sensor produces), refines the table bilinearly, and
shades a frame with one nearest-entry lookup per pixel (within one grey level of the exact
bilinear read).
"""

from __future__ import annotations

import cv2
import numpy as np

from tacdex.sim.config import SensorConfig

#: Surface slopes |dh/dx|, |dh/dy| covered by the lookup table (steeper slopes saturate).
MAX_SLOPE = 4.0
_LUT_SIZE = 321
#: The table is refined this many times (bilinearly) so frames can read it nearest-neighbour.
_REFINE = 4


class Shader:
    """Lambertian coloured-light shading of an indentation map.

    Args:
        config: the sensor (lights, background, gain, scale).
        light_scale: per-light intensity factors (seeded lighting variation), len(lights).
    """

    def __init__(self, config: SensorConfig, light_scale: np.ndarray | None = None) -> None:
        L = np.array([lt.direction for lt in config.lights], dtype=np.float64)
        self.L = L / np.linalg.norm(L, axis=1, keepdims=True)
        C = np.array([lt.color for lt in config.lights], dtype=np.float64)
        if light_scale is not None:
            C = C * np.asarray(light_scale, dtype=np.float64)[:, None]
        self.C = C * config.shading_gain
        self.background = np.array(config.background_rgb, dtype=np.float64)
        self.m_per_px = config.m_per_px
        g = np.linspace(-MAX_SLOPE, MAX_SLOPE, _LUT_SIZE)
        gy, gx = np.meshgrid(g, g, indexing="ij")
        self.lut = np.clip(self.color_of_gradient(gx, gy) + 0.5, 0, 255).astype(np.uint8)
        n_fine = (_LUT_SIZE - 1) * _REFINE + 1
        grid = np.arange(n_fine, dtype=np.float32) / _REFINE
        self._fine = cv2.remap(
            self.lut,
            grid[None, :].repeat(n_fine, 0),
            grid[:, None].repeat(n_fine, 1),
            cv2.INTER_LINEAR,
        )
        self._lut_scale = (n_fine - 1) / (2 * MAX_SLOPE)

    @property
    def flat_color(self) -> np.ndarray:
        """Colour (3, uint8) of the undeformed gel: the table's zero-slope entry."""
        c = (_LUT_SIZE - 1) // 2
        return self.lut[c, c]

    def color_of_gradient(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Exact shading (... x 3, 0-255 units) of surface slopes gx = dh/dx, gy = dh/dy."""
        inv_n = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
        n = np.stack([-gx * inv_n, -gy * inv_n, inv_n], axis=-1)
        lam = np.maximum(n @ self.L.T, 0.0) - np.maximum(self.L[:, 2], 0.0)
        return self.background + lam @ self.C

    def shade(self, depth_m: np.ndarray) -> np.ndarray:
        """RGB shading (h x w x 3 uint8) of an indentation map (m)."""
        return self.lookup(*self.table_coords(depth_m))

    def table_coords(
        self, depth: np.ndarray, m_per_unit: float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lookup-table coordinates (u, v) (h x w float32 each) of an indentation map
        (``m_per_unit`` metres per unit of ``depth``: 1 for m, 1e-3 for mm)."""
        # Slopes of the gel surface height h = -depth, straight into table coordinates.
        scale = -self._lut_scale * m_per_unit / (8.0 * self.m_per_px)
        delta = (self._fine.shape[0] - 1) / 2.0
        b = cv2.BORDER_REPLICATE
        u = cv2.Sobel(depth, cv2.CV_32F, 1, 0, ksize=3, scale=scale, delta=delta, borderType=b)
        v = cv2.Sobel(depth, cv2.CV_32F, 0, 1, ksize=3, scale=scale, delta=delta, borderType=b)
        return u, v

    def lookup(self, u: np.ndarray, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """RGB (h x w x 3 uint8) at table coordinates from :meth:`table_coords` (written into
        ``out`` when given)."""
        return cv2.remap(self._fine, u, v, cv2.INTER_NEAREST, out, borderMode=cv2.BORDER_REPLICATE)
