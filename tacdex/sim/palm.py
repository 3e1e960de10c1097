"""The palm interface a real robot could implement, and its simulated implementation.

A :class:`Palm` is one end effector carrying a tactile sensor: it reports its pose,
accepts pose commands and returns tactile frames. Controllers talk only to this interface
(plus the frames' non-ground-truth fields), so the same loop can drive a real dual-arm
robot whose palms implement these three methods.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from tacdex.errors import ConfigError
from tacdex.sim.frame import TactileFrame
from tacdex.sim.palm_world import PalmWorld


@runtime_checkable
class Palm(Protocol):
    """A pose-controlled palm with a tactile sensor."""

    def pose(self) -> np.ndarray:
        """Measured pose X_WP (4 x 4, m) of the palm frame P (= the sensor frame S)."""
        ...

    def command(self, X_WP: np.ndarray) -> None:
        """Command the palm to move to X_WP (4 x 4, m)."""
        ...

    def read(self) -> TactileFrame:
        """The latest tactile frame."""
        ...


class SimPalm:
    """Palm ``index`` (0 or 1) of a :class:`~tacdex.sim.palm_world.PalmWorld`."""

    def __init__(self, world: PalmWorld, index: int) -> None:
        if index not in (0, 1):
            raise ConfigError("index", index, "0 or 1")
        self.world = world
        self.index = index

    def pose(self) -> np.ndarray:
        """Measured palm pose X_WP (4 x 4, m)."""
        return self.world.palm_pose(self.index)

    def command(self, X_WP: np.ndarray) -> None:
        """Set the palm's target pose X_WP (4 x 4, m)."""
        self.world.command_palm(self.index, X_WP)

    def read(self) -> TactileFrame:
        """Render the palm's GelSlim frame at the current simulated time."""
        return self.world.read(self.index)

    def target(self) -> np.ndarray:
        """The last commanded pose (4 x 4, m)."""
        return self.world.palms[self.index].target.copy()
