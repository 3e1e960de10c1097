"""Contact state of one palm as the controller sees it: estimated and planned.

A :class:`ContactEstimate` is what the tactile estimators deliver for one palm in one
sensor frame (contact line in the sensor frame S, slip state, normal force). It may be
invalid (no contact seen, NaN line, lost markers); the controller then holds or backs off
instead of raising. :class:`PlannedContact` is what the primitive's plan expects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tacdex.errors import ConfigError

#: Slip-state codes (same values as :class:`tacdex.sim.frame.SlipState`).
SLIP_NONE, SLIP_STICK, SLIP_PARTIAL, SLIP_GROSS = 0, 1, 2, 3


@dataclass(frozen=True)
class ContactEstimate:
    """Estimated contact state of one palm.

    Attributes:
        angle_rad: contact-line angle in S (rad), NaN when no line is seen.
        offset_m: signed contact-line offset from the sensor centre (m), NaN when unseen.
        slip_state: 0 none (no contact), 1 stick, 2 partial slip, 3 gross slip.
        normal_force_n: estimated normal force (N), NaN when unknown.
    """

    angle_rad: float
    offset_m: float
    slip_state: int
    normal_force_n: float

    def __post_init__(self) -> None:
        if int(self.slip_state) not in (SLIP_NONE, SLIP_STICK, SLIP_PARTIAL, SLIP_GROSS):
            raise ConfigError("slip_state", self.slip_state, "0, 1, 2 or 3")
        if math.isfinite(self.normal_force_n) and self.normal_force_n < 0.0:
            raise ConfigError("normal_force_n", self.normal_force_n, ">= 0 N or NaN")

    @property
    def in_contact(self) -> bool:
        """True when a contact is seen (slip state other than none)."""
        return int(self.slip_state) != SLIP_NONE

    @property
    def valid(self) -> bool:
        """True when the estimate can drive the controller: a contact with a finite line.

        The normal force may be unknown (NaN); the controller then assumes the planned one.
        """
        return self.in_contact and math.isfinite(self.angle_rad) and math.isfinite(self.offset_m)

    @property
    def has_force(self) -> bool:
        """True when the normal force is estimated (finite)."""
        return math.isfinite(self.normal_force_n)

    @property
    def slipping(self) -> bool:
        """True for partial (incipient) or gross slip."""
        return int(self.slip_state) in (SLIP_PARTIAL, SLIP_GROSS)

    @classmethod
    def lost(cls) -> ContactEstimate:
        """The estimate of a frame where nothing could be estimated."""
        return cls(math.nan, math.nan, SLIP_NONE, math.nan)

    @classmethod
    def from_perception(cls, estimate: Any, normal_force_n: float = math.nan) -> ContactEstimate:
        """Adapter from a :class:`tacdex.perception.estimator.Estimate` (duck-typed: uses
        ``estimate.contact.contact``, ``estimate.contact.line`` and ``estimate.slip.state``).

        No contact or no line-like contact gives an invalid estimate (the controller holds).
        The perception stack estimates no force, so ``normal_force_n`` comes from elsewhere
        (e.g. the palm's press depth times the gel stiffness), NaN when unknown.
        """
        contact = getattr(estimate, "contact", None)
        line = getattr(contact, "line", None)
        seen = bool(getattr(contact, "contact", False))
        slip = int(getattr(getattr(estimate, "slip", None), "state", SLIP_NONE))
        if not seen or line is None:
            return cls(math.nan, math.nan, SLIP_NONE, normal_force_n)
        return cls(
            float(line.angle_rad), float(line.offset_m), max(slip, SLIP_STICK), normal_force_n
        )

    @classmethod
    def from_frame_truth(cls, frame: Any) -> ContactEstimate:
        """Ground-truth contact state of a simulated ``TactileFrame`` (oracle mode only)."""
        line = np.asarray(
            frame.contact_line
            if frame.contact_line is not None
            else (math.nan, math.nan, math.nan),
            dtype=float,
        )
        return cls(
            float(line[0]), float(line[1]), int(frame.slip_state), float(frame.normal_force_n)
        )


@dataclass(frozen=True)
class PlannedContact:
    """Planned contact state of one palm.

    Attributes:
        angle_rad: planned contact-line angle in S (rad).
        offset_m: planned contact-line offset (m).
        normal_force_n: planned normal force (N, >= 0).
    """

    angle_rad: float = 0.0
    offset_m: float = 0.0
    normal_force_n: float = 2.0

    def __post_init__(self) -> None:
        for name in ("angle_rad", "offset_m", "normal_force_n"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(name, getattr(self, name), "a finite value")
        if self.normal_force_n < 0.0:
            raise ConfigError("normal_force_n", self.normal_force_n, ">= 0 N")
