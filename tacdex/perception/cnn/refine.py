"""Sub-pixel refinement of a CNN contact line on a strip of the half-resolution image.

The contact CNN sees an 80 x 80 canvas (about 5.3 image px per cell on a GelSlim frame), so
its line is good to a degree or so. :class:`LineRefiner` sharpens it on the image itself,
guided by the CNN, at a small fixed cost: it resamples only a *strip* around the CNN line
(``cv2.warpAffine`` of the half-resolution image and reference into line coordinates: rows
across the line, columns along it), removes the dark markers there (a grey-level closing of
either image, with a kernel longer along the line than across it), takes their colour
difference normalised by the reference brightness, averages its columns in pairs, and
refits the line to the strip pixels within a band around the CNN line (its width from the
CNN's contact width and offset uncertainty), smoothed mostly along the line, thresholded
relative to the band's own signal over the noise of the strip's outer rows (a floor that
follows the noise, as the OpenCV contact region's): the principal axis of the
signal-weighted pixels gives the angle, and the ridge between the
edge's two flanks (:func:`tacdex.perception.line_fit.ridge_offset`) gives the offset.
On a noisy image the smoothing along the line is longer (``along_sigma_noisy_px``, with the
weight :meth:`LineRefiner.refine`'s ``noisy`` gives it), and a confirmed fit is fitted again
on a strip cut along it. Noise, light changes or marker residue outside the band cannot pull
the fit. When the band holds too little signal, or the refit turns further than
``max_turn_deg`` from the CNN line, the image does not confirm the line and
:meth:`LineRefiner.refine` says so (None).

A CNN line that is off by more than ``max_turn_deg`` (on faint or hard images the
network's angle can be a dozen degrees out while the image holds the edge plainly) gets a
second chance when the network itself is unsure of it: a refit that turns no further than
``rescue_sigmas`` of the CNN's own angle uncertainty (and ``rescue_turn_deg``) gets a fresh
strip cut around it and is fitted again there; the line is confirmed only if this second
fit turns less than ``rescue_agree_deg`` from the first. (A refit that turns many sigmas
from a confident network is pulled by something else in the band, such as the shading of
a contact that is not a plain edge, and stays withheld.)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.contact import LineEstimate
from tacdex.perception.io import reference_key
from tacdex.perception.line_fit import ridge_offset, wrap_line_angle
from tacdex.perception.order_stats import noise_floor, quantile


@dataclass(frozen=True)
class RefineConfig:
    """Refinement settings.

    Attributes:
        min_band_mm, max_band_mm: limits of the band's half-width (mm). The band must hold
            the whole contact: a cylinder's side pressed 1 mm is 7-10 mm wide, and a band
            that cuts it (the cap was 4 mm) leaves one flank's shading to the fit, which
            then turns or shifts off the line (6 mm chosen on development seeds 2000-2005,
            twenty-fourth session; ``docs/perception.md``).
        margin_mm: strip rows beyond the band on each side (noise statistics), and strip
            columns beyond the CNN line's ends (mm).
        relative: threshold inside the band as a fraction of its robust peak signal.
        iterations: band re-centring passes (3: with the 6 mm band a wide contact's fit
            may still move on the second pass; twenty-fourth session).
        max_turn_deg: largest accepted angle change from the CNN line (deg).
        min_pixels: fewest above-threshold band pixels of the strip (after the pooling:
            each stands for ``along_pool`` half-resolution px) for a refit.
        smooth_sigma_px: smoothing across the line (half-resolution px).
        along_sigma_px: smoothing along the line (half-resolution px) on a clean image.
        along_sigma_noisy_px: the same on a noisy one (``noisy`` = 1 in
            :meth:`LineRefiner.refine`; linear in between): the longer the smoothing along
            the line, the more of the camera's noise it averages away and the less of the
            line's ends and bends it resolves, so its best length grows with the noise.
            A confirmed fit with the longer smoothing is fitted again on a strip cut
            along it (the smoothing along the first strip pulls the fit towards the CNN
            line). 8 px chosen on development seeds 2000-2005 under ``--hard`` among 4, 6,
            8 and 10 by the most of the 30 line figures improved on 4 (20, 9 worse;
            detection 0.938 -> 0.949, angle p95 1.80 -> 1.51 deg, offset p95 0.372 ->
            0.288 mm, means of the six; ``benchmarks/cnn_line_replay.py``), the images as
            rendered all but untouched (twenty-fifth session; ``docs/perception.md``).
        along_pool: after the markers are removed, average the strip's columns (along
            the line) in groups of ``along_pool`` half-resolution px: the smoothing along
            the line leaves little to sample finer, and the fit's cost falls in proportion.
        adaptive_floor: scale the noise floor with the strip's local noise level (the
            brightness normalisation amplifies the camera's noise where the gel is dark;
            as :attr:`tacdex.perception.contact.ContactConfig.adaptive_floor`); False: one
            floor for the whole strip.
        rescue_turn_deg: largest turn from the CNN line of a refit that gets the second
            chance (deg; at most ``max_turn_deg``: no second chance).
        rescue_sigmas: ... and largest turn in units of the CNN line's angle uncertainty
            (``LineEstimate.angle_std_rad``; none given: no second chance).
        rescue_agree_deg: largest angle between the first refit and the second one, on
            the strip around the first, for the line to count as confirmed (deg).
    """

    min_band_mm: float = 1.0
    max_band_mm: float = 6.0
    margin_mm: float = 2.0
    relative: float = 0.25
    iterations: int = 3
    max_turn_deg: float = 8.0
    min_pixels: int = 12
    smooth_sigma_px: float = 0.7
    along_sigma_px: float = 4.0
    along_sigma_noisy_px: float = 8.0
    along_pool: int = 2
    adaptive_floor: bool = True
    rescue_turn_deg: float = 30.0
    rescue_sigmas: float = 3.0
    rescue_agree_deg: float = 2.0

    def __post_init__(self) -> None:
        if not (0 < self.min_band_mm <= self.max_band_mm):
            raise ConfigError(
                "min_band_mm", self.min_band_mm, f"in (0, max_band_mm={self.max_band_mm}]"
            )
        if not (math.isfinite(self.margin_mm) and 0.5 <= self.margin_mm <= 10):
            raise ConfigError("margin_mm", self.margin_mm, "in [0.5, 10] mm")
        if not (0 <= self.relative < 1):
            raise ConfigError("relative", self.relative, "a fraction in [0, 1)")
        if not (isinstance(self.iterations, int) and 1 <= self.iterations <= 10):
            raise ConfigError("iterations", self.iterations, "an integer in [1, 10]")
        if not (0 < self.max_turn_deg <= 90):
            raise ConfigError("max_turn_deg", self.max_turn_deg, "in (0, 90] deg")
        if not (0 < self.rescue_turn_deg <= 90):
            raise ConfigError("rescue_turn_deg", self.rescue_turn_deg, "in (0, 90] deg")
        if not (math.isfinite(self.rescue_sigmas) and self.rescue_sigmas >= 0):
            raise ConfigError("rescue_sigmas", self.rescue_sigmas, "a finite number >= 0")
        if not (0 < self.rescue_agree_deg <= self.max_turn_deg):
            raise ConfigError(
                "rescue_agree_deg",
                self.rescue_agree_deg,
                f"in (0, max_turn_deg={self.max_turn_deg}] deg",
            )
        if not (isinstance(self.min_pixels, int) and self.min_pixels >= 3):
            raise ConfigError("min_pixels", self.min_pixels, "an integer >= 3")
        if not (isinstance(self.along_pool, int) and 1 <= self.along_pool <= 4):
            raise ConfigError("along_pool", self.along_pool, "an integer in [1, 4]")
        for name in ("smooth_sigma_px", "along_sigma_px", "along_sigma_noisy_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.3 <= v <= 10):
                raise ConfigError(name, v, "in [0.3, 10] px")

    @classmethod
    def with_overrides(cls, pairs: list[str] | tuple[str, ...]) -> RefineConfig:
        """The default settings with some fields set from ``KEY=VALUE`` strings (each value
        parsed as its field's type: ``max_band_mm=4``, ``iterations=2``,
        ``adaptive_floor=false``), as the benchmarks' ``--refine`` options give them.

        Raises:
            ConfigError: an unknown key, a pair without ``=``, a value of the wrong type,
                or a value out of its field's range.
        """
        default = cls()
        names = sorted(f.name for f in dataclasses.fields(cls))
        kw: dict[str, object] = {}
        for pair in pairs:
            key, sep, value = pair.partition("=")
            if not sep or key not in names:
                raise ConfigError("refine", pair, f"KEY=VALUE with KEY one of {names}")
            kind = type(getattr(default, key))
            if kind is bool:
                if value.lower() not in ("1", "true", "yes", "0", "false", "no"):
                    raise ConfigError(key, value, "true or false")
                kw[key] = value.lower() in ("1", "true", "yes")
                continue
            try:
                kw[key] = kind(value)
            except ValueError:
                what = "an integer" if kind is int else "a number"
                raise ConfigError(key, value, what) from None
        return dataclasses.replace(default, **kw)


_MIN_FLOOR = 6.0  # lowest noise floor (relative colour difference, 0-1 scale x 255)
# closing kernel of the strip: 9 px along the line (columns) by 5 across (rows)
_CLOSE_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 5))
_SUM_CHANNELS = np.ones((1, 3), np.float32)


class _Strip(NamedTuple):
    """A strip of the image around a line (rows across it, columns along it)."""

    signed: np.ndarray  # smoothed signed colour difference, n_rows x n_cols x 3 float32
    diff: np.ndarray  # its absolute value summed over the channels (0-255 scale)
    live: np.ndarray  # bool: above the noise floor
    x: np.ndarray  # pixel centres, full-resolution px from the image centre (u)
    y: np.ndarray  # ... (v)
    band_px: float  # half-width of the band around the line (full-resolution px)


class _View(NamedTuple):
    """What every strip of one refinement is cut from."""

    img: np.ndarray  # the frame at half resolution
    shape: tuple[int, int]  # the full-resolution frame's (H, W)
    mm_per_px: float  # full-resolution scale
    width_m: float  # the CNN's contact width across the line (m)
    centre_px: tuple[float, float] | None  # the contact centroid (u, v px), or None
    along_sigma_px: float  # smoothing along the line (half-resolution px)


class LineRefiner:
    """Refine CNN lines on the image (keeps the processed reference between calls)."""

    def __init__(self, config: RefineConfig | None = None) -> None:
        self.config = config or RefineConfig()
        self._ref_key: tuple | None = None
        self._ref_half = np.zeros((0, 0, 3), np.uint8)
        self._gain = np.zeros((0, 0), np.float32)
        self._gain_median = 1.0

    def _reference(self, rgb_ref: np.ndarray, ref_half: np.ndarray | None) -> None:
        if ref_half is not None and ref_half is not rgb_ref and ref_half is self._ref_half:
            return  # the caller's cached reduction of the reference, as held last time
        key = reference_key(rgb_ref)
        if key == self._ref_key:
            return
        half = ref_half if ref_half is not None else _halve(rgb_ref)
        bright = cv2.GaussianBlur(half.astype(np.float32).mean(axis=2), (0, 0), 4.0)
        self._ref_half = half
        self._gain = (255.0 / np.maximum(bright, 8.0)).astype(np.float32)
        self._gain_median = float(np.median(self._gain))
        self._ref_key = key

    def refine(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        line: LineEstimate,
        width_m: float,
        half: np.ndarray | None = None,
        ref_half: np.ndarray | None = None,
        centre_px: tuple[float, float] | None = None,
        noisy: float = 0.0,
    ) -> LineEstimate | None:
        """The refined line, or None when the image does not confirm ``line``.

        Args:
            rgb, rgb_ref: uint8 image and no-contact reference (validated by the caller).
            mm_per_px: image scale.
            line: the CNN line (SI units) with its uncertainties.
            width_m: the CNN's contact width across the line (m).
            half, ref_half: ``rgb`` and ``rgb_ref`` at half resolution when already made
                (:func:`tacdex.perception.cnn.preprocess.halve`).
            centre_px: the contact centroid (u, v px), centring the strip along the line
                (default: the foot of the perpendicular from the image centre).
            noisy: how noisy the image is, from 0 (clean) to 1 (noisy): it sets the
                smoothing along the line between ``along_sigma_px`` and
                ``along_sigma_noisy_px`` (clipped to [0, 1]).
        """
        cfg = self.config
        self._reference(rgb_ref, ref_half)
        w = min(max(float(noisy), 0.0), 1.0) if math.isfinite(noisy) else 0.0
        view = _View(
            half if half is not None else _halve(rgb),
            rgb.shape[:2],
            mm_per_px,
            width_m,
            centre_px,
            (1.0 - w) * cfg.along_sigma_px + w * cfg.along_sigma_noisy_px,
        )
        strip = self._strip(view, line)
        refined = self._fit(strip, line, mm_per_px, cfg.max_turn_deg)
        if refined is None:
            return self._second_chance(view, line, strip)
        if view.along_sigma_px > cfg.along_sigma_px:
            # the smoothing runs along the strip's columns, the CNN line, and the longer it
            # is the more it pulls the fit towards that line: fit again on a strip cut along
            # the refit (kept when it confirms it)
            again = self._refit_along(view, refined, line, cfg.max_turn_deg)
            refined = refined if again is None else again
        return refined

    def _second_chance(self, view: _View, line: LineEstimate, strip: _Strip) -> LineEstimate | None:
        """A refit further out than ``max_turn_deg`` for an unsure CNN line, checked on a
        strip of its own (None: not confirmed)."""
        cfg = self.config
        sigma_deg = math.degrees(line.angle_std_rad)
        if math.isnan(sigma_deg):
            return None
        rescue_deg = min(cfg.rescue_turn_deg, cfg.rescue_sigmas * sigma_deg)
        if rescue_deg <= cfg.max_turn_deg:
            return None
        first = self._fit(strip, line, view.mm_per_px, rescue_deg)
        if first is None:
            return None
        return self._refit_along(view, first, line, cfg.rescue_agree_deg)

    def _refit_along(
        self, view: _View, fit: LineEstimate, line: LineEstimate, max_turn_deg: float
    ) -> LineEstimate | None:
        """``fit`` refitted on a strip cut along it (the CNN ``line``'s length and
        uncertainties set the strip's extent and band), turning at most ``max_turn_deg``."""
        guess = LineEstimate(
            fit.angle_rad, fit.offset_m, line.length_m, line.angle_std_rad, line.offset_std_m
        )
        return self._fit(self._strip(view, guess), guess, view.mm_per_px, max_turn_deg)

    def _strip(self, view: _View, line: LineEstimate) -> _Strip:
        """The colour difference on a strip around ``line``, and where it is above the noise
        (smoothed ``view.along_sigma_px`` half-resolution px along the line)."""
        cfg = self.config
        img, shape, mm_per_px, width_m, centre_px, along_sigma_px = view
        H, W = shape
        hh, hw = img.shape[:2]
        sx, sy = W / hw, H / hh  # full-resolution px per half-resolution px
        step = 0.5 * (sx + sy)
        m_px = mm_per_px * 1e-3
        o_std = line.offset_std_m if math.isfinite(line.offset_std_m) else 0.0
        half_band = 0.5 * max(width_m, 0.0) + 3.0 * o_std + 0.5e-3
        band_px = min(max(half_band * 1e3, cfg.min_band_mm), cfg.max_band_mm) / mm_per_px
        margin_px = cfg.margin_mm / mm_per_px
        a0, off0 = line.angle_rad, line.offset_m / m_px
        ca, sa = math.cos(a0), math.sin(a0)
        cx0, cy0 = (W - 1) / 2, (H - 1) / 2
        # strip geometry (full-resolution px): along-line extent around the contact centre
        foot = np.array([cx0 - sa * off0, cy0 + ca * off0])
        if centre_px is not None:
            s_mid = (centre_px[0] - foot[0]) * ca + (centre_px[1] - foot[1]) * sa
            s_half = 0.5 * max(line.length_m / m_px, 0.0) + margin_px
            s_half = min(s_half, math.hypot(W, H) / 2)
        else:  # the whole line across the image
            s_mid, s_half = 0.0, math.hypot(W, H) / 2
        n_cols = max(4, math.ceil(2 * s_half / step) + 1)
        n_rows = max(4, math.ceil(2 * (band_px + margin_px) / step) + 1)
        pool = cfg.along_pool
        n_cols += -n_cols % pool  # whole groups of columns
        s0 = s_mid - 0.5 * (n_cols - 1) * step
        t0 = -0.5 * (n_rows - 1) * step
        # full px of strip pixel (j, i): foot + (s0 + j step) d + (t0 + i step) n
        ox = foot[0] + s0 * ca - t0 * sa
        oy = foot[1] + s0 * sa + t0 * ca
        # ... and in half-resolution px: (u + 0.5) / sx - 0.5
        M = np.array(
            [
                [step * ca / sx, -step * sa / sx, (ox + 0.5) / sx - 0.5],
                [step * sa / sy, step * ca / sy, (oy + 0.5) / sy - 0.5],
            ]
        )
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        size = (n_cols, n_rows)
        a_img = cv2.warpAffine(img, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        b_img = cv2.warpAffine(
            self._ref_half, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE
        )
        gain = cv2.warpAffine(self._gain, M, size, flags=flags, borderMode=cv2.BORDER_REPLICATE)
        # markers removed by a grey-level closing (dark dots smaller than the kernel); the
        # kernel is longer along the line, where the contact's shading is long and a marker,
        # its rim and the gel's dimple around it are short
        a_c = cv2.morphologyEx(a_img, cv2.MORPH_CLOSE, _CLOSE_KERNEL)
        b_c = cv2.morphologyEx(b_img, cv2.MORPH_CLOSE, _CLOSE_KERNEL)
        fv = cv2.subtract(a_c, b_c, dtype=cv2.CV_32F)
        cv2.multiply(fv, cv2.merge((gain, gain, gain)), dst=fv)
        if pool > 1:  # average groups of columns: the smoothing along the line leaves
            # little to sample finer, and every later step's cost falls in proportion
            pooled = (n_cols // pool, n_rows)
            fv = cv2.resize(fv, pooled, interpolation=cv2.INTER_AREA)
            gain = cv2.resize(gain, pooled, interpolation=cv2.INTER_AREA)
        # full-resolution px of each (pooled) strip pixel's centre
        jj = (step * pool) * np.arange(n_cols // pool, dtype=np.float32)[None, :]
        jj += np.float32(step * (pool - 1) / 2)
        ii = step * np.arange(n_rows, dtype=np.float32)[:, None]
        x = (ox + jj * ca) - ii * sa
        y = (oy + jj * sa) + ii * ca
        inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
        # smoothing mostly along the line (strip columns): noise drops, the edge stays sharp
        along = along_sigma_px / pool  # in (pooled) strip columns
        signed = cv2.GaussianBlur(fv, (0, 0), sigmaX=along, sigmaY=cfg.smooth_sigma_px)
        diff = cv2.transform(np.abs(signed), _SUM_CHANNELS)
        diff[~inside] = 0.0
        # noise level: the strip's outer rows (beyond the band), where the CNN saw no contact;
        # with the adaptive floor measured on the difference over the relative gain (the
        # camera's noise, even in grey levels, times the brightness normalisation), so the
        # floor stands as many noise units above the noise at every pixel
        z = cv2.divide(diff, gain, scale=self._gain_median) if cfg.adaptive_floor else diff
        k_out = max(0, int((n_rows - 1) / 2 - (band_px + 0.5 * margin_px) / step))
        c = max(1, 2 // pool)  # every other half-resolution px along the line
        outer = np.concatenate([z[:k_out:2, ::c].ravel(), z[n_rows - k_out :: 2, ::c].ravel()])
        outer = outer[outer > 0]
        z_floor = noise_floor(outer, 6.0) if outer.size >= 8 else 0.0
        if cfg.adaptive_floor:  # above the floor, and never under the lowest one
            live = (z > z_floor) & (diff > _MIN_FLOOR)
        else:
            live = diff > max(_MIN_FLOOR, z_floor)
        # centred coordinates (px from the image centre), as the OpenCV detector's
        x -= cx0
        y -= cy0
        return _Strip(signed, diff, live, x, y, band_px)

    def _fit(
        self, strip: _Strip, line: LineEstimate, mm_per_px: float, max_turn_deg: float
    ) -> LineEstimate | None:
        """Refit ``line`` to the strip's signal in a band around it (None: not confirmed,
        including a refit that turns further than ``max_turn_deg`` from ``line``)."""
        cfg = self.config
        signed, diff, live, x, y, band_px = strip
        m_px = mm_per_px * 1e-3
        a, off_px = line.angle_rad, line.offset_m / m_px
        for it in range(cfg.iterations):
            ca, sa = math.cos(a), math.sin(a)
            band = (np.abs(-sa * x + ca * y - off_px) < band_px) & live
            above = diff[band]
            if above.size < cfg.min_pixels:
                return None
            # flat indices and take: a boolean mask of the 3-channel strip is ~5x slower
            sel = np.flatnonzero(band & (diff > cfg.relative * quantile(above, 0.9)))
            px, py = x.take(sel), y.take(sel)
            n = len(px)
            if n < cfg.min_pixels:
                return None
            # moments weighted by the signal: pixels that flicker across the threshold
            # with the noise carry little weight
            wt = diff.take(sel)
            wt /= wt.sum()
            cx, cy = float(wt @ px), float(wt @ py)
            dx, dy = px - cx, py - cy
            cxx, cyy, cxy = (
                float(wt @ (dx * dx)),
                float(wt @ (dy * dy)),
                float(wt @ (dx * dy)),
            )
            a_new = wrap_line_angle(0.5 * math.atan2(2 * cxy, cxx - cyy))
            turn = (a_new - line.angle_rad + math.pi / 2) % math.pi - math.pi / 2
            if abs(math.degrees(turn)) > max_turn_deg:
                return None
            a = a_new
            ca, sa = math.cos(a), math.sin(a)
            off_px = -sa * cx + ca * cy
            if it == cfg.iterations - 1:  # the ridge, once the band sits on the contact
                colour = np.take(signed.reshape(-1, 3), sel, axis=0)
                off_px += ridge_offset(colour, -sa * dx + ca * dy)
        tr, det = cxx + cyy, cxx * cyy - cxy * cxy
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        lam1, lam2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
        n *= cfg.along_pool  # the half-resolution pixels the strip's columns stand for
        return LineEstimate(
            a,
            off_px * m_px,
            line.length_m,
            math.sqrt(lam2 / (lam1 * n)),
            math.sqrt(lam2 / n) * m_px,
        )


def _halve(img: np.ndarray) -> np.ndarray:
    from tacdex.perception.cnn.preprocess import halve

    return halve(img)
