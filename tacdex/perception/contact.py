"""Contact region and geometry from a tactile image and its no-contact reference.

Pipeline (DESIGN.md §4): both images are reduced by ``scale`` (area averaging), the dark
markers are removed by a grey-level closing, the per-pixel colour difference is normalised
by the reference brightness (so vignetting and uneven light cancel), smoothed, thresholded
at a noise-adaptive level (cell by cell: the normalisation amplifies the camera's noise where
the gel is dark), cleaned with morphology and hole-filled. From the region's
moments come the centroid, area and an equivalent ellipse; a line-like region (box edge,
cylinder side) gives the contact line: angle from +u towards +v, signed offset from the
image centre along the normal ``n = (-sin a, cos a)`` and length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.io import reference_key, validate_mm_per_px, validate_pair
from tacdex.perception.line_fit import ridge_offset, wrap_line_angle
from tacdex.perception.markers import MarkerDetectorConfig, blob_stats, detect_markers_with_mask
from tacdex.perception.order_stats import quantile, robust_floor

CONTACT_TYPES: tuple[str, ...] = ("none", "point", "line", "patch")
_SUM_CHANNELS = np.ones((1, 3), np.float32)


@dataclass(frozen=True)
class ContactConfig:
    """Contact-region settings.

    Attributes:
        scale: integer image reduction before processing (1 = full resolution).
        marker_dilate_px: growth (full-resolution px) of the marker mask left out of the
            difference.
        smooth_sigma_px: Gaussian smoothing of the difference (reduced px).
        slip_smooth_sigma_px: on a noisy image, the smoothing (reduced px) of a second,
            coarser region, the one the slip state reads (:attr:`ContactEstimate.steady`,
            cut on a grid of half the reduced one's resolution): it takes in more of the
            contact's markers and changes less with the noise, while the contact's geometry
            keeps the finer region. Between the two :attr:`noise_levels` this smoothing
            goes linearly from ``smooth_sigma_px`` to ``slip_smooth_sigma_px``
            (:meth:`ContactDetector.slip_smoothing_px`); no second region below the first.
            None: no second region at any noise level.
        noise_levels: the difference's noise (:attr:`ContactEstimate.noise`) up to which an
            image counts as clean and from which it counts as noisy. The simulator's eval
            images (noise up to 5 grey levels) measure 0.4-4.5, those of ``tacdex eval
            --hard`` 10-20.
        threshold_sigmas: threshold in robust noise units of the difference.
        min_threshold: lowest threshold (relative colour difference, 0-1 scale x 255).
        relative: threshold as a fraction of the peak difference (keeps the region to the
            contact rather than its shaded skirt).
        core_relative: the same for the core region (where markers stick longest).
        min_area_mm2: smaller regions count as no contact.
        min_cells: so do regions of fewer cells of the reduced grid (a coarse image's noise
            speck of a few cells can exceed ``min_area_mm2`` there).
        line_elongation: major/minor axis ratio above which a region is a line.
        point_max_area_mm2: compact, filled regions up to this area are point-like.
        hollow_patch: a region whose raw (unfilled) mask covers less than this fraction of
            its filled area is a flat patch (a flat face shades only at its rim).
        adaptive_floor: scale the noise floor with the difference's local noise level (the
            brightness normalisation amplifies the camera's noise where the gel is dark,
            see :meth:`ContactDetector.region`); False: one floor for the whole image.
    """

    scale: int = 2
    marker_dilate_px: int = 1
    smooth_sigma_px: float = 1.0
    slip_smooth_sigma_px: float | None = 6.0
    noise_levels: tuple[float, float] = (6.0, 10.0)
    threshold_sigmas: float = 6.0
    min_threshold: float = 6.0
    relative: float = 0.25
    core_relative: float = 0.5
    min_area_mm2: float = 0.8
    min_cells: int = 12
    line_elongation: float = 3.0
    point_max_area_mm2: float = 150.0
    hollow_patch: float = 0.6
    adaptive_floor: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.scale, int) and 1 <= self.scale <= 8):
            raise ConfigError("scale", self.scale, "an integer in [1, 8]")
        if not (isinstance(self.marker_dilate_px, int) and self.marker_dilate_px >= 0):
            raise ConfigError("marker_dilate_px", self.marker_dilate_px, "an integer >= 0")
        for name in ("smooth_sigma_px", "threshold_sigmas", "min_threshold", "min_area_mm2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, v, "a finite number >= 0")
        v = self.slip_smooth_sigma_px
        if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise ConfigError("slip_smooth_sigma_px", v, "a finite number >= 0, or None")
        lv = self.noise_levels
        if not (
            isinstance(lv, tuple)
            and len(lv) == 2
            and all(isinstance(x, int | float) and math.isfinite(x) for x in lv)
            and 0 <= lv[0] < lv[1]
        ):
            raise ConfigError("noise_levels", lv, "a pair (clean, noisy) with 0 <= clean < noisy")
        if not (isinstance(self.min_cells, int) and self.min_cells >= 1):
            raise ConfigError("min_cells", self.min_cells, "an integer >= 1")
        if not (math.isfinite(self.line_elongation) and self.line_elongation > 1):
            raise ConfigError("line_elongation", self.line_elongation, "a number > 1")
        if not (0 <= self.relative < 1):
            raise ConfigError("relative", self.relative, "a fraction in [0, 1)")
        if not (0 <= self.hollow_patch <= 1):
            raise ConfigError("hollow_patch", self.hollow_patch, "a fraction in [0, 1]")


@dataclass
class LineEstimate:
    """Contact line in the sensor frame (SI units).

    ``angle_rad`` in [-pi/2, pi/2) from +u (x) towards +v (y); ``offset_m`` signed distance
    from the image centre along ``n = (-sin, cos)``; ``length_m`` along the line.
    ``angle_std_rad`` and ``offset_std_m`` are fit uncertainties (1 sigma).
    """

    angle_rad: float
    offset_m: float
    length_m: float
    angle_std_rad: float = float("nan")
    offset_std_m: float = float("nan")

    def as_array(self) -> np.ndarray:
        """``(angle_rad, offset_m, length_m)`` as in :attr:`TactileFrame.contact_line`."""
        return np.array([self.angle_rad, self.offset_m, self.length_m], np.float64)


@dataclass
class EllipseEstimate:
    """Equivalent ellipse of the region: centre (u, v), full axes (major, minor), angle."""

    center_px: tuple[float, float]
    axes_px: tuple[float, float]
    angle_rad: float


@dataclass
class ContactEstimate:
    """Contact geometry of one frame.

    ``mask_small`` is the region on the reduced grid (``scale`` px per cell); :attr:`mask`
    gives it at full resolution (H x W bool). ``noise`` is the robust standard deviation
    of the difference's noise where the gel has its typical brightness (the difference's
    units: a colour difference relative to the local brightness, 0-255 scale, summed over
    the channels; :meth:`ContactDetector.region`). On a noisy image ``steady`` is the
    same contact cut again from a more smoothed difference on a coarser grid
    (``slip_smooth_sigma_px`` of :class:`ContactConfig`): a larger region that changes
    less with the noise, which the slip state reads; None on a clean image, and where
    either region finds no contact (the slip state and the contact then agree on it).
    """

    contact: bool
    type: str
    centroid_px: tuple[float, float] | None
    area_px: float
    area_mm2: float
    line: LineEstimate | None
    ellipse: EllipseEstimate | None
    mask_small: np.ndarray
    scale: int
    shape: tuple[int, int]
    core_small: np.ndarray | None = None
    noise: float = math.nan
    steady: ContactEstimate | None = None

    @property
    def mask(self) -> np.ndarray:
        """Contact region at full resolution, H x W bool."""
        h, w = self.shape
        m = self.mask_small.astype(np.uint8)
        if self.scale > 1:
            m = cv2.resize(
                m,
                (w // self.scale * self.scale, h // self.scale * self.scale),
                interpolation=cv2.INTER_NEAREST,
            )
            m = cv2.copyMakeBorder(m, 0, h - m.shape[0], 0, w - m.shape[1], cv2.BORDER_REPLICATE)
        return m.astype(bool)

    def mask_at(
        self, points_px: np.ndarray, erode_px: float = 0.0, core: bool = False
    ) -> np.ndarray:
        """True for each (u, v) point inside the region (optionally eroded by ``erode_px``).

        ``core=True`` uses the core region (the strongest part of the contact signal, where
        the object presses hardest) instead of the whole region.
        """
        src = self.core_small if core and self.core_small is not None else self.mask_small
        m = src
        k = round(2 * erode_px / self.scale) | 1
        if erode_px > 0 and k >= 3:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
            m = cv2.erode(src.astype(np.uint8), kernel)
        pts = np.asarray(points_px, np.float64).reshape(-1, 2)
        j = np.clip((pts[:, 0] // self.scale).astype(np.int64), 0, m.shape[1] - 1)
        i = np.clip((pts[:, 1] // self.scale).astype(np.int64), 0, m.shape[0] - 1)
        ok = np.all(np.isfinite(pts), axis=1)
        return ok & (m[i, j] > 0)

    def to_json(self) -> dict[str, object]:
        """The ``tacdex estimate --json`` fields (display units in the key names)."""
        line = None
        if self.line is not None:
            line = {
                "angle_deg": math.degrees(self.line.angle_rad),
                "offset_mm": self.line.offset_m * 1e3,
                "length_mm": self.line.length_m * 1e3,
            }
        ellipse = None
        if self.ellipse is not None:
            ellipse = {
                "center_px": [float(c) for c in self.ellipse.center_px],
                "axes_px": [float(a) for a in self.ellipse.axes_px],
                "angle_deg": math.degrees(self.ellipse.angle_rad),
            }
        return {
            "contact": bool(self.contact),
            "type": self.type,
            "centroid_px": None
            if self.centroid_px is None
            else [float(c) for c in self.centroid_px],
            "area_px": float(self.area_px),
            "area_mm2": float(self.area_mm2),
            "line": line,
            "ellipse": ellipse,
        }


class _Reference(NamedTuple):
    """The no-contact reference as the difference needs it (reduced grid)."""

    reduced: np.ndarray  # H' x W' x 3 uint8
    gain: np.ndarray  # 255 / local brightness, float32
    valid: np.ndarray  # 1 away from the reference's markers, 0 on them, float32
    noise: np.ndarray  # the difference's noise relative to its median level (gain / median)
    gain_half: np.ndarray  # ``gain`` and ``noise`` on the half grid (see ``_half``)
    noise_half: np.ndarray


def _half(a: np.ndarray) -> np.ndarray:
    """2 x 2 block means of a reduced-grid array (its whole blocks): the grid of the
    second region, ``ContactEstimate.steady``."""
    h2, w2 = a.shape[0] // 2, a.shape[1] // 2
    return cv2.resize(a[: 2 * h2, : 2 * w2], (w2, h2), interpolation=cv2.INTER_AREA)


class ContactDetector:
    """Contact region and geometry from (image, reference); caches the processed reference."""

    def __init__(
        self, config: ContactConfig | None = None, markers: MarkerDetectorConfig | None = None
    ) -> None:
        self.config = config or ContactConfig()
        self.marker_config = markers or MarkerDetectorConfig()
        self._ref_key: tuple[int, tuple[int, ...], bytes] | None = None
        self._ref_proc: _Reference | None = None
        #: signed, smoothed per-channel difference of the last call (reduced grid, H' x W' x 3)
        self.signed = np.zeros((0, 0, 3), np.float32)
        #: core region of the last call (reduced grid, bool)
        self.core = np.zeros((0, 0), bool)
        #: the difference's noise in the last call to :meth:`region` (see ``noise`` of
        #: :class:`ContactEstimate`)
        self.noise = math.nan

    def slip_smoothing_px(self, noise: float) -> float | None:
        """The smoothing (reduced px) of the second region, the one the slip state reads,
        for an image whose difference has this noise (:attr:`ContactEstimate.noise`).

        None for no second region: a clean image, a NaN figure or ``slip_smooth_sigma_px``
        None. Linear from ``smooth_sigma_px`` at the first of ``noise_levels`` to
        ``slip_smooth_sigma_px`` at the second, held beyond.
        """
        cfg = self.config
        if cfg.slip_smooth_sigma_px is None or not noise > cfg.noise_levels[0]:
            return None
        w = float(np.interp(noise, cfg.noise_levels, (0.0, 1.0)))
        return cfg.smooth_sigma_px + w * (cfg.slip_smooth_sigma_px - cfg.smooth_sigma_px)

    def _reduce(self, img: np.ndarray) -> np.ndarray:
        s = self.config.scale
        if s == 1:
            return img
        # block averages (INTER_AREA at an exact integer factor) of the whole blocks: reduced
        # pixel (i, j) is the mean of full-resolution rows s i .. s i + s - 1 and columns
        # s j .. s j + s - 1, as the geometry assumes. (A resize of a whole odd-sized image
        # is not: at 427 columns to 213 its samples drift by up to a full-resolution pixel.)
        h, w = img.shape[:2]
        img = img[: h // s * s, : w // s * s]
        return cv2.resize(img, (w // s, h // s), interpolation=cv2.INTER_AREA)

    def _valid(self, marker_mask: np.ndarray | None, rgb: np.ndarray) -> np.ndarray:
        """Reduced float32 weight map: 1 away from markers, 0 on them."""
        if marker_mask is None:
            marker_mask = detect_markers_with_mask(rgb, self.marker_config).mask
        k = self.config.marker_dilate_px
        if k > 0:
            marker_mask = cv2.dilate(marker_mask, np.ones((2 * k + 1, 2 * k + 1), np.uint8))
        return self._reduce(cv2.bitwise_not(marker_mask)).astype(np.float32) / 255

    def _reference(self, rgb_ref: np.ndarray) -> _Reference:
        key = reference_key(rgb_ref)
        if key != self._ref_key or self._ref_proc is None:
            ref = self._reduce(rgb_ref)
            bright = cv2.GaussianBlur(ref.astype(np.float32).mean(axis=2), (0, 0), 8.0)
            gain = (255.0 / np.maximum(bright, 8.0)).astype(np.float32)
            # a camera's noise is about the same in grey levels all over the image, so the
            # brightness normalisation amplifies it where the gel is dark (vignetted
            # corners, the far side of uneven light) and damps it where the gel is bright
            noise = (gain / float(np.median(gain))).astype(np.float32)
            valid = self._valid(None, rgb_ref)
            self._ref_proc = _Reference(ref, gain, valid, noise, _half(gain), _half(noise))
            self._ref_key = key
        return self._ref_proc

    def difference(
        self, rgb: np.ndarray, rgb_ref: np.ndarray, marker_mask: np.ndarray | None = None
    ) -> np.ndarray:
        """Brightness-normalised colour difference on the reduced grid (0-255 scale).

        The signed per-channel difference is averaged over marker-free pixels (normalised
        convolution, so markers of either frame leave no trace), then its absolute values
        are summed over the channels. ``marker_mask`` (H x W uint8, non-zero on markers of
        ``rgb``) is computed when not given.
        """
        fv, valid, gain = self._unsmoothed(rgb, self._reference(rgb_ref), marker_mask)
        return self._sum(self._smoothed(fv, valid, gain, self.config.smooth_sigma_px))

    def _unsmoothed(
        self, rgb: np.ndarray, reference: _Reference, marker_mask: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(signed difference, marker-free weights, gain) on the reduced grid, unsmoothed:
        the image minus the reference (H' x W' x 3 float32 grey levels, zero on markers of
        either), the weights (1 clear of markers, 0 on them) and the reference's gain."""
        ref, gain, valid_ref = reference.reduced, reference.gain, reference.valid
        valid = self._valid(marker_mask, rgb)
        np.multiply(valid, valid_ref, out=valid)
        valid3 = cv2.merge((valid, valid, valid))
        fv = cv2.subtract(self._reduce(rgb), ref, dtype=cv2.CV_32F)
        cv2.multiply(fv, valid3, dst=fv)
        return fv, valid, gain

    @staticmethod
    def _smoothed(fv: np.ndarray, valid: np.ndarray, gain: np.ndarray, sigma: float) -> np.ndarray:
        """The signed difference smoothed by ``sigma`` reduced px (at least 0.5) over the
        marker-free cells (normalised convolution) and normalised by the brightness."""
        s = max(sigma, 0.5)
        d = cv2.GaussianBlur(fv, (0, 0), s)
        wsum = cv2.GaussianBlur(valid, (0, 0), s)
        # marker holes are filled from a coarser scale (normalised convolution at two
        # scales), so the static marker grid leaves no bead pattern along the contact; the
        # coarse blur runs on the half-resolution pyramid level, weighted there (a quarter
        # of the pixels) and brought back with pyrUp. pyrDown and pyrUp each blur with a
        # variance of 1 px^2, so the half-level sigma makes the total (3 s)^2 px^2.
        h, w = valid.shape
        a = 0.05
        sh = math.sqrt(max((3 * s) ** 2 - 2.0, 0.25)) / 2
        cf = cv2.GaussianBlur(cv2.pyrDown(fv), (0, 0), sh)
        cw = cv2.GaussianBlur(cv2.pyrDown(valid), (0, 0), sh)
        cv2.multiply(cf, (a, a, a, 0), dst=cf)
        cv2.multiply(cw, a, dst=cw)
        cv2.add(d, cv2.pyrUp(cf, dstsize=(w, h)), dst=d)
        cv2.add(wsum, cv2.pyrUp(cw, dstsize=(w, h)), dst=wsum)
        cv2.max(wsum, 1e-3, dst=wsum)
        g = cv2.divide(gain, wsum)
        cv2.multiply(d, cv2.merge((g, g, g)), dst=d)
        return d

    def _sum(self, signed: np.ndarray) -> np.ndarray:
        """Keep ``signed`` as :attr:`signed` and return its absolute values summed over the
        channels (the difference the region is cut from)."""
        self.signed = signed
        return cv2.transform(np.abs(signed), _SUM_CHANNELS)

    def region(self, diff: np.ndarray, noise: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Binary contact region (uint8 0/1, reduced grid) and its raw-fill fraction.

        The noise floor is ``threshold_sigmas`` robust standard deviations of the
        difference above its median. The argument ``noise`` (reduced grid; the
        reference's gain over its median) is the difference's noise level cell by cell
        relative to the typical one: the floor is then measured on ``diff / noise`` and
        scaled back by ``noise``, so it stands the same number of noise units above the
        noise everywhere (a constant false-alarm rate: higher in dark, vignetted corners,
        lower on the bright gel). None: one floor for the whole image. The robust
        standard deviation (where the gel has its typical brightness) is kept as the
        attribute :attr:`noise`.
        """
        cfg = self.config
        sub = diff[::3, ::3]
        if noise is not None:
            sub = sub / noise[::3, ::3]
        z_floor, self.noise = robust_floor(sub.ravel(), cfg.threshold_sigmas)
        floor = max(cfg.min_threshold, z_floor)
        if noise is None:
            floor_map: float | np.ndarray = floor
        else:
            floor_map = np.multiply(noise, z_floor, dtype=np.float32)
            np.maximum(floor_map, cfg.min_threshold, out=floor_map)
        above = diff[diff > floor_map]
        # robust peak: a high percentile of the contact signal, not the maximum (one stray
        # marker residue must not move the threshold)
        peak = quantile(above, 0.9) if above.size >= 10 else floor
        thresh = max(floor, cfg.relative * peak)
        # compared in float32, as cv2.threshold compares a float32 image
        limit = np.maximum(floor_map, np.float32(cfg.relative * peak))
        raw = np.greater(diff, limit).view(np.uint8)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
        raw = cv2.morphologyEx(raw, cv2.MORPH_OPEN, kernel)
        # 16-bit labels (a W x H binary image holds at most W H / 4 8-connected blobs)
        ltype = cv2.CV_16U if raw.size < 4 * 65535 else cv2.CV_32S
        n, labels = cv2.connectedComponents(raw, connectivity=8, ltype=ltype)
        if n <= 1:
            return np.zeros_like(raw), 1.0
        areas = blob_stats(labels, raw, n, 0.0)[0][1:, 0]  # (OpenCV's statistics: 2x slower)
        keep = np.flatnonzero(areas >= max(0.15 * areas.max(), 4)) + 1
        if len(keep) < n - 1:  # drop the small components (else keep the mask as it is)
            lut = np.zeros(n, np.uint8)
            lut[keep] = 1
            raw = lut[labels]
        filled = raw.copy()
        contours, _ = cv2.findContours(raw, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
        fill = cv2.countNonZero(raw) / max(cv2.countNonZero(filled), 1)
        self.core = (filled > 0) & (diff > max(thresh, cfg.core_relative * peak))
        return filled, fill

    def estimate(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        marker_mask: np.ndarray | None = None,
    ) -> ContactEstimate:
        """Contact geometry of ``rgb`` against the no-contact ``rgb_ref`` (mm_per_px scale).

        ``marker_mask`` (H x W uint8) marks the markers of ``rgb`` when already detected.
        """
        rgb, rgb_ref = validate_pair(rgb, rgb_ref)
        mm_per_px = validate_mm_per_px(mm_per_px)
        cfg = self.config
        h, w = rgb.shape[:2]
        reference = self._reference(rgb_ref)
        fv, valid, gain = self._unsmoothed(rgb, reference, marker_mask)
        noise_map = reference.noise if cfg.adaptive_floor else None
        diff = self._sum(self._smoothed(fv, valid, gain, cfg.smooth_sigma_px))
        est = self._contact(diff, noise_map, (h, w), mm_per_px, cfg.scale)
        est.noise = self.noise
        sigma = self.slip_smoothing_px(est.noise)
        if sigma is not None and est.contact:
            kept = self.signed, self.core, self.noise  # "of the last call": the contact's own
            steady = self._steady(fv, valid, reference, sigma, (h, w), mm_per_px)
            self.signed, self.core, self.noise = kept
            # the slip state and the contact agree on whether there is one
            est.steady = steady if steady.contact else None
        return est

    def _steady(
        self,
        fv: np.ndarray,
        valid: np.ndarray,
        reference: _Reference,
        sigma: float,
        shape: tuple[int, int],
        mm_per_px: float,
    ) -> ContactEstimate:
        """The contact cut again on a grid of half the reduced one's resolution (2 x 2
        block means of its cells), from the difference smoothed by ``sigma`` reduced px in
        all: the block mean's own smoothing (a 2-cell box, 0.5 cell standard deviation)
        and a Gaussian on the half grid. Its line's offset is the region's centre line's
        (no ridge fit: the slip state reads the line's angle only)."""
        s_half = math.sqrt(max(sigma * sigma - 0.25, 0.0)) / 2
        signed = self._smoothed(_half(fv), _half(valid), reference.gain_half, s_half)
        noise = reference.noise_half if self.config.adaptive_floor else None
        return self._contact(
            self._sum(signed), noise, shape, mm_per_px, 2 * self.config.scale, ridge=False
        )

    def _contact(
        self,
        diff: np.ndarray,
        noise_map: np.ndarray | None,
        shape: tuple[int, int],
        mm_per_px: float,
        scale: int,
        ridge: bool = True,
    ) -> ContactEstimate:
        """The contact region cut from ``diff`` (a grid of ``scale`` px a cell) and its
        geometry (:attr:`signed` holds the signed difference ``diff`` was summed from;
        ``ridge`` False: a line's offset is the region's centre line's)."""
        cfg = self.config
        small, fill = self.region(diff, noise_map)
        mom = cv2.moments(small, binaryImage=True)
        area_px = float(mom["m00"]) * scale**2
        area_mm2 = area_px * mm_per_px**2
        # ``min_cells`` counts cells of the reduced grid
        if mom["m00"] * (scale / cfg.scale) ** 2 < cfg.min_cells or area_mm2 < cfg.min_area_mm2:
            empty = np.zeros_like(small)
            return ContactEstimate(False, "none", None, 0.0, 0.0, None, None, empty, scale, shape)
        return self._geometry(small, mom, fill, shape, mm_per_px, scale, ridge)

    def _geometry(
        self,
        small: np.ndarray,
        mom: dict[str, float],
        fill: float,
        shape: tuple[int, int],
        mm_per_px: float,
        scale: int,
        ridge: bool = True,
    ) -> ContactEstimate:
        cfg = self.config
        s = scale
        h, w = shape
        m00 = mom["m00"]
        # reduced pixel (i, j) covers full-res pixels s*i .. s*i+s-1: centre s*i + (s-1)/2
        cu = mom["m10"] / m00 * s + (s - 1) / 2
        cv = mom["m01"] / m00 * s + (s - 1) / 2
        cxx = mom["mu20"] / m00 * s * s
        cyy = mom["mu02"] / m00 * s * s
        cxy = mom["mu11"] / m00 * s * s
        angle = 0.5 * math.atan2(2 * cxy, cxx - cyy)
        tr, det = cxx + cyy, cxx * cyy - cxy * cxy
        disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
        lam1, lam2 = tr / 2 + disc, max(tr / 2 - disc, 1e-9)
        major, minor = 4 * math.sqrt(lam1), 4 * math.sqrt(lam2)
        area_px = m00 * s * s
        area_mm2 = area_px * mm_per_px**2
        elong = math.sqrt(lam1 / lam2)
        ellipse = EllipseEstimate((cu, cv), (major, minor), wrap_line_angle(angle))
        line = None
        if elong >= cfg.line_elongation:
            kind = "line"
            a = wrap_line_angle(angle)
            ca, sa = math.cos(a), math.sin(a)
            m_px = mm_per_px * 1e-3
            x0, y0 = (w - 1) / 2, (h - 1) / 2
            xy = cv2.findNonZero(small).reshape(-1, 2)  # row-major order, as np.nonzero
            xs, ys = xy[:, 0], xy[:, 1]
            pu = xs * s + (s - 1) / 2 - cu
            pv = ys * s + (s - 1) / 2 - cv
            t_n = -sa * pu + ca * pv
            t0 = ridge_offset(self.signed[ys, xs], t_n, near_px=1.5 * s) if ridge else 0.0
            offset = (-sa * (cu - x0) + ca * (cv - y0) + t0) * m_px
            proj = pu * ca + pv * sa
            length_px = float(proj.max() - proj.min()) + s
            n = max(m00, 2.0)
            angle_std = math.sqrt(lam2 / (lam1 * n))
            offset_std = math.sqrt(lam2 / n) * m_px
            line = LineEstimate(a, offset, max(length_px, 0.0) * m_px, angle_std, offset_std)
        elif fill < cfg.hollow_patch or area_mm2 > cfg.point_max_area_mm2:
            kind = "patch"  # a flat face shades only at its rim: a hollow region
        else:
            kind = "point"  # a curved tip shades all over its compact region
        return ContactEstimate(
            True, kind, (cu, cv), area_px, area_mm2, line, ellipse, small, s, (h, w), self.core
        )
