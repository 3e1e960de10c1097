"""The tactile frame: what one sensor reading holds (the frame contract).

A :class:`TactileFrame` is what a sensor's ``read()`` returns, simulated or real. The fields
a real GelSlim gives are the images and (optionally) tracked markers; the simulator also
fills the ground-truth fields. Estimators read only :attr:`TactileFrame.rgb`,
:attr:`TactileFrame.rgb_ref`, :attr:`TactileFrame.mm_per_px` and, when given, the marker
arrays: never the ground truth.

Frames and units
----------------
Sensor frame S: origin at the gel-pad centre (which is the image centre), z out of the gel
along its outward normal, x along the image columns (+u), y along the image rows (+v).
Pixel (u, v) = (column, row); the centre of pixel (u, v) lies at
``x = (u - (W - 1) / 2) * m_per_px``, ``y = (v - (H - 1) / 2) * m_per_px``.

Contact line: ``(angle_rad, offset_m, length_m)``. ``angle_rad`` in [-pi/2, pi/2) is the
direction of the line measured from +x (+u) towards +y (+v); ``offset_m`` is the signed
distance from the sensor centre to the line along the line's normal
``n = (-sin(angle), cos(angle))``; ``length_m`` is the length of the contact along the line.
All three are NaN when the contact is not line-like.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum
from typing import Protocol, runtime_checkable

import numpy as np


class SlipState(IntEnum):
    """Slip state of a contact: none (no contact), stick, partial (incipient) slip, gross slip."""

    NONE = 0
    STICK = 1
    PARTIAL = 2
    GROSS = 3


#: Per-frame arrays of a frame, in the order datasets and npz files store them.
PER_FRAME_KEYS: tuple[str, ...] = (
    "depth_mm",
    "rgb",
    "markers_px",
    "contact_mask",
    "stick_mask",
    "slip_state",
    "contact_line",
    "normal_force_n",
    "tangential_force_n",
    "object_pose_in_sensor",
    "t_s",
)

#: Arrays that are the same for every frame of one sensor, stored once.
STATIC_KEYS: tuple[str, ...] = ("rgb_ref", "markers_ref_px", "mm_per_px")


@dataclass
class TactileFrame:
    """One reading of a vision-based tactile sensor.

    Attributes:
        rgb: H x W x 3 uint8 camera image of the (deformed) gel with markers.
        rgb_ref: H x W x 3 uint8 image of the same sensor with no contact.
        mm_per_px: image scale (mm per pixel).
        markers_px: M x 2 float32 current marker centres (u, v) in pixels (simulator: the
            true positions; real sensors: tracked positions, or None).
        markers_ref_px: M x 2 float32 marker centres with no contact.
        t_s: time stamp (s).
        depth_mm: H x W float32 gel indentation (mm, >= 0). Ground truth.
        contact_mask: H x W bool, gel in contact with the object. Ground truth.
        stick_mask: H x W bool, contact points that stick (subset of contact). Ground truth.
        slip_state: :class:`SlipState` value as int. Ground truth.
        contact_line: (angle_rad, offset_m, length_m) in S, NaN if not line-like. Ground truth.
        normal_force_n: total normal force on the gel (N). Ground truth.
        tangential_force_n: (f_x, f_y) total shear force the object applies to the gel (N),
            in S. Ground truth.
        object_pose_in_sensor: 4 x 4 homogeneous pose X_SO of the object in S (m). Ground
            truth.
    """

    rgb: np.ndarray
    rgb_ref: np.ndarray
    mm_per_px: float
    markers_px: np.ndarray | None = None
    markers_ref_px: np.ndarray | None = None
    t_s: float = 0.0
    depth_mm: np.ndarray | None = None
    contact_mask: np.ndarray | None = None
    stick_mask: np.ndarray | None = None
    slip_state: int = SlipState.NONE
    contact_line: np.ndarray | None = None
    normal_force_n: float = 0.0
    tangential_force_n: np.ndarray | None = None
    object_pose_in_sensor: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        """Image shape (H, W) in pixels."""
        return (int(self.rgb.shape[0]), int(self.rgb.shape[1]))

    @property
    def has_ground_truth(self) -> bool:
        """True when the simulator filled the ground-truth fields."""
        return self.contact_mask is not None

    def as_dict(self) -> dict[str, object]:
        """All fields as a plain dict (arrays are not copied)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@runtime_checkable
class TactileSensor(Protocol):
    """What every tactile sensor offers, simulated or real: estimators see only this."""

    def read(self) -> TactileFrame:
        """Return the latest frame."""
        ...


def stack_frames(frames: list[TactileFrame]) -> dict[str, np.ndarray]:
    """Stack a sequence of frames into arrays with a first time axis.

    Returns a dict with every key of :data:`PER_FRAME_KEYS` stacked (T, ...) and the
    :data:`STATIC_KEYS` once, as stored in ``tacdex sim render`` npz files and dataset shards.
    Frames must carry ground truth.
    """
    if not frames:
        raise ValueError("stack_frames needs at least one frame")
    out: dict[str, np.ndarray] = {}
    for key in PER_FRAME_KEYS:
        values = [getattr(f, key) for f in frames]
        if any(v is None for v in values):
            raise ValueError(f"frame field {key!r} is missing (None) in some frame")
        out[key] = np.stack([np.asarray(v) for v in values])
    out["slip_state"] = out["slip_state"].astype(np.uint8)
    out["rgb_ref"] = frames[0].rgb_ref
    out["markers_ref_px"] = np.asarray(frames[0].markers_ref_px, dtype=np.float32)
    out["mm_per_px"] = np.float64(frames[0].mm_per_px)
    return out
