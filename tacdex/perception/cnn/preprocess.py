"""The CNN models' own preprocessing: any resolution in, fixed small square tensors out.

Contact input (:func:`contact_input`, ``CONTACT_CHANNELS`` x ``CONTACT_SIZE`` square):
both images are shrunk by area averaging so that the longer side is ``size`` px (aspect
kept), the colour difference is normalised by the reference brightness
(``(I - R) / (R + 16)``, clipped to +-4: vignetting and uneven light cancel), the result is
centred on a zero (no-contact) square canvas, and a fourth channel marks the valid image
area. Centring keeps the sensor origin at the canvas centre, so the line labels are image
geometry in *canvas units*: a length of 1 is half the canvas side, i.e.
``x_px * s / (size / 2)`` with ``s = size / max(H, W)`` (:func:`px_to_canvas`).

Slip input (:func:`slip_input`, ``SLIP_CHANNELS`` x ``SLIP_SIZE``): a clip of ``CLIP``
frames (oldest first) reduced to grey differences and the marker displacement field
(splatted onto the canvas by normalised Gaussian convolution, in units of the marker pitch),
as the current value plus two frame-to-frame changes of each, and the marker-coverage
weight. Missing markers (NaN positions) carry zero weight.

Rotating an image by 90 degrees (``np.rot90``) rotates its canvas the same way, so the
model's tensors can be augmented by rotation directly (:func:`rot90_labels`).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tacdex.errors import InputError
from tacdex.perception.io import validate_mm_per_px, validate_pair

CONTACT_SIZE = 96
CONTACT_CHANNELS = 4
SLIP_SIZE = 64
CLIP = 3
SLIP_CHANNELS = 10
#: gains of the slip channels: displacement (per pitch), displacement change, grey change.
DISP_GAIN = 4.0
VEL_GAIN = 20.0
GREY_VEL_GAIN = 4.0


def canvas_scale(shape: tuple[int, int], size: int) -> float:
    """Canvas px per image px for an image of ``shape`` (H, W) on a ``size`` canvas."""
    return size / max(shape)


def _fit(shape: tuple[int, int], size: int) -> tuple[int, int]:
    """Reduced (h, w), rounded to the parity of ``size`` so the image stays centred."""
    s = canvas_scale(shape, size)
    out = []
    for n in shape:
        m = max(2, round(n * s))
        if (size - m) % 2:
            m += 1 if m < size else -1
        out.append(min(m, size))
    return out[0], out[1]


def px_to_canvas(value_px: np.ndarray | float, shape: tuple[int, int], size: int) -> np.ndarray:
    """Image distances (px, from the image centre) in canvas units (1 = half the canvas)."""
    return np.asarray(value_px, np.float64) * canvas_scale(shape, size) / (size / 2)


def canvas_to_m(
    value: np.ndarray | float, shape: tuple[int, int], size: int, mm_per_px: float
) -> np.ndarray:
    """Canvas units back to metres on the sensor (inverse of :func:`px_to_canvas`)."""
    return np.asarray(value, np.float64) * (size / 2) / canvas_scale(shape, size) * mm_per_px * 1e-3


def reduce_pair(rgb: np.ndarray, rgb_ref: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-averaged float32 copies of an image and its reference, longer side ~ ``size``."""
    h, w = _fit(rgb.shape[:2], size)
    a = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    b = cv2.resize(rgb_ref, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    return a, b


def _centre(img: np.ndarray, size: int) -> np.ndarray:
    """Place ``img`` (h, w, C) in the middle of a zero (size, size, C) canvas."""
    h, w = img.shape[:2]
    out = np.zeros((size, size, img.shape[2]), np.float32)
    top, left = (size - h) // 2, (size - w) // 2
    out[top : top + h, left : left + w] = img
    return out


def normalised_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(a - b) / (b + 16)`` clipped to [-4, 4] (float32 images 0-255)."""
    return np.clip((a - b) / (b + 16.0), -4.0, 4.0)


def contact_input(rgb: np.ndarray, rgb_ref: np.ndarray, size: int = CONTACT_SIZE) -> np.ndarray:
    """Contact-model input, float32 (``CONTACT_CHANNELS``, size, size), see the module doc."""
    rgb, rgb_ref = validate_pair(rgb, rgb_ref)
    a, b = reduce_pair(rgb, rgb_ref, size)
    d = normalised_difference(a, b)
    valid = np.ones((*d.shape[:2], 1), np.float32)
    x = _centre(np.concatenate([d, valid], axis=2), size)
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def grey_difference(rgb: np.ndarray, rgb_ref: np.ndarray, size: int = SLIP_SIZE) -> np.ndarray:
    """Grey normalised difference of an image on the slip canvas, float32 (size, size)."""
    a, b = reduce_pair(rgb, rgb_ref, size)
    d = normalised_difference(a, b).mean(axis=2, keepdims=True)
    return _centre(d, size)[:, :, 0]


def marker_field(
    markers_px: np.ndarray,
    markers_ref_px: np.ndarray,
    shape: tuple[int, int],
    size: int = SLIP_SIZE,
    pitch_px: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Marker displacement field on the canvas: (2, size, size) in pitch units and weight.

    ``markers_px`` rows that are NaN (lost markers) are left out. The field is the
    Gaussian-weighted mean of nearby markers' displacements (sigma = half the pitch);
    the weight (size, size) in [0, 1] says how well markers cover each cell. ``pitch_px``
    (the reference grid's pitch) is measured from ``markers_ref_px`` when not given.
    """
    ref = np.asarray(markers_ref_px, np.float64)
    cur = np.asarray(markers_px, np.float64)
    if ref.ndim != 2 or ref.shape[1] != 2 or cur.shape != ref.shape:
        raise InputError(f"markers must be matching (M, 2) arrays, got {cur.shape} and {ref.shape}")
    if len(ref) < 3 or not np.all(np.isfinite(ref)):
        raise InputError("reference markers must be a finite (M >= 3, 2) array")
    pitch = float(pitch_px) if pitch_px is not None else grid_pitch(ref)
    s = canvas_scale(shape, size)
    H, W = shape
    ok = np.all(np.isfinite(cur), axis=1)
    d = (cur[ok] - ref[ok]) / pitch * DISP_GAIN
    cu = (ref[ok, 0] - (W - 1) / 2) * s + (size - 1) / 2
    cv = (ref[ok, 1] - (H - 1) / 2) * s + (size - 1) / 2
    j = np.clip(np.round(cu).astype(np.int64), 0, size - 1)
    i = np.clip(np.round(cv).astype(np.int64), 0, size - 1)
    acc = np.zeros((3, size, size), np.float32)
    np.add.at(acc[0], (i, j), d[:, 0])
    np.add.at(acc[1], (i, j), d[:, 1])
    np.add.at(acc[2], (i, j), 1.0)
    sigma = max(0.5, 0.5 * pitch * s)
    for c in range(3):
        acc[c] = cv2.GaussianBlur(acc[c], (0, 0), sigma)
    full = _full_weight(ref, shape, size, sigma)
    w = acc[2]
    field = acc[:2] / np.maximum(w, 1e-6)[None]
    field[:, w < 1e-3 * full.max()] = 0.0
    weight = np.clip(w / np.maximum(full, 1e-6), 0.0, 1.0) * (full > 1e-3 * full.max())
    return field.astype(np.float32), weight.astype(np.float32)


_WEIGHT_CACHE: dict[tuple, np.ndarray] = {}


def grid_pitch(ref_px: np.ndarray) -> float:
    """Marker grid pitch (px): median nearest-neighbour distance of the reference markers."""
    from scipy.spatial import cKDTree

    ref = np.asarray(ref_px, np.float64)
    d, _ = cKDTree(ref).query(ref, k=2)
    return max(float(np.median(d[:, 1])), 1e-3)


def _full_weight(ref: np.ndarray, shape: tuple[int, int], size: int, sigma: float) -> np.ndarray:
    """Splat weight of the complete reference grid (normaliser of the coverage weight)."""
    key = (ref[:: max(1, len(ref) // 16)].tobytes(), len(ref), shape, size, round(sigma, 6))
    if key not in _WEIGHT_CACHE:
        s = canvas_scale(shape, size)
        H, W = shape
        j = np.clip(
            np.round((ref[:, 0] - (W - 1) / 2) * s + (size - 1) / 2).astype(int), 0, size - 1
        )
        i = np.clip(
            np.round((ref[:, 1] - (H - 1) / 2) * s + (size - 1) / 2).astype(int), 0, size - 1
        )
        acc = np.zeros((size, size), np.float32)
        np.add.at(acc, (i, j), 1.0)
        if len(_WEIGHT_CACHE) > 64:
            _WEIGHT_CACHE.clear()
        _WEIGHT_CACHE[key] = cv2.GaussianBlur(acc, (0, 0), sigma)
    return _WEIGHT_CACHE[key]


def slip_frame_features(
    rgb: np.ndarray,
    rgb_ref: np.ndarray,
    markers_px: np.ndarray | None,
    markers_ref_px: np.ndarray | None,
    size: int = SLIP_SIZE,
    pitch_px: float | None = None,
) -> np.ndarray:
    """Per-frame slip features (4, size, size): grey difference, displacement (2), weight."""
    grey = grey_difference(rgb, rgb_ref, size)
    if markers_px is None or markers_ref_px is None:
        field = np.zeros((2, size, size), np.float32)
        weight = np.zeros((size, size), np.float32)
    else:
        field, weight = marker_field(markers_px, markers_ref_px, rgb.shape[:2], size, pitch_px)
    return np.concatenate([grey[None], field, weight[None]], axis=0)


def slip_input(features: list[np.ndarray]) -> np.ndarray:
    """Slip-model input (``SLIP_CHANNELS``, S, S) from ``CLIP`` per-frame features, oldest first.

    Fewer frames (the start of a sequence) are padded by repeating the oldest one.
    """
    if not features:
        raise InputError("slip_input needs at least one frame's features")
    feats = list(features[-CLIP:])
    while len(feats) < CLIP:
        feats.insert(0, feats[0])
    f0, f1, f2 = feats
    grey = [f0[0], f1[0], f2[0]]
    disp = [f0[1:3], f1[1:3], f2[1:3]]
    out = np.concatenate(
        [
            disp[2],
            (disp[2] - disp[1]) * (VEL_GAIN / DISP_GAIN),
            (disp[1] - disp[0]) * (VEL_GAIN / DISP_GAIN),
            grey[2][None],
            ((grey[2] - grey[1]) * GREY_VEL_GAIN)[None],
            ((grey[1] - grey[0]) * GREY_VEL_GAIN)[None],
            np.minimum(f2[3], f1[3])[None],
        ],
        axis=0,
    )
    return np.ascontiguousarray(out, dtype=np.float32)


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
