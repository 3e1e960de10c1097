"""Marker detection (sub-pixel centroids) and tracking against the reference grid.

Detection (DESIGN.md §4): high-pass the grey image by subtracting a box blur, threshold,
label blobs with ``cv2.connectedComponentsWithStats``, reject blobs of the wrong size or
shape, and take intensity-weighted centroids (sub-pixel). The threshold adapts to the
image noise, so uneven light, vignetting and sensor noise do not need tuning.

Tracking: every reference marker is predicted (from the reference, the previous frame and
its velocity, or its neighbours' flow), matched to the nearest detection inside a gate
(one detection per marker), matches that disagree with their neighbours' flow are
rejected (merged or occluded markers), the flow is propagated outwards from confident
matches, and markers still lost are inferred from their neighbours and flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from tacdex.errors import ConfigError, InputError
from tacdex.perception.io import validate_rgb


@dataclass(frozen=True)
class MarkerDetectorConfig:
    """Marker detector settings (pixels).

    Attributes:
        window_px: box-blur window of the high-pass (odd, > marker diameter).
        min_area_px: smallest accepted blob area.
        max_area_px: largest accepted blob area (merged or shadow blobs are larger).
        threshold_sigmas: threshold in units of the robust high-pass noise level.
        min_contrast: lowest accepted threshold (0-255 grey levels).
    """

    window_px: int = 15
    min_area_px: int = 4
    max_area_px: int = 400
    threshold_sigmas: float = 6.0
    min_contrast: float = 12.0

    def __post_init__(self) -> None:
        if not (isinstance(self.window_px, int) and self.window_px >= 3 and self.window_px % 2):
            raise ConfigError("window_px", self.window_px, "an odd integer >= 3")
        if not (isinstance(self.min_area_px, int) and self.min_area_px >= 1):
            raise ConfigError("min_area_px", self.min_area_px, "an integer >= 1")
        if not (isinstance(self.max_area_px, int) and self.max_area_px > self.min_area_px):
            raise ConfigError("max_area_px", self.max_area_px, f"an integer > {self.min_area_px}")
        if not (np.isfinite(self.threshold_sigmas) and self.threshold_sigmas > 0):
            raise ConfigError("threshold_sigmas", self.threshold_sigmas, "a finite number > 0")
        if not (np.isfinite(self.min_contrast) and 0 < self.min_contrast < 255):
            raise ConfigError("min_contrast", self.min_contrast, "a number in (0, 255)")


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """Grey level (uint8) of an RGB image: the channel mean, equal weights."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@dataclass
class MarkerDetection:
    """Detected markers: (N, 2) float32 sub-pixel centres (u, v), their H x W uint8 mask
    (255 on marker pixels) and the median marker radius (px, from the blob areas)."""

    centroids_px: np.ndarray
    mask: np.ndarray
    radius_px: float = 0.0


