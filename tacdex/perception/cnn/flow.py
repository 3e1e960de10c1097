"""Tracked marker motion on the slip CNN's canvas: the clip's marker-flow channels.

The slip CNN's image channels (:func:`~tacdex.perception.cnn.preprocess.slip_input`) see
the gel on an 80 x 80 canvas, about 5.3 GelSlim px per cell: a marker is about a cell and
its motion from frame to frame under one. Whether a contact sticks, slips in part or slips
as a whole is written in that motion (a sticking marker keeps moving with the object, a
slipping one stays behind), so the slip model also reads the markers as tracked
(:class:`~tacdex.perception.markers.MarkerTracker`, on the half-resolution image the slip
features come from).

:class:`MarkerFlow` turns each frame's tracked markers into :data:`FLOW_FEATURES` canvas
channels: the markers' displacement from the reference (u and v, in marker pitches) and the
share of them found (not inferred from neighbours). Each marker is drawn at its *reference*
position (the field follows the gel's material points, so a change of the field over a few
frames is the markers' own motion), spread by a Gaussian of :data:`SIGMA_CELLS` and
normalised by the spread weights (normalised convolution): cells between markers get their
neighbours' mean, cells beyond the marker grid stay 0. Units of the pitch make the channels
independent of the image's resolution and of the grid's scale.

A reference whose detections do not form a grid gives zero channels, and the model reads
the image channels alone: fewer than ``min_markers`` markers (a gel without markers, a tiny
image), or a scatter of them (markers too small or too faint for the detector, where a few
specks pass: fewer than :data:`MIN_REGULAR` of them have their nearest neighbour within
25 % of the median spacing; a detected grid has all of them).
"""

from __future__ import annotations

import copy

import cv2
import numpy as np
from scipy.spatial import cKDTree

from tacdex.perception.markers import MarkerTracker, detect_markers

#: per-frame flow channels (see the module doc)
FLOW_FEATURES: tuple[str, ...] = ("du_pitch", "dv_pitch", "found")
#: spread of each marker on the canvas (cells, 1-sigma); the GelSlim grid is ~2.8 cells apart
SIGMA_CELLS = 1.2
#: least share of reference markers whose nearest neighbour lies within 25 % of the
#: median spacing (a grid: all of them; detections of markers too small for the detector
#: on randomised training images: 0.3-0.7)
MIN_REGULAR = 0.9
#: spread weight below which a cell counts as beyond the markers (about 3 sigma from one)
_MIN_WEIGHT = 0.02


class MarkerFlow:
    """Marker flow channels of the frames of one sensor (tracking state between frames).

    Args:
        size: canvas side (the slip model's).
        min_markers: fewest reference markers for a flow; below it the channels are zero.
    """

    def __init__(self, size: int, min_markers: int = 9) -> None:
        self.size = int(size)
        self.min_markers = int(min_markers)
        self._tracker: MarkerTracker | None = None
        self._idx = np.zeros(0, np.int64)
        self._wts = np.zeros(0, np.float32)
        self._inv = np.zeros((self.size, self.size), np.float32)

    @property
    def active(self) -> bool:
        """True when the reference had enough markers to track."""
        return self._tracker is not None

    def set_reference(self, ref: np.ndarray, canvas_points) -> None:
        """Detect the reference markers and lay out their spread on the canvas.

        Args:
            ref: the reference image at the resolution of the frames to come (uint8).
            canvas_points: maps (N, 2) image px (u, v) of that resolution to canvas
                coordinates (column, row), e.g.
                :meth:`~tacdex.perception.cnn.preprocess.Preprocessor.canvas_points`.
        """
        pts = detect_markers(ref)
        self._tracker = None
        if len(pts) < max(self.min_markers, 3):
            return
        d, _ = cKDTree(pts).query(pts, k=2)
        spacing = d[:, 1]
        pitch = float(np.median(spacing))
        if pitch <= 0 or np.mean(np.abs(spacing - pitch) < 0.25 * pitch) < MIN_REGULAR:
            return
        self._tracker = MarkerTracker(pts)
        c = np.asarray(canvas_points(np.asarray(pts, np.float64), ref.shape[:2]), np.float64)
        S = self.size
        x0, y0 = np.floor(c[:, 0]), np.floor(c[:, 1])
        fx, fy = c[:, 0] - x0, c[:, 1] - y0
        idx, wts = [], []
        for dx, dy, w in (
            (0, 0, (1 - fx) * (1 - fy)),
            (1, 0, fx * (1 - fy)),
            (0, 1, (1 - fx) * fy),
            (1, 1, fx * fy),
        ):
            xi, yi = (x0 + dx).astype(np.int64), (y0 + dy).astype(np.int64)
            ok = (xi >= 0) & (xi < S) & (yi >= 0) & (yi < S)
            idx.append(np.where(ok, yi * S + xi, 0))
            wts.append(np.where(ok, w, 0.0))
        # one row per corner, M columns: a marker's 4 bilinear cells and weights
        self._idx = np.stack(idx).ravel()
        self._wts = np.stack(wts).astype(np.float32)
        weight = self._spread(self._wts)
        self._inv = np.where(weight > _MIN_WEIGHT, 1.0 / np.maximum(weight, 1e-6), 0.0).astype(
            np.float32
        )

    def reset(self) -> None:
        """Forget the motion history (a new sequence)."""
        if self._tracker is not None:
            self._tracker.reset()

    def fork(self) -> MarkerFlow:
        """A flow of the same reference with its own tracking state, from the reference."""
        other = copy.copy(self)
        if self._tracker is not None:
            other._tracker = copy.copy(self._tracker)
            other._tracker.reset()
        return other

    def _spread(self, per_marker: np.ndarray) -> np.ndarray:
        """Splat (4, M) corner values onto the canvas and spread them (S x S)."""
        S = self.size
        grid = np.bincount(self._idx, per_marker.ravel(), minlength=S * S)
        grid = grid.reshape(S, S).astype(np.float32)
        return cv2.GaussianBlur(grid, (0, 0), SIGMA_CELLS, borderType=cv2.BORDER_CONSTANT)

    def features(self, img: np.ndarray) -> np.ndarray:
        """The :data:`FLOW_FEATURES` of one frame, float32 (3, S, S); tracks ``img``."""
        S = self.size
        out = np.zeros((len(FLOW_FEATURES), S, S), np.float32)
        if self._tracker is None:
            return out
        track = self._tracker.track(detect_markers(img))
        disp = track.displacement_px.astype(np.float32) / np.float32(self._tracker.pitch_px)
        values = (disp[:, 0], disp[:, 1], track.found.astype(np.float32))
        for k, v in enumerate(values):
            np.multiply(self._spread(self._wts * v[None, :]), self._inv, out=out[k])
        return out
