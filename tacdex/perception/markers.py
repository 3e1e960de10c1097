"""Marker detection (sub-pixel centroids) and tracking against the reference grid.

Detection (DESIGN.md §4): high-pass the grey image by subtracting a box blur, threshold,
label blobs with ``cv2.connectedComponents``, reject blobs of the wrong size or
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
from functools import lru_cache

import cv2
import numpy as np
from numba import njit
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from tacdex.errors import ConfigError, InputError
from tacdex.perception.io import validate_rgb
from tacdex.perception.order_stats import median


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
    """Grey level (uint8) of an RGB image: OpenCV's luma, 0.299 R + 0.587 G + 0.114 B."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@dataclass
class MarkerDetection:
    """Detected markers: (N, 2) float32 sub-pixel centres (u, v), their H x W uint8 mask
    (255 on marker pixels) and the median marker radius (px, from the blob areas)."""

    centroids_px: np.ndarray
    mask: np.ndarray
    radius_px: float = 0.0


@lru_cache(maxsize=16)
def _disc_offsets(radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Column and row offsets of the pixels within ``radius_px`` of a centre pixel."""
    r = math.ceil(radius_px)
    oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
    disc = ox**2 + oy**2 <= radius_px**2
    return ox[disc], oy[disc]


def splat_discs(mask: np.ndarray, centres_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Set (to 255, in place) the pixels of ``mask`` within ``radius_px`` of each centre."""
    pts = np.asarray(centres_px, np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return mask
    ox, oy = _disc_offsets(float(radius_px))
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
    # a small fraction of the image), from every third pixel of every third row.
    hist = np.bincount(hp[::3, ::3].ravel(), minlength=256)
    cdf = np.cumsum(hist)
    level = float(np.searchsorted(cdf, cdf[-1] * 0.5))
    thresh = max(cfg.min_contrast, cfg.threshold_sigmas * 1.4826 * max(level, 0.5))
    _, binary = cv2.threshold(hp, thresh, 255, cv2.THRESH_BINARY)
    # 16-bit labels: an 8-connected binary image of H x W px holds at most H W / 4 blobs.
    # The labels alone, then every component's area, bounding box and weighted sums in one
    # compiled pass: OpenCV's own statistics cost twice its labelling here.
    ltype = cv2.CV_16U if binary.size < 4 * 65535 else cv2.CV_32S
    n, labels = cv2.connectedComponents(binary, connectivity=8, ltype=ltype)
    if n <= 1:
        return MarkerDetection(np.zeros((0, 2), np.float32), np.zeros_like(gray), 0.0)
    # Intensity-weighted centroids over each component's pixels, accumulated in row-major
    # order (as bincount over the thresholded pixels).
    stats, sums = blob_stats(labels, hp, n, thresh - 1.0)
    area = stats[1:, 0]
    w = stats[1:, 3] - stats[1:, 1] + 1
    h = stats[1:, 4] - stats[1:, 2] + 1
    # size, fill of the bounding box (> 0.4) and aspect (< 2.5): compact round blobs only
    good = (
        (area >= cfg.min_area_px)
        & (area <= cfg.max_area_px)
        & (area > 0.4 * np.maximum(w * h, 1))
        & (np.maximum(w, h) < 2.5 * np.maximum(np.minimum(w, h), 1))
    )
    keep = np.flatnonzero(good) + 1
    mask = binary
    if len(keep) < n - 1:  # the rejected components' pixels are cleared from the mask
        _clear_blobs(labels, mask, np.flatnonzero(~good) + 1, stats)
    sw, su, sv = sums[0][keep], sums[1][keep], sums[2][keep]
    centres = np.empty((len(keep), 2), np.float32)
    centres[:, 0] = su / sw
    centres[:, 1] = sv / sw
    good_area = area[good]
    radius = float(np.sqrt(median(good_area) / np.pi)) if len(good_area) else 0.0
    return MarkerDetection(centres, mask, radius)


def marker_pixels(rgb: np.ndarray, rgb_ref: np.ndarray) -> np.ndarray:
    """Pixels covered by a marker dot in the frame ``rgb`` or in its reference (H x W bool):
    where the gel's shading is hidden."""
    return (detect_markers_with_mask(rgb).mask > 0) | (detect_markers_with_mask(rgb_ref).mask > 0)


def fill_hidden(values: np.ndarray, hidden: np.ndarray, sigma_px: float) -> np.ndarray:
    """``values`` (H x W float32, in place) with the ``hidden`` pixels replaced by their
    clear neighbours' mean (a normalised Gaussian convolution of width ``sigma_px``)."""
    clear = (~hidden).astype(np.float32)
    weight = np.maximum(cv2.GaussianBlur(clear, (0, 0), sigma_px), np.float32(1e-3))
    values[hidden] = (cv2.GaussianBlur(values * clear, (0, 0), sigma_px) / weight)[hidden]
    return values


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
        # the neighbour sums as one sparse M x M product (a row per marker)
        m, kk = self._nb.shape
        self._adj = csr_matrix(
            (np.ones(m * kk), (np.repeat(np.arange(m), kk), self._nb.ravel())), shape=(m, m)
        )
        # its rows as the compiled neighbour sums read them (the product's storage order)
        self._adj_rows = (self._adj.indptr.astype(np.int64), self._adj.indices.astype(np.int64))
        self._prev: np.ndarray | None = None
        self._prev_vel = np.zeros_like(ref)

    def reset(self) -> None:
        """Forget the motion history (the next frame is matched from the reference)."""
        self._prev = None
        self._prev_vel = np.zeros_like(self.ref_px)

    def _neighbour_flow(self, disp: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean displacement of each marker's matched neighbours, and how many there are:
        ``adj @ ok`` and ``(adj @ (disp * ok)) / max(count, 1)``, summed in the sparse
        product's order."""
        return _neighbour_mean(
            *self._adj_rows,
            np.ascontiguousarray(disp, dtype=np.float64),
            np.ascontiguousarray(ok, dtype=np.bool_),
        )

    def _match(
        self,
        tree: NearestGrid | None,
        pred: np.ndarray,
        taken: np.ndarray | None = None,
    ) -> np.ndarray:
        """Index of the detection matched to each prediction (-1 none), one-to-one.

        ``taken`` (bool per detection) marks detections already claimed elsewhere.
        """
        m = np.full(len(pred), -1, np.int64)
        if tree is None or len(pred) == 0:
            return m
        d, j = tree.query(pred)
        ok = np.isfinite(d)
        if taken is not None:
            ok[ok] = ~taken[j[ok]]
        if not ok.any():
            return m
        claims = np.bincount(j[ok], minlength=tree.n)
        if claims.max() <= 1:  # no detection claimed twice (the usual case)
            m[ok] = j[ok]
            return m
        # one detection per marker: keep the closest claimant
        order = np.argsort(d[ok])
        cand = np.flatnonzero(ok)[order]
        _, first = np.unique(j[cand], return_index=True)
        win = cand[first]
        m[win] = j[win]
        return m

    def _consistent(self, pos: np.ndarray, matched: np.ndarray) -> np.ndarray:
        """Matched markers whose displacement agrees with their matched neighbours'."""
        disp = pos - self.ref_px
        flow, count = self._neighbour_flow(disp, matched)
        dev = disp - flow
        bad = matched & (count >= 2) & (np.einsum("md,md->m", dev, dev) > self.gate_px**2)
        return matched & ~bad

    def track(self, detected_px: np.ndarray) -> MarkerTrack:
        """Assign detections to reference markers; update the motion history.

        Every marker is matched at its prediction (previous position plus velocity); matches
        that disagree with their neighbours' flow are dropped; markers left without a match
        are predicted again from their neighbours' flow and matched among the unclaimed
        detections (up to three rounds); the rest are inferred from the neighbours.
        """
        det = np.asarray(detected_px, np.float64).reshape(-1, 2)
        det = det[np.all(np.isfinite(det), axis=1)]
        tree = NearestGrid(det, self.gate_px) if len(det) else None
        ref = self.ref_px
        pred = ref.copy() if self._prev is None else self._prev + self._prev_vel
        m = self._match(tree, pred)
        new = m >= 0
        pos = np.where(new[:, None], det[np.maximum(m, 0)], pred)
        found = self._consistent(pos, new)
        m[~found] = -1
        for _ in range(3):
            lost = ~found
            if not lost.any() or tree is None:
                break
            flow, count = self._neighbour_flow(pos - ref, found)
            # retry where the neighbours predict a new place (> 0.5 px off the first guess)
            # or where a match was dropped; elsewhere the same query would fail again
            moved = np.einsum("md,md->m", ref + flow - pred, ref + flow - pred) > 0.25
            retry = np.flatnonzero(lost & (count > 0) & (moved | (new & ~found)))
            if len(retry) == 0:
                break
            taken = np.zeros(len(det), bool)
            taken[m[found]] = True
            pred[retry] = ref[retry] + flow[retry]
            mr = self._match(tree, pred[retry], taken)
            hit = mr >= 0
            if not hit.any():
                break
            idx = retry[hit]
            cand = found.copy()
            cand[idx] = True
            trial = pos.copy()
            trial[idx] = det[mr[hit]]
            ok = self._consistent(trial, cand)
            gained = idx[ok[idx]]
            if len(gained) == 0:
                break
            pos[gained] = trial[gained]
            m[gained] = mr[hit][ok[idx]]
            found[gained] = True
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


class NearestGrid:
    """Nearest detection within a gate, for many queries: the detections bucketed in square
    cells one gate wide, so a query looks at its own and the 8 neighbouring cells only.

    :meth:`query` answers as ``scipy.spatial.cKDTree(points).query(q, k=1,
    distance_upper_bound=gate_px)`` does (the same distances, computed the same way, and
    ``(inf, n)`` where none lies within the gate), at a fraction of its cost for the few
    hundred markers of a frame (``tests/test_compiled_loops.py``).

    Args:
        points_px: N x 2 finite points (px).
        gate_px: the gate (px, > 0).
    """

    def __init__(self, points_px: np.ndarray, gate_px: float) -> None:
        self.points = np.ascontiguousarray(points_px, dtype=np.float64)
        self.n = len(self.points)
        self.gate_px = float(gate_px)
        self._cells = _grid_build(self.points, self.gate_px)

    def query(self, q_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (px) to and index of the nearest point within the gate, per query."""
        q = np.ascontiguousarray(q_px, dtype=np.float64).reshape(-1, 2)
        return _grid_query(self.points, *self._cells, self.gate_px, q)


@njit("Tuple((f8, f8, i8, i8, i8[::1], i8[::1]))(f8[:, ::1], f8)", cache=True, nogil=True)
def _grid_build(pts, cell):
    """Bucket the points by cell: (x0, y0, columns, rows, start, order), the points of cell
    ``c`` being ``order[start[c]:start[c + 1]]`` (in index order)."""
    n = pts.shape[0]
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for i in range(n):
        x0, x1 = min(x0, pts[i, 0]), max(x1, pts[i, 0])
        y0, y1 = min(y0, pts[i, 1]), max(y1, pts[i, 1])
    cols = int((x1 - x0) // cell) + 1
    rows = int((y1 - y0) // cell) + 1
    key = np.empty(n, np.int64)
    start = np.zeros(cols * rows + 1, np.int64)
    for i in range(n):
        c = int((pts[i, 0] - x0) // cell) + cols * int((pts[i, 1] - y0) // cell)
        key[i] = c
        start[c + 1] += 1
    for c in range(cols * rows):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        order[fill[key[i]]] = i
        fill[key[i]] += 1
    return x0, y0, cols, rows, start, order


@njit(
    "Tuple((f8[::1], i8[::1]))(f8[:, ::1], f8, f8, i8, i8, i8[::1], i8[::1], f8, f8[:, ::1])",
    cache=True,
    nogil=True,
)
def _grid_query(pts, x0, y0, cols, rows, start, order, gate, q):
    """:meth:`NearestGrid.query`: squared distances ``dx^2 + dy^2`` against ``gate^2``
    (strictly less), the nearest kept, its square root returned."""
    m = q.shape[0]
    n = pts.shape[0]
    dist = np.full(m, np.inf)
    idx = np.full(m, n, np.int64)
    g2 = gate * gate
    for k in range(m):
        if not (np.isfinite(q[k, 0]) and np.isfinite(q[k, 1])):
            continue
        cx = int(max(min((q[k, 0] - x0) // gate, cols + 1.0), -2.0))
        cy = int(max(min((q[k, 1] - y0) // gate, rows + 1.0), -2.0))
        best = g2
        found = -1
        for yy in range(max(cy - 1, 0), min(cy + 2, rows)):
            for xx in range(max(cx - 1, 0), min(cx + 2, cols)):
                c = xx + cols * yy
                for s in range(start[c], start[c + 1]):
                    i = order[s]
                    dx = pts[i, 0] - q[k, 0]
                    dy = pts[i, 1] - q[k, 1]
                    d2 = dx * dx + dy * dy
                    if d2 < best or (d2 == best and found >= 0 and i < found):
                        best, found = d2, i
        if found >= 0:
            dist[k] = np.sqrt(best)
            idx[k] = found
    return dist, idx


@njit("Tuple((f8[:, ::1], f8[::1]))(i8[::1], i8[::1], f8[:, ::1], b1[::1])", cache=True, nogil=True)
def _neighbour_mean(indptr, indices, disp, ok):
    """Per row of the neighbour matrix (CSR, unit weights): how many of its neighbours are
    ``ok`` and their mean ``disp``; sums in the stored order from 0, as the sparse product."""
    m = len(indptr) - 1
    flow = np.empty((m, 2))
    count = np.empty(m)
    for r in range(m):
        c = s0 = s1 = 0.0
        for jj in range(indptr[r], indptr[r + 1]):
            j = indices[jj]
            w = 1.0 if ok[j] else 0.0
            c += 1.0 * w
            s0 += 1.0 * (disp[j, 0] * w)
            s1 += 1.0 * (disp[j, 1] * w)
        count[r] = c
        div = max(c, 1.0)
        flow[r, 0] = s0 / div
        flow[r, 1] = s1 / div
    return flow, count


@njit(
    [
        "Tuple((i8[:, ::1], f8[:, ::1]))(u2[:, :], u1[:, :], i8, f8)",  # 16-bit labels
        "Tuple((i8[:, ::1], f8[:, ::1]))(i4[:, :], u1[:, :], i8, f8)",
    ],
    cache=True,
    nogil=True,
)
def blob_stats(labels, hp, n, offset):
    """Per component ``k`` of ``n`` labels: ``stats[k]`` = (area, u_min, v_min, u_max,
    v_max) and the sums of ``w``, ``w u`` and ``w v`` over its pixels, ``w = hp - offset``
    (float64; rows of the 3 x n ``sums``), accumulated in row-major order. Row 0 (the
    background) is left zero."""
    stats = np.zeros((n, 5), np.int64)
    stats[:, 1] = labels.shape[1]
    stats[:, 2] = labels.shape[0]
    stats[:, 3] = -1
    stats[:, 4] = -1
    stats[0, 1:] = 0
    out = np.zeros((3, n))
    h, w = labels.shape
    for v in range(h):
        for u in range(w):
            k = labels[v, u]
            if k == 0:
                continue
            st = stats[k]
            st[0] += 1
            st[1] = min(st[1], u)
            st[2] = min(st[2], v)
            st[3] = max(st[3], u)
            st[4] = max(st[4], v)
            wt = float(hp[v, u]) - offset
            out[0, k] += wt
            out[1, k] += wt * float(u)
            out[2, k] += wt * float(v)
    return stats, out


@njit(
    [
        "void(u2[:, :], u1[:, :], i8[::1], i8[:, ::1])",
        "void(i4[:, :], u1[:, :], i8[::1], i8[:, ::1])",
    ],
    cache=True,
    nogil=True,
)
def _clear_blobs(labels, mask, ids, stats):
    """Set ``mask`` to 0 on the pixels of the components ``ids`` (their bounding boxes from
    :func:`blob_stats` bound the search)."""
    for k in ids:
        for v in range(stats[k, 2], stats[k, 4] + 1):
            for u in range(stats[k, 1], stats[k, 3] + 1):
                if labels[v, u] == k:
                    mask[v, u] = 0
