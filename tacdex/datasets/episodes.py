"""Randomised scripted episodes: one seed gives one scenario and its rendered frames.

An episode is a :class:`tacdex.sim.ScriptedPress`: an object (box, cylinder or sphere) of
random size and pose pressed into the gel, then slid and twisted, with random friction and
image randomisation (noise, vignetting, uneven and jittered lights). Sizes and offsets scale
with the sensor's footprint so every sensor sees contacts of similar relative size. A few
episodes (:data:`NO_CONTACT_FRACTION`) press beside the gel pad, giving no-contact frames.

With ``GeneratorConfig(scenarios="eval")`` the episodes are drawn instead as ``tacdex
eval`` draws its held-out cases (:func:`sample_eval_episode`): training data from the
distribution the estimators are scored on, from seeds of its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from tacdex.datasets.config import GeneratorConfig
from tacdex.datasets.schema import OBJECT_KINDS

#: Fraction of episodes whose object misses the gel (every frame has no contact).
NO_CONTACT_FRACTION = 0.08


@dataclass(frozen=True)
class EpisodeParams:
    """The randomised parameters of one episode (SI units).

    Attributes:
        object_kind: index into :data:`tacdex.datasets.schema.OBJECT_KINDS`.
        size_m: box (x, y, z) full extents; cylinder (diameter, length, 0); sphere
            (diameter, 0, 0), in m.
        rpy_rad: object orientation (roll, pitch, yaw) in the sensor frame (rad).
        offset_m: (x, y) contact offset from the sensor centre (m).
        press_m: press depth into the gel (m).
        slide_m: (x, y) tangential travel over the episode (m).
        twist_rad: rotation about the sensor z axis over the episode (rad).
        friction: Coulomb friction coefficient object/gel.
        noise_std, vignetting, light_gradient, light_jitter: image randomisation
            (see :class:`tacdex.sim.ImageOptions`).
    """

    object_kind: int
    size_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    offset_m: tuple[float, float]
    press_m: float
    slide_m: tuple[float, float]
    twist_rad: float
    friction: float
    noise_std: float
    vignetting: float
    light_gradient: float
    light_jitter: float

    @property
    def object(self) -> str:
        """Object kind name."""
        return OBJECT_KINDS[self.object_kind]

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Values as numpy arrays keyed like ``EPISODE_PARAM_KEYS``."""
        return {k: np.asarray(getattr(self, k)) for k in self.__dataclass_fields__}


def sample_episode(rng: np.random.Generator, config: GeneratorConfig) -> EpisodeParams:
    """Draw one ``scripted`` episode's parameters from ``rng`` (a fixed number of draws,
    fixed order); :func:`sample_eval_episode` is the ``eval`` source's draw."""
    fx, fy = config.sensor_config().footprint_m
    f = min(fx, fy)
    u = rng.random(16)  # every random number of the episode, drawn at once
    kind = int(u[0] * len(OBJECT_KINDS))
    yaw = (u[1] - 0.5) * math.pi
    if OBJECT_KINDS[kind] == "box":
        size = (f * (0.5 + 0.7 * u[2]), f * (0.3 + 0.5 * u[3]), f * (0.3 + 0.5 * u[4]))
        roll = math.pi / 4 if u[5] < 0.7 else 0.0  # edge-on (line contact) or face-on
        rpy = (roll, 0.0, yaw)
    elif OBJECT_KINDS[kind] == "cylinder":
        size = (f * (0.2 + 0.5 * u[2]), f * (0.8 + 0.8 * u[3]), 0.0)
        rpy = (0.0, 0.0, yaw)
    else:
        size = (f * (0.3 + 0.9 * u[2]), 0.0, 0.0)
        rpy = (0.0, 0.0, 0.0)
    offset = ((u[6] - 0.5) * 0.4 * fx, (u[7] - 0.5) * 0.4 * fy)
    if u[15] < NO_CONTACT_FRACTION:  # beside the gel pad: frames without contact
        gel_x = config.sensor_config().gel_size_mm[0] * 1e-3
        side = 1.0 if u[6] >= 0.5 else -1.0
        offset = (side * (gel_x / 2 + 2 * max(size) + 5e-3), offset[1])
    press = 0.3e-3 + 0.9e-3 * u[8]
    slide_len = 0.0 if u[9] < 0.15 else 0.25 * f * u[10]
    slide_dir = 2 * math.pi * u[11]
    slide = (slide_len * math.cos(slide_dir), slide_len * math.sin(slide_dir))
    twist = 0.0 if u[12] < 0.5 else (u[13] - 0.5) * 0.4
    friction = 0.2 + 0.8 * u[14]
    image = rng.random(4) if config.image_randomisation else np.zeros(4)
    return EpisodeParams(
        object_kind=kind,
        size_m=tuple(float(s) for s in size),
        rpy_rad=tuple(float(a) for a in rpy),
        offset_m=(float(offset[0]), float(offset[1])),
        press_m=float(press),
        slide_m=(float(slide[0]), float(slide[1])),
        twist_rad=float(twist),
        friction=float(friction),
        noise_std=float(4.0 * image[0]),
        vignetting=float(0.3 * image[1]),
        light_gradient=float(0.15 * image[2]),
        light_jitter=float(0.15 * image[3]),
    )


