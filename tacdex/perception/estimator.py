"""The estimator interface and the OpenCV estimator.

Every estimator (this OpenCV one, the CNN ones of :mod:`tacdex.perception.cnn`) takes
only what a real sensor gives: the RGB image, a no-contact reference image, the image
scale ``mm_per_px`` and, when already tracked, marker positions; never ground truth. It
returns an :class:`Estimate` (a dataclass with :meth:`Estimate.to_json`).

:func:`estimate_frame` is the one-call, stateless form used per frame by the dataset
pipeline; :class:`OpenCVEstimator` is stateful (marker tracking and slip history) for
sequences: call :meth:`Estimator.reset` between episodes.
:func:`tacdex.perception.load_estimator` gives a fresh estimator of either family
by name (the one call behind ``--estimator``); torch is imported only for the CNN family.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from tacdex.errors import InputError
from tacdex.perception.contact import ContactConfig, ContactDetector, ContactEstimate
from tacdex.perception.io import reference_key, validate_inputs
from tacdex.perception.markers import (
    MarkerDetectorConfig,
    MarkerTrack,
    MarkerTracker,
    detect_markers_with_mask,
    splat_discs,
)
from tacdex.perception.slip import SlipConfig, SlipDetector, SlipEstimate
from tacdex.sim.frame import TactileFrame


@dataclass
class Estimate:
    """Everything estimated from one frame.

    Attributes:
        contact: contact region and geometry.
        slip: slip state with its evidence.
        markers: tracked markers (None on a gel without markers).
        latency_ms: wall time per stage (ms): ``markers``, ``contact``, ``slip``.
        t_s: time stamp of the frame (s).
    """

    contact: ContactEstimate
    slip: SlipEstimate
    markers: MarkerTrack | None = None
    latency_ms: dict[str, float] = field(default_factory=dict)
    t_s: float = 0.0

    def to_json(self) -> dict[str, object]:
        """Plain JSON-able values: the contact fields, ``slip``, ``markers`` summary, latency."""
        out = self.contact.to_json()
        out["slip"] = self.slip.to_json()
        if self.markers is not None:
            out["markers"] = {
                "count": len(self.markers.ref_px),
                "found": int(self.markers.found.sum()),
                "inferred": int(self.markers.inferred.sum()),
            }
        else:
            out["markers"] = None
        out["t_s"] = float(self.t_s)
        out["latency_ms"] = {k: float(v) for k, v in self.latency_ms.items()}
        return out


class Estimator(ABC):
    """One interface for every estimator: images in, :class:`Estimate` out."""

    name: str = "estimator"

    @abstractmethod
    def estimate_images(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> Estimate:
        """Estimate from an image, its no-contact reference, the scale and tracked markers."""

    def reset(self) -> None:  # noqa: B027 - stateless estimators need no reset
        """Forget any sequence state (call between episodes)."""

    def estimate(
        self,
        frame_or_rgb: TactileFrame | np.ndarray,
        rgb_ref: np.ndarray | None = None,
        mm_per_px: float | None = None,
        markers_px: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> Estimate:
        """Estimate from a :class:`TactileFrame` or from images.

        From a frame only ``rgb``, ``rgb_ref``, ``mm_per_px`` and ``t_s`` are read: a
        simulated frame's ``markers_px`` are the true positions, so they are not used
        (pass ``markers_px`` explicitly for markers tracked elsewhere).
        """
        if isinstance(frame_or_rgb, TactileFrame):
            f = frame_or_rgb
            return self.estimate_images(f.rgb, f.rgb_ref, f.mm_per_px, markers_px, f.t_s)
        if rgb_ref is None or mm_per_px is None:
            raise InputError("estimate(rgb, ...) needs rgb_ref and mm_per_px as well")
        return self.estimate_images(frame_or_rgb, rgb_ref, mm_per_px, markers_px, t_s)


class OpenCVEstimator(Estimator):
    """Marker tracking, contact geometry and slip state with classical image processing.

    Args:
        contact: contact-region settings.
        markers: marker-detector settings.
        slip: slip-test settings.
        min_markers: fewer reference markers than this means a gel without markers.
    """

    name = "opencv"

    def __init__(
        self,
        contact: ContactConfig | None = None,
        markers: MarkerDetectorConfig | None = None,
        slip: SlipConfig | None = None,
        min_markers: int = 9,
    ) -> None:
        self.marker_config = markers or MarkerDetectorConfig()
        self.contact = ContactDetector(contact, self.marker_config)
        self.slip = SlipDetector(slip)
        self.min_markers = min_markers
        self._tracker: MarkerTracker | None = None
        self._ref_key: tuple[int, tuple[int, ...], bytes] | None = None

    def reset(self) -> None:
        """Forget marker motion and slip history."""
        if self._tracker is not None:
            self._tracker.reset()
        self.slip.reset()

    def _tracker_for(self, rgb_ref: np.ndarray) -> MarkerTracker | None:
        key = reference_key(rgb_ref)
        if key != self._ref_key:
            ref = detect_markers_with_mask(rgb_ref, self.marker_config).centroids_px
            self._tracker = MarkerTracker(ref) if len(ref) >= self.min_markers else None
            self._ref_key = key
            self.slip.reset()
        return self._tracker

    def estimate_images(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> Estimate:
        """See :meth:`Estimator.estimate_images`; ``markers_px`` (M x 2, u v) skips detection."""
        rgb, rgb_ref, mm_per_px = validate_inputs(rgb, rgb_ref, mm_per_px, t_s)
        lat: dict[str, float] = {}
        t0 = time.perf_counter()
        tracker = self._tracker_for(rgb_ref)
        track: MarkerTrack | None = None
        mask = None
        if markers_px is not None:
            pts = np.asarray(markers_px, np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
                raise InputError(f"markers_px must be a finite (M, 2) array, got {pts.shape}")
            if tracker is not None and len(pts) == len(tracker.ref_px):
                track = MarkerTrack(
                    tracker.ref_px.astype(np.float32),
                    pts.astype(np.float32),
                    np.ones(len(pts), bool),
                )
            elif tracker is not None:
                track = tracker.track(pts)
        else:
            det = detect_markers_with_mask(rgb, self.marker_config)
            mask = det.mask
            if tracker is not None:
                track = tracker.track(det.centroids_px)
                if track.inferred.any():
                    # lost markers (e.g. hidden in the contact's shading) are still there:
                    # leave their discs out of the contact difference too
                    mask = splat_discs(
                        mask.copy(), track.markers_px[track.inferred], det.radius_px + 1
                    )
        t1 = time.perf_counter()
        contact = self.contact.estimate(rgb, rgb_ref, mm_per_px, mask)
        t2 = time.perf_counter()
        slip = self.slip.update(contact, track)
        t3 = time.perf_counter()
        lat = {"markers": (t1 - t0) * 1e3, "contact": (t2 - t1) * 1e3, "slip": (t3 - t2) * 1e3}
        return Estimate(contact, slip, track, lat, float(t_s))


def estimate_frame(
    rgb: np.ndarray,
    rgb_ref: np.ndarray,
    mm_per_px: float,
    markers_px: np.ndarray | None = None,
) -> dict[str, object]:
    """Stateless single-frame estimate as plain JSON-able values (see ``Estimate.to_json``).

    Slip needs a sequence, so a single frame reports stick/none with zero confidence; use
    :class:`OpenCVEstimator` over the frames of an episode for slip.
    """
    return OpenCVEstimator().estimate_images(rgb, rgb_ref, mm_per_px, markers_px).to_json()
