"""Simulated GelSlim sensors: the engine-agnostic sensor model and its pybullet adapter.

Start with :class:`GelSlimModel` (render a frame from an object's pose in the sensor frame),
:class:`PybulletGelSlim` (the same sensor mounted on a pybullet body) or
:func:`render_scripted` (press / slide / twist scenarios, as ``tacdex sim render`` runs).
"""

from tacdex.sim.config import (
    ImageOptions,
    Light,
    SensorConfig,
    gelsight_mini,
    gelslim3,
    sensor_config,
)
from tacdex.sim.frame import (
    PER_FRAME_KEYS,
    STATIC_KEYS,
    SlipState,
    TactileFrame,
    TactileSensor,
    stack_frames,
)

# The renderer (with its compiled inner loops) and the names that need pybullet load when
# first used, so the frame contract (which the estimators import) and the command line's
# help start without them.
_LAZY = {
    "GelSlimModel": "tacdex.sim.sensor_model",
    "Box": "tacdex.sim.shapes",
    "Cylinder": "tacdex.sim.shapes",
    "Shape": "tacdex.sim.shapes",
    "Sphere": "tacdex.sim.shapes",
    "make_shape": "tacdex.sim.shapes",
    "PybulletGelSlim": "tacdex.sim.pybullet_sensor",
    "create_object": "tacdex.sim.pybullet_sensor",
    "create_palm": "tacdex.sim.pybullet_sensor",
    "ScriptedPress": "tacdex.sim.scripted",
    "render_scripted": "tacdex.sim.scripted",
}


def __getattr__(name: str) -> object:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'tacdex.sim' has no attribute {name!r}")


__all__ = [
    "PER_FRAME_KEYS",
    "STATIC_KEYS",
    "Box",
    "Cylinder",
    "GelSlimModel",
    "ImageOptions",
    "Light",
    "PybulletGelSlim",
    "ScriptedPress",
    "SensorConfig",
    "Shape",
    "SlipState",
    "Sphere",
    "TactileFrame",
    "TactileSensor",
    "create_object",
    "create_palm",
    "gelsight_mini",
    "gelslim3",
    "make_shape",
    "render_scripted",
    "sensor_config",
    "stack_frames",
]
