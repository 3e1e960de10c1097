"""Generator configuration: a frozen, validated dataclass that fully defines a dataset.

The same :class:`GeneratorConfig` always gives the same dataset bytes, whatever the number
of workers or the backend. It is stored as JSON in ``dataset.json``, in the manifest and in
every shard's attributes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from tacdex.errors import ConfigError
from tacdex.sim.config import SENSORS, SensorConfig, sensor_config

COMPRESSIONS: tuple[str, ...] = ("lzf", "gzip", "none")
#: Where episodes are drawn from: ``scripted`` (:func:`tacdex.datasets.episodes.sample_episode`'s
#: own ranges) or ``eval`` (the held-out draw of ``tacdex eval``,
#: :func:`tacdex.perception.scenarios.draw_case`, from the dataset's own episode seeds).
SCENARIO_SOURCES: tuple[str, ...] = ("scripted", "eval")
MAX_EPISODES = 10_000_000


def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise ConfigError(name, value, f"an integer in [{lo}, {hi}]")


@dataclass(frozen=True)
class GeneratorConfig:
    """What to generate.

    Attributes:
        seed: master seed (integer >= 0); every episode's seed derives from it and the
            episode number.
        episodes: number of episodes (>= 1).
        episodes_per_shard: episodes per HDF5 shard (>= 1); the unit of work and of resume.
        frames_per_episode: frames rendered per scripted episode (>= 2).
        sensor: sensor name (``gelslim3`` or ``gelsight_mini``).
        image_scale: image resolution factor in (0, 1]; the footprint on the gel is kept
            (``mm_per_px`` grows by ``1 / image_scale``). 1 is the sensor's native size.
        image_randomisation: draw per-episode noise, vignetting and lighting changes.
        compression: shard compression of depth, masks and small arrays: ``lzf``, ``gzip``
            (level 1) or ``none``.
        image_compression: the same for the camera images ``rgb`` / ``rgb_ref``; ``none`` by
            default (noisy images barely compress, and compression halves the speed).
        scenarios: where episodes are drawn from (:data:`SCENARIO_SOURCES`): ``scripted``
            (the default) or ``eval``, the distribution of ``tacdex eval``'s held-out sets
            (its objects, poses, presses, slides, friction and image options; the sensor's
            own marker radius; the first sixth of the frames press in, so ``--frames 36``
            gives the eval's 6 + 30 frames and its slide speeds).
    """

    seed: int = 0
    episodes: int = 16
    episodes_per_shard: int = 4
    frames_per_episode: int = 24
    sensor: str = "gelslim3"
    image_scale: float = 1.0
    image_randomisation: bool = True
    compression: str = "lzf"
    image_compression: str = "none"
    scenarios: str = "scripted"

    def __post_init__(self) -> None:
        _check_int("seed", self.seed, 0, 2**63 - 1)
        _check_int("episodes", self.episodes, 1, MAX_EPISODES)
        _check_int("episodes_per_shard", self.episodes_per_shard, 1, 100_000)
        _check_int("frames_per_episode", self.frames_per_episode, 2, 10_000)
        if self.sensor not in SENSORS:
            raise ConfigError("sensor", self.sensor, f"one of {sorted(SENSORS)}")
        scale = self.image_scale
        if not (isinstance(scale, int | float) and math.isfinite(scale) and 0.05 <= scale <= 1.0):
            raise ConfigError("image_scale", scale, "a number in [0.05, 1]")
        if not isinstance(self.image_randomisation, bool):
            raise ConfigError("image_randomisation", self.image_randomisation, "True or False")
        for name in ("compression", "image_compression"):
            if getattr(self, name) not in COMPRESSIONS:
                raise ConfigError(name, getattr(self, name), f"one of {list(COMPRESSIONS)}")
        if self.scenarios not in SCENARIO_SOURCES:
            raise ConfigError("scenarios", self.scenarios, f"one of {list(SCENARIO_SOURCES)}")
        self.sensor_config()  # the scaled sensor must itself be valid

    @property
    def n_shards(self) -> int:
        """Number of shards the dataset is split into."""
        return -(-self.episodes // self.episodes_per_shard)

    def shard_episodes(self, index: int) -> range:
        """Dataset-wide episode numbers held by shard ``index``."""
        start = index * self.episodes_per_shard
        return range(start, min(start + self.episodes_per_shard, self.episodes))

    def sensor_config(self) -> SensorConfig:
        """The sensor configuration episodes are rendered with (resolution scaled)."""
        base = sensor_config(self.sensor)
        if self.image_scale == 1.0:
            return base
        return base.with_(
            height_px=max(16, round(base.height_px * self.image_scale)),
            width_px=max(16, round(base.width_px * self.image_scale)),
            mm_per_px=base.mm_per_px / self.image_scale,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict of the fields.

        ``scenarios`` is left out at its default, so datasets made before it existed keep
        their stored configuration (and resume) unchanged.
        """
        data = dataclasses.asdict(self)
        if data["scenarios"] == "scripted":
            del data["scenarios"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GeneratorConfig:
        """Build from :meth:`to_dict` output (unknown fields are an error)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError("generator_config", unknown, f"only fields {sorted(names)}")
        return cls(**data)
