"""The small estimator interface offline processing runs, and its perception adapter.

Processing only needs a :class:`FrameEstimator`: an object that is reset at the start of
every sequence (episode) and then called once per frame, in order, with what a real sensor
gives (image, no-contact reference, scale, optionally tracked markers), returning a mapping
with some of the :data:`ESTIMATE_FIELDS`. Fields it leaves out are stored as their fill
value. :class:`PerceptionEstimator` wraps either estimator family of :mod:`tacdex.perception`
(``opencv`` or ``cnn``); :class:`EstimatorFamily` is its picklable factory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from tacdex.errors import ConfigError

#: Estimate fields: name -> (dtype, per-frame shape, fill value when not estimated).
ESTIMATE_FIELDS: dict[str, tuple[np.dtype, tuple[int, ...], Any]] = {
    "contact": (np.dtype(np.bool_), (), False),
    "contact_type": (np.dtype(np.uint8), (), 0),
    "centroid_px": (np.dtype(np.float64), (2,), math.nan),
    "area_mm2": (np.dtype(np.float64), (), math.nan),
    "line": (np.dtype(np.float64), (3,), math.nan),
    "line_std": (np.dtype(np.float64), (2,), math.nan),
    "slip_state": (np.dtype(np.int8), (), -1),
    "slip_confidence": (np.dtype(np.float64), (), math.nan),
}
#: Estimator families of :mod:`tacdex.perception` that processing can run.
ESTIMATOR_FAMILIES: tuple[str, ...] = ("opencv", "cnn")
#: ``contact_type`` codes of a results file (schema version 1; the file's ``contact_types``
#: attribute lists them). Not the estimators' order (:data:`tacdex.perception.contact
#: .CONTACT_TYPES`): the codes stay as written.
CONTACT_TYPES: tuple[str, ...] = ("none", "line", "patch", "point")


class FrameEstimator(Protocol):
    """What offline processing runs over every frame of a sequence."""

    name: str

    def reset(self) -> None:
        """Forget any state: the next frame starts a new sequence."""

    def __call__(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        markers_ref_px: np.ndarray | None = None,
    ) -> Mapping[str, Any]:
        """Estimate one frame (H x W x 3 uint8 image, reference, mm per pixel)."""


class PerceptionEstimator:
    """An estimator family of :mod:`tacdex.perception` behind :class:`FrameEstimator`.

    Args:
        family: ``"opencv"`` (marker tracking, image moments) or ``"cnn"`` (the shipped
            convnets); see :func:`tacdex.perception.load_estimator`.
        use_markers: pass the dataset's stored ``markers_px`` to the estimator instead of
            detecting markers in the image. Off by default: in a simulated dataset they
            are the true positions, which a real sensor does not give.
        slip_network: the OpenCV family's slip network (``markers`` or ``frame``; None:
            :data:`~tacdex.perception.slip.DEFAULT_SLIP_NETWORK`).
    """

    def __init__(
        self, family: str = "opencv", use_markers: bool = False, slip_network: str | None = None
    ) -> None:
        from tacdex.perception import load_estimator

        self._estimator = load_estimator(family, slip_network)
        self.family = family
        self.name = f"perception-{family}"
        self.use_markers = use_markers

    def reset(self) -> None:
        """Start a new sequence (forget marker motion and slip history)."""
        self._estimator.reset()

    def __call__(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        markers_ref_px: np.ndarray | None = None,
    ) -> dict[str, Any]:
        """Estimate contact geometry and slip state of one frame."""
        markers = markers_px if self.use_markers else None
        return estimate_fields(self._estimator.estimate_images(rgb, rgb_ref, mm_per_px, markers))

    def estimate_episode(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        markers_ref_px: np.ndarray | None = None,
        t_s: np.ndarray | None = None,
    ) -> list[dict[str, Any]]:
        """Estimate a whole sequence (N x H x W x 3 frames in order), after :meth:`reset`.

        Estimators with a batched sequence path (the CNNs) run their models over the
        whole episode at once; the others go frame by frame with the same results.
        """
        self.reset()
        batched = getattr(self._estimator, "estimate_sequence", None)
        if batched is not None and not self.use_markers:
            return [estimate_fields(e) for e in batched(rgb, rgb_ref, mm_per_px, t_s)]
        return [
            self(rgb[i], rgb_ref, mm_per_px, None if markers_px is None else markers_px[i])
            for i in range(len(rgb))
        ]


class EstimatorFamily:
    """Picklable factory of :class:`PerceptionEstimator` for one family (pool workers)."""

    def __init__(
        self, family: str = "opencv", use_markers: bool = False, slip_network: str | None = None
    ) -> None:
        from tacdex.perception.families import check_slip_network

        if family not in ESTIMATOR_FAMILIES:
            raise ConfigError("estimator", family, f"one of {list(ESTIMATOR_FAMILIES)}")
        check_slip_network(family, slip_network)
        self.family, self.use_markers, self.slip_network = family, use_markers, slip_network
        self.name = f"perception-{family}"

    @property
    def slip_network_used(self) -> str | None:
        """The OpenCV family's slip network as it runs (its default when none was given);
        None for the CNN family."""
        from tacdex.perception.families import slip_network_used

        return slip_network_used(self.family, self.slip_network)

    def __call__(self) -> PerceptionEstimator:
        """A fresh estimator of this family."""
        return PerceptionEstimator(self.family, self.use_markers, self.slip_network)


def estimate_fields(est: Any) -> dict[str, Any]:
    """The :data:`ESTIMATE_FIELDS` of one :class:`tacdex.perception.estimator.Estimate`."""
    contact = est.contact
    out: dict[str, Any] = {
        "contact": bool(contact.contact),
        "contact_type": CONTACT_TYPES.index(contact.type) if contact.type in CONTACT_TYPES else 0,
        "area_mm2": float(contact.area_mm2),
        "slip_state": int(est.slip.state),
        "slip_confidence": float(est.slip.confidence),
    }
    if contact.centroid_px is not None:
        out["centroid_px"] = contact.centroid_px
    if contact.line is not None:
        out["line"] = contact.line.as_array()
        out["line_std"] = (contact.line.angle_std_rad, contact.line.offset_std_m)
    return out


def empty_estimates(n: int) -> dict[str, np.ndarray]:
    """Arrays for ``n`` frames filled with every field's fill value."""
    return {
        key: np.full((n, *shape), fill, dtype=dtype)
        for key, (dtype, shape, fill) in ESTIMATE_FIELDS.items()
    }


def store_estimate(arrays: dict[str, np.ndarray], i: int, estimate: Mapping[str, Any]) -> None:
    """Copy one frame's estimate into row ``i`` of :func:`empty_estimates` arrays."""
    for key, value in estimate.items():
        if key in arrays:
            arrays[key][i] = np.asarray(value, dtype=arrays[key].dtype)