def approach_frames(config: GeneratorConfig) -> int:
    """Frames of an episode that press in from first touch, before the slide: a quarter
    (``scripted``) or, as ``tacdex eval``'s 6 of 36, a sixth (``eval``)."""
    n = config.frames_per_episode
    return n // 6 if config.scenarios == "eval" else n // 4


def sample_eval_episode(
    rng: np.random.Generator, config: GeneratorConfig
) -> tuple[EpisodeParams, int]:
    """One episode of ``tacdex eval``'s held-out distribution, and its render seed.

    The draw is :func:`tacdex.perception.scenarios.draw_case`'s (the same numbers in the
    same order), so an episode seed gives the eval case that a stream of that seed gives.
    The case's marker radius is not applied: episodes keep the sensor's, and the training
    augmentation varies marker size. Without ``image_randomisation`` the image options
    are zero.
    """
    from tacdex.perception.scenarios import draw_case

    n = config.frames_per_episode
    approach = approach_frames(config)
    case = draw_case(rng, n - approach, approach, config.sensor_config())
    sc, opts = case.scenario, case.options
    size_m = tuple(s * 1e-3 for s in sc.size_mm) + (0.0,) * (3 - len(sc.size_mm))
    image = (
        (opts.noise_std, opts.vignetting, opts.light_gradient, opts.light_jitter)
        if config.image_randomisation
        else (0.0, 0.0, 0.0, 0.0)
    )
    params = EpisodeParams(
        object_kind=OBJECT_KINDS.index(sc.object),
        size_m=tuple(float(v) for v in size_m),
        rpy_rad=tuple(float(a) for a in sc.rpy_rad),
        offset_m=(float(sc.offset_m[0]), float(sc.offset_m[1])),
        press_m=float(sc.press_m),
        slide_m=(float(sc.slide_m[0]), float(sc.slide_m[1])),
        twist_rad=float(sc.twist_rad),
        friction=float(sc.friction),
        noise_std=float(image[0]),
        vignetting=float(image[1]),
        light_gradient=float(image[2]),
        light_jitter=float(image[3]),
    )
    return params, case.seed


def scenario(params: EpisodeParams, frames: int, approach: int) -> Any:
    """The simulator's :class:`~tacdex.sim.ScriptedPress` for ``params``.

    The first ``approach`` of the ``frames`` (:func:`approach_frames`) press in from first
    touch (no slide); the rest hold the press while the slide and twist ramp up.
    """
    from tacdex.sim import ScriptedPress

    n_size = {"box": 3, "cylinder": 2, "sphere": 1}[params.object]
    return ScriptedPress(
        object=params.object,
        size_mm=tuple(s * 1e3 for s in params.size_m[:n_size]),
        rpy_rad=params.rpy_rad,
        offset_m=params.offset_m,
        press_m=params.press_m,
        slide_m=params.slide_m,
        twist_rad=params.twist_rad,
        friction=params.friction,
        frames=frames - approach,
        approach_frames=approach,
    )


def render_episode(seed: int, config: GeneratorConfig) -> tuple[dict[str, np.ndarray], dict]:
    """Sample and render one episode.

    Returns:
        (arrays, params): the :func:`tacdex.sim.frame.stack_frames` layout of the
        episode's frames and the :meth:`EpisodeParams.as_arrays` parameters.
    """
    from tacdex.sim import ImageOptions, render_scripted
    from tacdex.sim.frame import stack_frames

    rng = np.random.default_rng(seed)
    if config.scenarios == "eval":
        params, render_seed = sample_eval_episode(rng, config)
    else:
        params = sample_episode(rng, config)
        render_seed = int(rng.integers(0, 2**63 - 1))
    options = ImageOptions(
        noise_std=params.noise_std,
        vignetting=params.vignetting,
        light_gradient=params.light_gradient,
        light_jitter=params.light_jitter,
    )
    frames = render_scripted(
        scenario(params, config.frames_per_episode, approach_frames(config)),
        config=config.sensor_config(),
        options=options,
        seed=render_seed,
    )
    return stack_frames(frames), params.as_arrays()
