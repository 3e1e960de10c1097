"""A real GelSight-family sensor (a GelSlim's camera, or a recording of it) behind the same
:class:`~tacdex.sim.frame.TactileSensor` interface as the simulator.

:class:`CameraGelSlim` ``read()`` returns a :class:`~tacdex.sim.frame.TactileFrame` with what a
real sensor gives and nothing else: the image, the no-contact reference, the scale and a time
stamp (no markers, no ground truth). So an estimator, a dataset tool or a control loop takes
frames from it exactly as from :class:`~tacdex.sim.pybullet_sensor.PybulletGelSlim`, and
cannot tell which it got.

Sources: a camera index (``cv2.VideoCapture(index)``, time stamps from the monotonic clock),
a video file or a folder of images sorted by name (time stamps ``i / fps``). Frames are
rectified with a :class:`~tacdex.perception.calibration.Calibration` (``tacdex calibrate
--out``) when one is given, which also sets the scale. The reference is an image file, or
the per-pixel median of the first ``reference_frames`` frames (the gel must be untouched
then).
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from tacdex.errors import ConfigError, InputError
from tacdex.perception.calibration import Calibration, image_scale
from tacdex.perception.io import (
    IMAGE_SUFFIXES,
    iter_capture,
    iter_sequence,
    read_image,
    validate_rgb,
)
from tacdex.sim.frame import TactileFrame


class EndOfStream(InputError):
    """The recording has no more frames (or the camera stopped delivering them)."""


class Capture(Protocol):
    """The part of ``cv2.VideoCapture`` a camera source uses."""

    def isOpened(self) -> bool:  # OpenCV's name
        """Whether the source opened."""
        ...

    def read(self) -> tuple[bool, np.ndarray | None]:
        """(ok, the next BGR frame or None)."""
        ...

    def get(self, prop: int) -> float:
        """A ``cv2.CAP_PROP_*`` property."""
        ...

    def release(self) -> None:
        """Close the source."""
        ...


@dataclass(frozen=True)
class CameraConfig:
    """Where the frames come from and how to read them.

    Attributes:
        source: camera index (int), or a video file or image folder (path).
        reference: no-contact image file (kept in a source folder of images, it is not
            one of its frames); None: the median of the first ``reference_frames`` frames.
        reference_frames: frames averaged into the reference when ``reference`` is None.
        calibration: ``tacdex calibrate --out`` JSON: frames are rectified, and its scale is
            the default ``mm_per_px``.
        mm_per_px: image scale (mm per px); None: the calibration's, else GelSlim 3.0's.
        fps: frame rate of a recording (Hz) for its time stamps; None: the video's own, or
            90 for an image folder.
    """

    source: int | str | Path
    reference: str | Path | None = None
    reference_frames: int = 10
    calibration: str | Path | None = None
    mm_per_px: float | None = None
    fps: float | None = None

    def __post_init__(self) -> None:
        if isinstance(self.source, bool) or not isinstance(self.source, (int, str, Path)):
            raise ConfigError("source", self.source, "a camera index, video file or folder")
        if isinstance(self.source, int) and self.source < 0:
            raise ConfigError("source", self.source, "a camera index >= 0")
        if not (isinstance(self.reference_frames, int) and 1 <= self.reference_frames <= 1000):
            raise ConfigError("reference_frames", self.reference_frames, "an integer in [1, 1000]")
        if self.mm_per_px is not None and not (
            math.isfinite(self.mm_per_px) and self.mm_per_px > 0
        ):
            raise ConfigError("mm_per_px", self.mm_per_px, "a scale > 0 (mm per px)")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ConfigError("fps", self.fps, "a frame rate > 0 (Hz)")


class CameraGelSlim:
    """A real tactile sensor's frames, as :class:`~tacdex.sim.frame.TactileFrame` (see the
    module docstring). Use as a context manager, or call :meth:`close`.

    Args:
        config: the source and how to read it.
        capture: an opened ``cv2.VideoCapture``-like object to read instead of opening
            ``config.source`` (a camera driver of one's own, or a test double).
    """

    def __init__(self, config: CameraConfig, capture: Capture | None = None) -> None:
        self.config = config
        self.calibration = Calibration.load(config.calibration) if config.calibration else None
        self.mm_per_px = image_scale(config.mm_per_px, self.calibration)
        self._capture: Capture | None = None
        self._live = False
        self._frames = self._open(config, capture)
        self._index = 0
        self._t0 = time.monotonic()
        if config.reference is not None:
            self.rgb_ref = self._rectified(read_image(config.reference))
        else:
            first = [self._next_raw() for _ in range(config.reference_frames)]
            self.rgb_ref = np.median(np.stack(first), axis=0).round().astype(np.uint8)
            self._index = 0  # the reference frames are not frames of the sequence

    def _open(self, config: CameraConfig, capture: Capture | None) -> Iterator[np.ndarray]:
        import cv2

        if capture is None and not isinstance(config.source, int):
            p = Path(config.source)
            if not p.exists():
                raise InputError(f"sensor source not found: {p}")
            if p.is_dir():
                self.fps = config.fps or 90.0
                return iter_sequence(p, exclude=config.reference)  # not a frame of it
            if p.suffix.lower() in IMAGE_SUFFIXES:
                raise InputError(f"a single image is not a sensor stream: {p}")
        if capture is None:
            src = config.source
            capture = cv2.VideoCapture(src if isinstance(src, int) else str(src))
        if not capture.isOpened():
            raise InputError(f"cannot open the sensor source {config.source!r}")
        self._capture = capture
        self._live = isinstance(config.source, int)
        own = capture.get(cv2.CAP_PROP_FPS) if not self._live else 0.0
        self.fps = config.fps or (own if own and math.isfinite(own) and own > 0 else 90.0)
        return iter_capture(capture)

    def _rectified(self, rgb: np.ndarray) -> np.ndarray:
        rgb = validate_rgb(rgb, "sensor image")
        return self.calibration.rectify(rgb) if self.calibration is not None else rgb

    def _next_raw(self) -> np.ndarray:
        try:
            img = next(self._frames)
        except StopIteration:
            raise EndOfStream(f"no more frames from {self.config.source!r}") from None
        self._index += 1
        return self._rectified(img)

    def read(self) -> TactileFrame:
        """The next frame; raises :class:`EndOfStream` when the source has no more."""
        rgb = self._next_raw()
        if rgb.shape != self.rgb_ref.shape:
            raise InputError(
                f"frame {self._index - 1} is {rgb.shape} but the reference is {self.rgb_ref.shape}"
            )
        t = time.monotonic() - self._t0 if self._live else (self._index - 1) / self.fps
        return TactileFrame(rgb=rgb, rgb_ref=self.rgb_ref, mm_per_px=self.mm_per_px, t_s=t)

    def __iter__(self) -> Iterator[TactileFrame]:
        """Every remaining frame."""
        while True:
            try:
                yield self.read()
            except EndOfStream:
                return

    def close(self) -> None:
        """Release the camera or the video file."""
        if self._capture is not None:
            self._capture.release()
            self._capture = None

    def __enter__(self) -> CameraGelSlim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
