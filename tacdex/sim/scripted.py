"""Scripted interactions: an object pressed into the sensor, then slid and twisted.

:class:`ScriptedPress` is the scenario of ``tacdex sim render`` (and of the demo and the
benchmark); :func:`render_scripted` plays it in a pybullet world: a palm carrying the
sensor, the object moved kinematically, one frame read per step through the pybullet
adapter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from tacdex.errors import ConfigError
from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.frame import TactileFrame
from tacdex.sim.pybullet_sensor import PybulletGelSlim, create_object, create_palm
from tacdex.sim.sensor_model import GelSlimModel
from tacdex.sim.shapes import Shape, make_shape
from tacdex.sim.transforms import pose, rot_z, rpy_matrix, to_pos_quat


def _finite(name: str, values: tuple[float, ...], n: int) -> None:
    if len(values) != n or not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        raise ConfigError(name, values, f"{n} finite numbers")


@dataclass(frozen=True)
class ScriptedPress:
    """Press an object into the gel, then move it tangentially at constant press.

    Attributes:
        object: ``box``, ``cylinder`` or ``sphere``.
        size_mm: box (x, y, z); cylinder (diameter, length); sphere (diameter), in mm.
        rpy_rad: object orientation in S as (roll, pitch, yaw), pybullet's Euler convention.
        offset_m: lateral (x, y) position of the object's centre in S (m).
        press_m: how far the object's lowest point goes past the undeformed gel (m).
        slide_m: total tangential translation (x, y) over the slide frames (m).
        twist_rad: total rotation about the sensor normal over the slide frames (rad).
        friction: object-gel friction coefficient.
        frames: number of frames at full press (the slide and twist ramp over them).
        approach_frames: frames before those, pressing in from first touch (0 = none).
    """

    object: str = "box"
    size_mm: tuple[float, ...] = (30.0, 30.0, 30.0)
    rpy_rad: tuple[float, float, float] = (math.pi / 4, 0.0, 0.0)
    offset_m: tuple[float, float] = (0.0, 0.0)
    press_m: float = 0.5e-3
    slide_m: tuple[float, float] = (0.0, 0.0)
    twist_rad: float = 0.0
    friction: float = 0.5
    frames: int = 30
    approach_frames: int = 0

    def __post_init__(self) -> None:
        make_shape(self.object, tuple(self.size_mm))
        _finite("rpy", tuple(self.rpy_rad), 3)
        _finite("offset", tuple(self.offset_m), 2)
        _finite("slide", tuple(self.slide_m), 2)
        _finite("twist", (self.twist_rad,), 1)
        if not (math.isfinite(self.press_m) and self.press_m > 0):
            raise ConfigError("press_m", self.press_m, "a press depth > 0 (m)")
        if not (math.isfinite(self.friction) and self.friction > 0):
            raise ConfigError("friction", self.friction, "a coefficient > 0")
        if not (isinstance(self.frames, int) and 1 <= self.frames <= 100_000):
            raise ConfigError("frames", self.frames, "an integer in [1, 100000]")
        if not (isinstance(self.approach_frames, int) and 0 <= self.approach_frames <= 100_000):
            raise ConfigError("approach_frames", self.approach_frames, "an integer in [0, 100000]")

    @property
    def shape(self) -> Shape:
        """The object's geometry."""
        return make_shape(self.object, tuple(self.size_mm))

    def poses(self) -> list[np.ndarray]:
        """Object pose X_SO (4 x 4, m) at every frame, approach first."""
        R = rpy_matrix(*self.rpy_rad)
        lowest = self.shape.lowest_offset(R)
        out = []
        for k in range(self.approach_frames):
            press = self.press_m * (k + 1) / (self.approach_frames + 1)
            out.append(pose(R, (*self.offset_m, lowest - press)))
        n = self.frames
        for k in range(n):
            s = k / (n - 1) if n > 1 else 0.0
            xy = np.asarray(self.offset_m) + s * np.asarray(self.slide_m)
            out.append(pose(rot_z(self.twist_rad * s) @ R, (*xy, lowest - self.press_m)))
        return out


def render_scripted(
    scenario: ScriptedPress,
    config: SensorConfig | None = None,
    options: ImageOptions | None = None,
    seed: int = 0,
) -> list[TactileFrame]:
    """Play ``scenario`` in a headless pybullet world and return one frame per step."""
    config = config or gelslim3()
    if scenario.press_m * 1e3 >= config.gel_thickness_mm:
        raise ConfigError(
            "press_mm", scenario.press_m * 1e3, f"< the gel thickness {config.gel_thickness_mm} mm"
        )
    model = GelSlimModel(config, options, seed=seed)
    client = pb.connect(pb.DIRECT)
    try:
        X_WS = pose(None, (0.0, 0.0, 0.1))
        palm = create_palm(client, model, X_WS)
        poses = scenario.poses()
        obj = create_object(client, scenario.shape, X_WS @ poses[0])
        sensor = PybulletGelSlim(client, palm, model)
        sensor.track(obj, scenario.shape, scenario.friction)
        frames = []
        for k, X_SO in enumerate(poses):
            pos, quat = to_pos_quat(X_WS @ X_SO)
            pb.resetBasePositionAndOrientation(obj, pos, quat, physicsClientId=client)
            frames.append(sensor.read(t_s=k / config.fps))
        return frames
    finally:
        pb.disconnect(client)
