"""Sub-pixel refinement of a CNN contact line on the full difference image.

The contact CNN sees a 96 x 96 canvas (about 4.4 image px per cell on a GelSlim frame), so
its line is good to a degree or so. :class:`LineRefiner` sharpens it on the image itself,
guided by the CNN: it takes the marker-free, brightness-normalised colour difference of
:class:`tacdex.perception.contact.ContactDetector` (half resolution), keeps only a band
around the CNN line (its width from the CNN's contact width and offset uncertainty),
thresholds inside the band relative to the band's own signal, and refits the line to
those pixels: the principal axis gives the angle, and the ridge between the edge's two
flanks (:func:`tacdex.perception.contact.ridge_offset`) gives the offset. Noise, light
changes or marker residue outside the band cannot pull the fit; when the band holds too
little signal, or the refit moves further than the CNN's uncertainty allows, the CNN line
is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.contact import ContactDetector, LineEstimate, ridge_offset, wrap_line_angle


@dataclass(frozen=True)
class RefineConfig:
    """Refinement settings.

    Attributes:
        min_band_mm, max_band_mm: limits of the band's half-width (mm).
        relative: threshold inside the band as a fraction of its robust peak signal.
        iterations: band re-centring passes.
        max_turn_deg: largest accepted angle change from the CNN line (deg).
        min_pixels: fewest above-threshold band pixels (half resolution) for a refit.
    """

    min_band_mm: float = 1.0
    max_band_mm: float = 4.0
    relative: float = 0.25
    iterations: int = 2
    max_turn_deg: float = 8.0
    min_pixels: int = 12

    def __post_init__(self) -> None:
        if not (0 < self.min_band_mm <= self.max_band_mm):
            raise ConfigError(
                "min_band_mm", self.min_band_mm, f"in (0, max_band_mm={self.max_band_mm}]"
            )
        if not (0 <= self.relative < 1):
            raise ConfigError("relative", self.relative, "a fraction in [0, 1)")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 10):
            raise ConfigError("iterations", self.iterations, "an integer in [1, 10]")
        if not (0 < self.max_turn_deg <= 90):
            raise ConfigError("max_turn_deg", self.max_turn_deg, "in (0, 90] deg")
        if not (isinstance(self.min_pixels, int) and self.min_pixels >= 3):
            raise ConfigError("min_pixels", self.min_pixels, "an integer >= 3")


class LineRefiner:
    """Refine CNN lines on the image (keeps a processed reference between calls)."""

    def __init__(self, config: RefineConfig | None = None) -> None:
        self.config = config or RefineConfig()
        self.detector = ContactDetector()
        self._grid_key: tuple[int, ...] | None = None
        self._xy: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))

    def _grid(self, small: tuple[int, int], full: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        key = (*small, *full)
        if key != self._grid_key:
            s = self.detector.config.scale
            h, w = small
            H, W = full
            vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
            self._xy = (uu * s + (s - 1) / 2 - (W - 1) / 2, vv * s + (s - 1) / 2 - (H - 1) / 2)
            self._grid_key = key
        return self._xy

    def refine(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        line: LineEstimate,
        width_m: float,
        marker_mask: np.ndarray | None = None,
    ) -> LineEstimate:
        """The refined line (or ``line`` unchanged when the image cannot support a refit).

        Args:
            rgb, rgb_ref: uint8 image and no-contact reference (validated by the caller).
            mm_per_px: image scale.
            line: the CNN line (SI units) with its uncertainties.
            width_m: the CNN's contact width across the line (m).
            marker_mask: H x W uint8 marker mask of ``rgb`` when already detected.
        """
        cfg = self.config
        m_px = mm_per_px * 1e-3
        diff = self.detector.difference(rgb, rgb_ref, marker_mask)
        x, y = self._grid(diff.shape, rgb.shape[:2])
        sub = diff[::3, ::3]
        med = float(np.median(sub))
        floor = max(6.0, med + 6.0 * 1.4826 * float(np.median(np.abs(sub - med))))
        o_std = line.offset_std_m if math.isfinite(line.offset_std_m) else 0.0
        half = 0.5 * max(width_m, 0.0) + 3.0 * o_std + 0.5e-3
        band_px = float(np.clip(half * 1e3, cfg.min_band_mm, cfg.max_band_mm)) / mm_per_px
        a, off_px = line.angle_rad, line.offset_m / m_px
        t0 = 0.0
        for _ in range(cfg.iterations):
            ca, sa = math.cos(a), math.sin(a)
            t_n = -sa * x + ca * y - off_px
            band = np.abs(t_n) < band_px
            vals = diff[band]
            above = vals[vals > floor]
            if above.size < cfg.min_pixels:
                return line
            thresh = max(floor, cfg.relative * float(np.percentile(above, 90)))
            sel = band & (diff > thresh)
            n = int(sel.sum())
            if n < cfg.min_pixels:
                return line
            px, py = x[sel], y[sel]
            cx, cy = float(px.mean()), float(py.mean())
            dx, dy = px - cx, py - cy
            cxx, cyy, cxy = (
                float((dx * dx).mean()),
                float((dy * dy).mean()),
                float((dx * dy).mean()),
            )
            a_new = wrap_line_angle(0.5 * math.atan2(2 * cxy, cxx - cyy))
            turn = (a_new - line.angle_rad + math.pi / 2) % math.pi - math.pi / 2
            if abs(math.degrees(turn)) > cfg.max_turn_deg:
                return line
            a = a_new
            ca, sa = math.cos(a), math.sin(a)
            t0 = ridge_offset(self.detector.signed[sel], -sa * dx + ca * dy)
            off_px = -sa * cx + ca * cy + t0
        tr, det = cxx + cyy, cxx * cyy - cxy * cxy
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        lam1, lam2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
        return LineEstimate(
            a,
            off_px * m_px,
            line.length_m,
            math.sqrt(lam2 / (lam1 * n)),
            math.sqrt(lam2 / n) * m_px,
        )
