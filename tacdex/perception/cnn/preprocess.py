"""The CNN models' own preprocessing: any resolution in, fixed small square tensors out.

Both models read the same reduced image (:func:`shrink`): the frame is halved by exact
2 x 2 averaging (``cv2.INTER_LINEAR`` at a factor of 2) while it is at least twice the
target, then area-averaged (``cv2.INTER_AREA``) so that its longer side is ``size`` px
(aspect kept). A GelSlim 320 x 427 frame becomes 60 x 80 (5.3 image px per cell). The
colour difference is normalised by the reference brightness (``(I - R) / (R + 16)``,
clipped to +-4: vignetting and uneven light cancel) and centred on a zero (no-contact)
square canvas with a channel marking the valid image area. Centring keeps the sensor
origin at the canvas centre, so the line labels are image geometry in *canvas units*: a
length of 1 is half the canvas side, i.e. ``x_px * s / (size / 2)`` with
``s = size / max(H, W)`` (:func:`px_to_canvas`).

Contact input (:func:`contact_input`, ``CONTACT_CHANNELS`` x ``CONTACT_SIZE`` square): the
three normalised colour-difference channels and the valid-area channel.

Slip input (:func:`slip_input`, ``SLIP_CHANNELS`` x ``SLIP_SIZE``): the last ``CLIP``
frames reduced to their grey normalised differences (:func:`slip_frame_features`): the
current one, its changes over 1, 2, 4 and 8 frames (:data:`LAGS`: the moving markers and
the moving contact show there, for fast and slow slides alike) and the valid-area
channel (``SLIP_IMAGE_CHANNELS`` = ``SLIP_CHANNELS``, the shipped model's input; no marker
detection is needed). A slip model trained with the marker flow (``tacdex train slip
--marker-flow``, ``SlipCNN(flow=1)``) also reads the tracked markers' flow on the same
canvas (``SLIP_FLOW_CHANNELS``, :mod:`~tacdex.perception.cnn.flow`): their displacement from
the reference, its change per frame over the same lags, and the share of markers found
(``SLIP_FLOW_INPUT_CHANNELS`` in all).

:class:`Preprocessor` does the same with the reference reduced once (the estimator's
per-frame path); :func:`contact_input` / :func:`slip_frame_features` are the stateless
forms (training, tests) and give identical tensors.

Rotating an image by 90 degrees (``np.rot90``) rotates its canvas the same way, so the
model's tensors can be augmented by rotation directly (:func:`rot90_labels`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tacdex.errors import InputError
from tacdex.perception.io import reference_key, validate_mm_per_px, validate_pair
from tacdex.perception.order_stats import MAD_TO_STD, median_mad

CONTACT_SIZE = 80
CONTACT_CHANNELS = 4
SLIP_SIZE = CONTACT_SIZE
#: frames of history the slip input reads (the current one and LAGS[-1] before it)
LAGS: tuple[int, ...] = (1, 2, 4, 8)
CLIP = LAGS[-1] + 1
#: image channels of the slip input: the grey difference, its changes over LAGS, valid area
SLIP_IMAGE_CHANNELS = len(LAGS) + 2
#: channels of the (default, shipped) slip model's input: the image channels
SLIP_CHANNELS = SLIP_IMAGE_CHANNELS
#: marker-flow channels of the slip input (:mod:`~tacdex.perception.cnn.flow`): the
#: displacement (u, v), its change per frame over each of LAGS (u, v), the share found
SLIP_FLOW_CHANNELS = 2 + 2 * len(LAGS) + 1
#: channels of a marker-flow slip model's input (``SlipCNN(flow=1)``): image and flow
SLIP_FLOW_INPUT_CHANNELS = SLIP_IMAGE_CHANNELS + SLIP_FLOW_CHANNELS
#: (u, v) channel pairs of the flow slip input: vectors, turned by a rotation
SLIP_VECTOR_CHANNELS: tuple[tuple[int, int], ...] = tuple(
    (SLIP_IMAGE_CHANNELS + 2 * i, SLIP_IMAGE_CHANNELS + 2 * i + 1) for i in range(len(LAGS) + 1)
)
#: gain of the changes of the grey difference over the LAGS in the slip input
GREY_VEL_GAIN = 6.0
#: gains of the marker displacement (pitches) and of its change per frame (pitches/frame)
FLOW_GAIN = 3.0
FLOW_RATE_GAIN = 15.0
_CLIP_DIFF = 4.0


def canvas_scale(shape: tuple[int, int], size: int) -> float:
    """Canvas px per image px for an image of ``shape`` (H, W) on a ``size`` canvas."""
    return size / max(shape)


def fit_shape(shape: tuple[int, int], size: int) -> tuple[int, int]:
    """Reduced (h, w), rounded to the parity of ``size`` so the image stays centred."""
    s = canvas_scale(shape, size)
    out = []
    for n in shape:
        m = max(2, round(n * s))
        if (size - m) % 2:
            m += 1 if m < size else -1
        out.append(min(m, size))
    return out[0], out[1]


def halve(img: np.ndarray) -> np.ndarray:
    """``img`` at half resolution by 2 x 2 averaging (bilinear at an exact factor 2)."""
    h, w = img.shape[:2]
    return cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_LINEAR)


def shrink(img: np.ndarray, fit_hw: tuple[int, int]) -> np.ndarray:
    """``img`` reduced to ``fit_hw`` (h, w): exact halvings, then area averaging."""
    fh, fw = fit_hw
    while img.shape[0] >= 2 * fh and img.shape[1] >= 2 * fw:
        img = halve(img)
    if img.shape[:2] != (fh, fw):
        img = cv2.resize(img, (fw, fh), interpolation=cv2.INTER_AREA)
    return img


def px_to_canvas(value_px: np.ndarray | float, shape: tuple[int, int], size: int) -> np.ndarray:
    """Image distances (px, from the image centre) in canvas units (1 = half the canvas)."""
    return np.asarray(value_px, np.float64) * canvas_scale(shape, size) / (size / 2)


def canvas_to_m(
    value: np.ndarray | float, shape: tuple[int, int], size: int, mm_per_px: float
) -> np.ndarray:
    """Canvas units back to metres on the sensor (inverse of :func:`px_to_canvas`)."""
    return np.asarray(value, np.float64) * (size / 2) / canvas_scale(shape, size) * mm_per_px * 1e-3


class Preprocessor:
    """Model inputs of frames of one sensor, with the reference reduced once.

    Args:
        size: canvas side (both models use the same canvas).
    """

    def __init__(self, size: int = CONTACT_SIZE) -> None:
        self.size = int(size)
        self._key: tuple | None = None
        self._fit: tuple[int, int] = (0, 0)
        self._ref = np.zeros((0, 0, 3), np.float32)
        self._inv = np.zeros((0, 0, 3), np.float32)
        self._slices: tuple[slice, slice] = (slice(0), slice(0))
        self._valid = np.zeros((self.size, self.size), np.float32)

    def set_reference(self, rgb_ref: np.ndarray) -> None:
        """Reduce a (validated) reference image unless it is the one already held."""
        key = reference_key(rgb_ref)
        if key == self._key:
            return
        fit = fit_shape(rgb_ref.shape[:2], self.size)
        ref = shrink(rgb_ref, fit).astype(np.float32)
        self._fit, self._ref = fit, ref
        self._inv = (1.0 / (ref + 16.0)).astype(np.float32)
        top, left = (self.size - fit[0]) // 2, (self.size - fit[1]) // 2
        self._slices = (slice(top, top + fit[0]), slice(left, left + fit[1]))
        self._valid = np.zeros((self.size, self.size), np.float32)
        self._valid[self._slices] = 1.0
        self._key = key

    def canvas_points(self, points_px: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Canvas coordinates (column, row) of (N, 2) px (u, v) of an image of ``shape``.

        ``shape`` (H, W) is that of the reference or of any exact halving of it (the image
        :meth:`inputs` is given): it is reduced to the canvas as :func:`shrink` does.
        """
        fh, fw = self._fit
        rows, cols = self._slices
        p = np.asarray(points_px, np.float64).reshape(-1, 2)
        u = (p[:, 0] + 0.5) * (fw / shape[1]) - 0.5 + cols.start
        v = (p[:, 1] + 0.5) * (fh / shape[0]) - 0.5 + rows.start
        return np.stack([u, v], axis=1)

    def difference(self, img: np.ndarray) -> np.ndarray:
        """Normalised colour difference (h, w, 3) of a (validated) frame of the reference.

        ``img`` may be the frame or any exact halving of it (:func:`halve`).
        """
        small = shrink(img, self._fit)
        d = cv2.subtract(small, self._ref, dtype=cv2.CV_32F)
        cv2.multiply(d, self._inv, dst=d)
        np.clip(d, -_CLIP_DIFF, _CLIP_DIFF, out=d)
        return d

    def noise(self, feats: np.ndarray) -> float:
        """Robust noise level of one frame (normalised-difference units, 0-4 scale) from
        its slip frame features (:meth:`inputs`): the standard deviation, by the median
        absolute deviation, of the differences of neighbouring columns of the grey
        difference over the image's area, over sqrt 2. A contact's smooth shading and a
        few markers barely move the median, so the figure is the camera's noise after the
        reduction to the canvas (median 0.0045, at most 0.009 for the simulator's images of
        eval seeds 2000-2005; 0.018-0.042 under ``tacdex eval --hard``)."""
        rows, cols = self._slices
        steps = np.diff(feats[0, rows, cols], axis=1).ravel()
        return MAD_TO_STD * median_mad(steps)[1] / math.sqrt(2.0)

    def inputs(self, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(contact input (4, S, S), slip frame features (2, S, S)) of one frame."""
        d = self.difference(img)
        S = self.size
        x = np.zeros((CONTACT_CHANNELS, S, S), np.float32)
        rows, cols = self._slices
        x[:3, rows, cols] = d.transpose(2, 0, 1)
        x[3] = self._valid
        feats = np.empty((2, S, S), np.float32)
        np.mean(x[:3], axis=0, out=feats[0])
        feats[1] = self._valid
        return x, feats


def normalised_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a - b) / (b + 16)`` clipped to [-4, 4] (float32 images 0-255)."""
    return np.clip((a - b) / (b + 16.0), -_CLIP_DIFF, _CLIP_DIFF)


def contact_input(rgb: np.ndarray, rgb_ref: np.ndarray, size: int = CONTACT_SIZE) -> np.ndarray:
    """Contact-model input, float32 (``CONTACT_CHANNELS``, size, size), see the module doc."""
    rgb, rgb_ref = validate_pair(rgb, rgb_ref)
    p = Preprocessor(size)
    p.set_reference(rgb_ref)
    return p.inputs(rgb)[0]


def slip_frame_features(rgb: np.ndarray, rgb_ref: np.ndarray, size: int = SLIP_SIZE) -> np.ndarray:
    """Per-frame slip features (2, size, size): grey normalised difference, valid area."""
    rgb, rgb_ref = validate_pair(rgb, rgb_ref)
    p = Preprocessor(size)
    p.set_reference(rgb_ref)
    return p.inputs(rgb)[1]


def slip_input(features: list[np.ndarray]) -> np.ndarray:
    """Slip-model input (C, S, S) from up to ``CLIP`` frames' features.

    ``features`` are per-frame features, oldest first, the last one the current frame:
    (2, S, S) from :func:`slip_frame_features` give the ``SLIP_CHANNELS`` (image) input;
    with the 3 :data:`~tacdex.perception.cnn.flow.FLOW_FEATURES` channels appended (5, S, S)
    the ``SLIP_FLOW_INPUT_CHANNELS`` one. Channels: the current grey difference, its change
    over each of :data:`LAGS` frames (x ``GREY_VEL_GAIN``; slow and fast slides both show),
    the valid area; then the marker displacement (x ``FLOW_GAIN``, u and v), its change per
    frame over each lag (x ``FLOW_RATE_GAIN``, u and v; over the frames there are, in a
    short history) and the share of markers found. A short history (the start of a
    sequence) is padded by repeating the oldest frame.
    """
    if not features:
        raise InputError("slip_input needs at least one frame's features")
    feats = list(features[-CLIP:])
    cur = feats[-1]
    S = cur.shape[-1]
    flow = cur.shape[0] == 5
    if cur.shape[0] not in (2, 5) or any(f.shape != cur.shape for f in feats):
        raise InputError(
            f"slip_input needs per-frame features of one shape, (2, S, S) or (5, S, S), got "
            f"{sorted({tuple(f.shape) for f in feats})}"
        )
    out = np.empty((SLIP_FLOW_INPUT_CHANNELS if flow else SLIP_IMAGE_CHANNELS, S, S), np.float32)
    out[0] = cur[0]
    pasts = [feats[max(0, len(feats) - 1 - lag)] for lag in LAGS]
    for i, past in enumerate(pasts, start=1):
        np.subtract(cur[0], past[0], out=out[i])
        out[i] *= GREY_VEL_GAIN
    out[SLIP_IMAGE_CHANNELS - 1] = cur[1]
    if flow:
        k = SLIP_IMAGE_CHANNELS
        np.multiply(cur[2:4], FLOW_GAIN, out=out[k : k + 2])
        for i, (lag, past) in enumerate(zip(LAGS, pasts, strict=True), start=1):
            c = k + 2 * i
            np.subtract(cur[2:4], past[2:4], out=out[c : c + 2])
            out[c : c + 2] *= FLOW_RATE_GAIN / max(1, min(lag, len(feats) - 1))
        out[-1] = cur[4]
    return out


def line_labels(
    contact_line: np.ndarray, shape: tuple[int, int], mm_per_px: float, size: int
) -> np.ndarray:
    """Line targets (sin 2a, cos 2a, p0x, p0y, length) in canvas units; NaN if no line.

    ``p0 = offset * n`` is the foot of the perpendicular from the centre to the line: unlike
    the signed offset it does not flip sign when the angle wraps at +-pi/2.
    """
    mm_per_px = validate_mm_per_px(mm_per_px)
    a, off, length = (float(v) for v in np.asarray(contact_line, np.float64).reshape(3))
    if not all(math.isfinite(v) for v in (a, off, length)):
        return np.full(5, np.nan, np.float32)
    k = px_to_canvas(1e3 / mm_per_px, shape, size)
    p0 = off * np.array([-math.sin(a), math.cos(a)]) * k
    return np.array([math.sin(2 * a), math.cos(2 * a), p0[0], p0[1], length * k], np.float32)


def decode_line(sin2: float, cos2: float, p0x: float, p0y: float) -> tuple[float, float]:
    """(angle_rad in [-pi/2, pi/2), signed offset in canvas units) from the line outputs."""
    a = 0.5 * math.atan2(sin2, cos2)
    a = (a + math.pi / 2) % math.pi - math.pi / 2
    off = -math.sin(a) * p0x + math.cos(a) * p0y
    return a, off


def rot90_labels(line: np.ndarray, k: int) -> np.ndarray:
    """Line targets of an image rotated by ``np.rot90(img, k)`` (any k).

    One quarter turn maps sensor coordinates (x, y) to (y, -x): the line angle drops by
    pi/2 (2a by pi), the perpendicular foot p0 rotates the same way.
    """
    out = np.array(line, np.float32, copy=True)
    for _ in range(k % 4):
        s2, c2, px, py, length = out
        out = np.array([-s2, -c2, py, -px, length], np.float32)
    return out