def splat_discs(mask: np.ndarray, centres_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Set (to 255, in place) the pixels of ``mask`` within ``radius_px`` of each centre."""
    pts = np.asarray(centres_px, np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return mask
    r = math.ceil(radius_px)
    oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
    disc = ox**2 + oy**2 <= radius_px**2
    ox, oy = ox[disc], oy[disc]
    cu = np.rint(pts[:, 0]).astype(np.int64)[:, None] + ox[None, :]
    cv = np.rint(pts[:, 1]).astype(np.int64)[:, None] + oy[None, :]
    h, w = mask.shape[:2]
    ok = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
    mask[cv[ok], cu[ok]] = 255
    return mask


def detect_markers_with_mask(
    rgb_or_gray: np.ndarray, config: MarkerDetectorConfig | None = None
) -> MarkerDetection:
    """Detect dark marker dots: sub-pixel centres and the mask of accepted marker pixels.

    Args:
        rgb_or_gray: H x W x 3 RGB or H x W grey uint8 image.
        config: detector settings (defaults suit GelSlim 3.0 at 0.106 mm/px).
    """
    cfg = config or MarkerDetectorConfig()
    if isinstance(rgb_or_gray, np.ndarray) and rgb_or_gray.ndim == 2:
        gray = validate_rgb(rgb_or_gray, "image")[:, :, 0]
    else:
        gray = to_gray(validate_rgb(rgb_or_gray, "image"))
    blur = cv2.blur(gray, (cfg.window_px, cfg.window_px))
    hp = cv2.subtract(blur, gray)  # markers are darker than their surroundings: hp > 0
    # Robust noise level of the background: the median high-pass value (markers cover only
    # a small fraction of the image).
    hist = np.bincount(hp[::2, ::2].ravel(), minlength=256)
    cdf = np.cumsum(hist)
    median = float(np.searchsorted(cdf, cdf[-1] * 0.5))
    thresh = max(cfg.min_contrast, cfg.threshold_sigmas * 1.4826 * max(median, 0.5))
    _, binary = cv2.threshold(hp, thresh, 255, cv2.THRESH_BINARY)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return MarkerDetection(np.zeros((0, 2), np.float32), np.zeros_like(gray), 0.0)
    area = stats[1:, cv2.CC_STAT_AREA]
    w = stats[1:, cv2.CC_STAT_WIDTH]
    h = stats[1:, cv2.CC_STAT_HEIGHT]
    fill = area / np.maximum(w * h, 1)
    aspect = np.maximum(w, h) / np.maximum(np.minimum(w, h), 1)
    good = (area >= cfg.min_area_px) & (area <= cfg.max_area_px) & (fill > 0.4) & (aspect < 2.5)
    keep = np.flatnonzero(good) + 1
    # work on the thresholded pixels only (a few percent of the image), not on full images
    xy = cv2.findNonZero(binary).reshape(-1, 2)
    xs, ys = xy[:, 0], xy[:, 1]
    lab = labels[ys, xs]
    mask = binary
    if len(keep) < n - 1:  # clear the rejected components' pixels
        rejected = np.ones(n, bool)
        rejected[keep] = False
        out = rejected[lab]
        mask[ys[out], xs[out]] = 0
    # Intensity-weighted centroids over each component's pixels.
    weight = hp[ys, xs].astype(np.float64) - (thresh - 1.0)
    sw = np.bincount(lab, weights=weight, minlength=n)
    su = np.bincount(lab, weights=weight * xs, minlength=n)
    sv = np.bincount(lab, weights=weight * ys, minlength=n)
    centres = np.stack([su[keep] / sw[keep], sv[keep] / sw[keep]], axis=1).astype(np.float32)
    radius = float(np.sqrt(np.median(area[good]) / np.pi)) if good.any() else 0.0
    return MarkerDetection(centres, mask, radius)


def detect_markers(
    rgb_or_gray: np.ndarray, config: MarkerDetectorConfig | None = None
) -> np.ndarray:
    """Detect dark marker dots; return their sub-pixel centres as an (N, 2) float32 (u, v)."""
    return detect_markers_with_mask(rgb_or_gray, config).centroids_px


def grid_pitch_px(points_px: np.ndarray) -> float:
    """Median nearest-neighbour spacing (px) of a set of marker centres."""
    pts = np.asarray(points_px, np.float64)
    if len(pts) < 2:
        raise InputError(f"need at least 2 markers to measure the grid pitch, got {len(pts)}")
    d, _ = cKDTree(pts).query(pts, k=2)
    return float(np.median(d[:, 1]))


@dataclass
class MarkerTrack:
    """Tracked markers of one frame, one row per reference marker.

    Attributes:
        ref_px: M x 2 reference (no-contact) centres (u, v).
        markers_px: M x 2 current centres (u, v); inferred ones come from neighbours.
        found: M bool, True where the marker was detected in this frame.
    """

    ref_px: np.ndarray
    markers_px: np.ndarray
    found: np.ndarray

    @property
    def displacement_px(self) -> np.ndarray:
        """M x 2 marker displacement from the reference (px)."""
        return self.markers_px - self.ref_px

    @property
    def inferred(self) -> np.ndarray:
        """M bool, True where the position was inferred from neighbours (lost marker)."""
        return ~self.found


class MarkerTracker:
    """Track markers frame to frame against a reference grid.

    Args:
        ref_px: M x 2 reference centres (u, v), e.g. ``detect_markers(rgb_ref)``.
        gate: match gate as a fraction of the grid pitch.
        neighbours: neighbours used for flow checks and inference.
    """

    def __init__(self, ref_px: np.ndarray, gate: float = 0.45, neighbours: int = 6) -> None:
        ref = np.asarray(ref_px, np.float64)
        if ref.ndim != 2 or ref.shape[1] != 2 or len(ref) < 3 or not np.all(np.isfinite(ref)):
            raise InputError(
                f"reference markers must be a finite (M >= 3, 2) array, got {ref.shape}"
            )
        if not 0 < gate < 1:
            raise ConfigError("gate", gate, "a fraction of the pitch in (0, 1)")
        self.ref_px = ref
        self.pitch_px = grid_pitch_px(ref)
        self.gate_px = gate * self.pitch_px
        k = min(neighbours + 1, len(ref))
        _, nb = cKDTree(ref).query(ref, k=k)
        self._nb = nb[:, 1:]
        self._prev: np.ndarray | None = None
        self._prev_vel = np.zeros_like(ref)

    def reset(self) -> None:
        """Forget the motion history (the next frame is matched from the reference)."""
        self._prev = None
        self._prev_vel = np.zeros_like(self.ref_px)

    def _neighbour_flow(self, disp: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean displacement of each marker's matched neighbours, and how many there are."""
        nok = ok[self._nb].astype(np.float64)  # M x k
        count = nok.sum(axis=1)
        s = np.einsum("mk,mkd->md", nok, disp[self._nb])
        return s / np.maximum(count, 1.0)[:, None], count

    def _match(self, det: np.ndarray, tree: cKDTree | None, pred: np.ndarray) -> np.ndarray:
        """Index of the detection matched to each prediction (-1 none), one-to-one."""
        m = np.full(len(pred), -1, np.int64)
        if tree is None:
            return m
        d, j = tree.query(pred, k=1, distance_upper_bound=self.gate_px)
        ok = np.isfinite(d)
        if not ok.any():
            return m
        # one detection per marker: keep the closest claimant
        order = np.argsort(d[ok])
        cand = np.flatnonzero(ok)[order]
        _, first = np.unique(j[cand], return_index=True)
        win = cand[first]
        m[win] = j[win]
        return m

    def track(self, detected_px: np.ndarray) -> MarkerTrack:
        """Assign detections to reference markers; update the motion history."""
        det = np.asarray(detected_px, np.float64).reshape(-1, 2)
        det = det[np.all(np.isfinite(det), axis=1)]
        tree = cKDTree(det) if len(det) else None
        ref = self.ref_px
        pred = ref.copy() if self._prev is None else self._prev + self._prev_vel
        pos = pred.copy()
        found = np.zeros(len(ref), bool)
        n_found = -1
        for _ in range(4):
            m = self._match(det, tree, np.where(found[:, None], pos, pred))
            new = m >= 0
            pos = np.where(new[:, None], det[np.maximum(m, 0)], pred)
            disp = pos - ref
            flow, count = self._neighbour_flow(disp, new)
            # reject matches that disagree with their neighbours (merged/occluded markers)
            bad = new & (count >= 2) & (np.linalg.norm(disp - flow, axis=1) > self.gate_px)
            found = new & ~bad
            if int(found.sum()) <= n_found or found.all():
                break
            n_found = int(found.sum())
            if bad.any():
                flow, count = self._neighbour_flow(disp, found)
            lost = ~found
            pred = np.where((lost & (count > 0))[:, None], ref + flow, pred)
        disp = np.where(found[:, None], pos - ref, 0.0)
        known = found.copy()
        for _ in range(8):  # propagate flow into lost regions, from the rim inwards
            if known.all():
                break
            flow, count = self._neighbour_flow(disp, known)
            fill = ~known & (count > 0)
            if not fill.any():
                break
            disp[fill] = flow[fill]
            known |= fill
        pos = ref + disp
        if self._prev is not None:
            self._prev_vel = pos - self._prev
        self._prev = pos
        return MarkerTrack(ref.astype(np.float32), pos.astype(np.float32), found)
