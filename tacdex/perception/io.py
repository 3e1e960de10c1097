"""Reading and validating tactile images: PNG/JPEG files, image folders and videos.

Every reader returns RGB ``uint8`` arrays of shape (H, W, 3) and raises
:class:`tacdex.errors.InputError` with a message naming the problem (missing file, unreadable
data, wrong shape) instead of returning ``None`` as OpenCV does.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from tacdex.errors import InputError

#: File suffixes read as still images (case-insensitive).
IMAGE_SUFFIXES: tuple[str, ...] = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
#: File suffixes read as videos (case-insensitive).
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mov", ".mkv", ".webm")


def reference_key(image: np.ndarray) -> tuple[int, tuple[int, ...], bytes]:
    """A cheap identity of a reference image, for caches of work derived from it: its
    buffer address, shape and a sparse sample of its pixels (every 17th row, 13th column),
    so a different array, or the same buffer refilled with another image, is told apart."""
    return (image.ctypes.data, image.shape, image[::17, ::13].tobytes())


def validate_rgb(image: object, name: str = "image") -> np.ndarray:
    """Check that ``image`` is a non-empty, finite H x W x 3 uint8 RGB array and return it.

    Grey H x W uint8 images are accepted and expanded to three channels. Float images are
    rejected (the estimators expect camera bytes 0-255).
    """
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.size == 0:
        raise InputError(f"{name} is empty (shape {image.shape})")
    if image.dtype != np.uint8:
        if np.issubdtype(image.dtype, np.floating) and not np.all(np.isfinite(image)):
            raise InputError(f"{name} contains non-finite values (NaN or inf)")
        raise InputError(f"{name} must have dtype uint8 (camera bytes 0-255), got {image.dtype}")
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{name} must have shape (H, W, 3) or (H, W), got {image.shape}")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise InputError(f"{name} is too small: {image.shape[:2]} (need at least 16 x 16 px)")
    return image


def validate_pair(rgb: object, rgb_ref: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate an image and its no-contact reference; they must have the same size."""
    a = validate_rgb(rgb, "image")
    b = validate_rgb(rgb_ref, "reference image")
    if a.shape != b.shape:
        raise InputError(
            f"reference image has shape {b.shape} but the image has shape {a.shape}; "
            "they must come from the same sensor at the same resolution"
        )
    return a, b


def validate_mm_per_px(mm_per_px: object) -> float:
    """Check the image scale (mm per pixel) is a finite positive number."""
    try:
        value = float(mm_per_px)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"mm_per_px must be a number, got {mm_per_px!r}") from None
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"mm_per_px must be finite and > 0, got {value}")
    return value


def validate_inputs(
    rgb: object, rgb_ref: object, mm_per_px: object, t_s: object
) -> tuple[np.ndarray, np.ndarray, float]:
    """Check everything an estimator takes: the image pair, the scale and the time stamp (s).

    Returns the validated ``(rgb, rgb_ref, mm_per_px)``.
    """
    rgb, rgb_ref = validate_pair(rgb, rgb_ref)
    scale = validate_mm_per_px(mm_per_px)
    if not math.isfinite(float(t_s)):  # type: ignore[arg-type]
        raise InputError(f"t_s must be finite, got {t_s}")
    return rgb, rgb_ref, scale


def read_image(path: str | Path) -> np.ndarray:
    """Read one PNG/JPEG/BMP/TIFF image file as an RGB uint8 (H, W, 3) array."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"image file not found: {p}")
    if p.is_dir():
        raise InputError(f"expected an image file, got a folder: {p}")
    data = np.fromfile(str(p), dtype=np.uint8)
    if data.size == 0:
        raise InputError(f"image file is empty: {p}")
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if bgr is None:
        raise InputError(f"cannot decode image file (not a PNG/JPEG/BMP/TIFF image?): {p}")
    return validate_rgb(np.ascontiguousarray(bgr[:, :, ::-1]), str(p))


def write_image(path: str | Path, rgb: np.ndarray) -> None:
    """Write an RGB uint8 image; the file is written to a temporary name, then renamed."""
    p = Path(path)
    rgb = validate_rgb(rgb, "image")
    ok, buf = cv2.imencode(p.suffix or ".png", np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise InputError(f"cannot encode an image with suffix {p.suffix!r}")
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(p)


def list_image_files(folder: str | Path, exclude: str | Path | None = None) -> list[Path]:
    """Image files of a folder, sorted by name; ``exclude`` (a file, e.g. the no-contact
    reference kept beside the frames) is left out."""
    p = Path(folder)
    skip = Path(exclude).resolve() if exclude is not None else None
    files = sorted(
        f
        for f in p.iterdir()
        if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file() and f.resolve() != skip
    )
    if not files:
        raise InputError(f"folder contains no image files ({', '.join(IMAGE_SUFFIXES)}): {p}")
    return files


def iter_sequence(source: str | Path, exclude: str | Path | None = None) -> Iterator[np.ndarray]:
    """Yield the RGB frames of an image folder (sorted by file name, ``exclude`` left out:
    see :func:`list_image_files`) or of a video file."""
    p = Path(source)
    if not p.exists():
        raise InputError(f"sequence not found: {p}")
    if p.is_dir():
        for f in list_image_files(p, exclude):
            yield read_image(f)
        return
    if p.suffix.lower() in IMAGE_SUFFIXES:
        yield read_image(p)
        return
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise InputError(f"cannot open video (unknown format or damaged file): {p}")
    n = 0
    try:
        for rgb in iter_capture(cap):
            n += 1
            yield rgb
    finally:
        cap.release()
    if n == 0:
        raise InputError(f"video contains no readable frames: {p}")


def iter_capture(capture: cv2.VideoCapture) -> Iterator[np.ndarray]:
    """Yield the RGB frames of an opened ``cv2.VideoCapture`` (or anything with its
    ``read()``) until it delivers none; OpenCV's BGR order is turned into RGB."""
    while True:
        ok, bgr = capture.read()
        if not ok or bgr is None:
            return
        yield np.ascontiguousarray(bgr[:, :, ::-1])
