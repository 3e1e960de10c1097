"""Random held-out scenarios for the perception evaluation (seeded).

:func:`sample_cases` draws object kinds and sizes, poses, press depths, slides,
twists, friction and image randomisation (noise, lighting, vignetting, marker size) from
one seed; the same seed gives the same scenarios. :func:`draw_case` is one such draw
(``tacdex dataset generate --scenarios eval`` draws its episodes with it).
:func:`render_case` renders an episode; :func:`render_clear` the same sensor with the object
held clear of the gel (frames without contact, for false contacts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.errors import ConfigError
from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.frame import TactileFrame
from tacdex.sim.scripted import ScriptedPress, render_scripted
from tacdex.sim.sensor_model import GelSlimModel


@dataclass(frozen=True)
class EvalCase:
    """One held-out episode: the scripted interaction, the sensor, its image options."""

    scenario: ScriptedPress
    sensor: SensorConfig
    options: ImageOptions
    seed: int


def _scenario(rng: np.random.Generator, frames: int, approach: int) -> ScriptedPress:
    kind = rng.choice(["box_edge", "box_edge", "box_edge", "box_face", "cylinder", "sphere"])
    yaw = float(rng.uniform(-math.pi / 2, math.pi / 2))
    offset = tuple(float(v) for v in rng.uniform(-6e-3, 6e-3, 2))
    press = float(rng.uniform(0.3e-3, 1.0e-3))
    if kind == "box_edge":
        obj, size = "box", (rng.uniform(15, 40), rng.uniform(15, 30), rng.uniform(15, 30))
        rpy = (float(np.radians(rng.uniform(30, 60))), 0.0, yaw)
    elif kind == "box_face":
        obj, size = "box", (rng.uniform(6, 14), rng.uniform(6, 14), rng.uniform(10, 20))
        rpy = (0.0, 0.0, yaw)
        press = float(rng.uniform(0.2e-3, 0.5e-3))
    elif kind == "cylinder":
        obj, size = "cylinder", (rng.uniform(10, 30), rng.uniform(20, 40))
        rpy = (0.0, 0.0, yaw)
    else:
        obj, size = "sphere", (rng.uniform(10, 30),)
        rpy = (0.0, 0.0, 0.0)
    if rng.random() < 0.2:
        slide, twist = (0.0, 0.0), 0.0
    else:
        mag = float(rng.uniform(0.5e-3, 4e-3))
        ang = float(rng.uniform(-math.pi, math.pi))
        slide = (mag * math.cos(ang), mag * math.sin(ang))
        twist = float(rng.uniform(-0.15, 0.15)) if rng.random() < 0.4 else 0.0
    return ScriptedPress(
        object=obj,
        size_mm=tuple(float(s) for s in size),
        rpy_rad=rpy,
        offset_m=offset,
        press_m=press,
        slide_m=slide,
        twist_rad=twist,
        friction=float(rng.uniform(0.3, 1.0)),
        frames=frames,
        approach_frames=approach,
    )


def draw_case(
    rng: np.random.Generator,
    frames: int = 30,
    approach_frames: int = 6,
    sensor: SensorConfig | None = None,
) -> EvalCase:
    """One held-out episode drawn from ``rng``: the draw :func:`sample_cases` repeats.

    Args:
        rng: the random stream (advanced by a fixed sequence of draws).
        frames: frames at full press (the slide and twist ramp over them).
        approach_frames: frames pressing in from first touch before those.
        sensor: the sensor whose marker radius is drawn (default: ``gelslim3``); sizes,
            offsets and slides are in mm as for the GelSlim 3 whatever the sensor.
    """
    sc = _scenario(rng, frames, approach_frames)
    sensor = (sensor or gelslim3()).with_(marker_radius_mm=float(rng.uniform(0.25, 0.4)))
    opts = ImageOptions(
        noise_std=float(rng.uniform(0.0, 5.0)),
        vignetting=float(rng.uniform(0.0, 0.4)),
        light_gradient=float(rng.uniform(0.0, 0.2)),
        light_jitter=float(rng.uniform(0.0, 0.2)),
    )
    return EvalCase(sc, sensor, opts, int(rng.integers(0, 2**31 - 1)))


def sample_cases(seed: int, n: int, frames: int = 30, approach_frames: int = 6) -> list[EvalCase]:
    """``n`` random episodes from ``seed`` (objects, motions, friction, image options)."""
    if not (isinstance(n, int) and n >= 1):
        raise ConfigError("n", n, "an integer >= 1")
    if not (isinstance(seed, int) and seed >= 0):
        raise ConfigError("seed", seed, "an integer >= 0")
    rng = np.random.default_rng(seed)
    base = gelslim3()
    return [draw_case(rng, frames, approach_frames, base) for _ in range(n)]


def render_case(case: EvalCase) -> list[TactileFrame]:
    """Render one held-out episode with the simulator."""
    return render_scripted(case.scenario, case.sensor, case.options, seed=case.seed)


def render_clear(case: EvalCase, frames: int = 4) -> list[TactileFrame]:
    """``frames`` no-contact frames of the episode's sensor (same reference and image options).

    The object is held above its first pose, its lowest point 1 mm clear of the
    undeformed gel and 0.5 mm further each frame; the frames carry the simulator's (empty)
    contact truth.
    """
    if not (isinstance(frames, int) and frames >= 0):
        raise ConfigError("frames", frames, "an integer >= 0")
    model = GelSlimModel(case.sensor, case.options, seed=case.seed)
    sc = case.scenario
    X_SO = sc.poses()[0].copy()
    touching_z = sc.shape.lowest_offset(X_SO[:3, :3])  # origin height at first touch (m)
    out = []
    for k in range(frames):
        X_SO[2, 3] = touching_z + 1e-3 + 0.5e-3 * k
        out.append(model.render(sc.shape, X_SO, sc.friction, t_s=k / case.sensor.fps))
    return out
