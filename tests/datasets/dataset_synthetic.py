"""Synthetic episodes with the frame contract's keys and dtypes (no simulator needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tacdex.datasets.generate import shard_summary
from tacdex.datasets.manifest import write_manifest
from tacdex.datasets.schema import (
    DATASET_FILE,
    DATASET_FORMAT,
    EPISODE_PARAM_KEYS,
    SCHEMA_VERSION,
    SHARD_PATTERN,
)
from tacdex.datasets.shard import ShardWriter


def synthetic_episode(
    rng: np.random.Generator, frames: int = 5, h: int = 16, w: int = 20, m: int = 6
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Random arrays in the stack_frames layout plus random scenario parameters."""
    depth = rng.random((frames, h, w), dtype=np.float32)
    contact = depth > 0.5
    arrays = {
        "depth_mm": np.where(contact, depth, 0).astype(np.float32),
        "rgb": rng.integers(0, 256, (frames, h, w, 3), dtype=np.uint8),
        "markers_px": (rng.random((frames, m, 2)) * w).astype(np.float32),
        "contact_mask": contact,
        "stick_mask": contact & (rng.random((frames, h, w)) > 0.5),
        "slip_state": rng.integers(0, 4, frames).astype(np.uint8),
        "contact_line": rng.normal(size=(frames, 3)),
        "normal_force_n": rng.random(frames) * 5,
        "tangential_force_n": rng.normal(size=(frames, 2)),
        "object_pose_in_sensor": np.tile(np.eye(4), (frames, 1, 1))
        + rng.normal(size=(frames, 4, 4)),
        "t_s": np.arange(frames) / 90.0,
        "rgb_ref": rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        "markers_ref_px": (rng.random((m, 2)) * w).astype(np.float32),
        "mm_per_px": np.float64(0.106),
    }
    params = {}
    for key, (dtype, shape) in EPISODE_PARAM_KEYS.items():
        if key == "object_kind":
            params[key] = np.asarray(rng.integers(0, 3), dtype=dtype)
        else:
            params[key] = rng.random(shape).astype(dtype)
    return arrays, params


def write_synthetic_dataset(
    folder: Path, seed: int = 0, shards: int = 2, episodes_per_shard: int = 2, frames: int = 5
) -> list[tuple[dict, dict]]:
    """A complete dataset folder of synthetic episodes; returns the episodes written."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    config = {"synthetic": True, "seed": seed}
    marker = {"format": DATASET_FORMAT, "schema_version": SCHEMA_VERSION, "config": config}
    (folder / DATASET_FILE).write_text(json.dumps(marker))
    episodes, entries = [], []
    for index in range(shards):
        path = folder / SHARD_PATTERN.format(index=index)
        first = index * episodes_per_shard
        attrs = {"generator_config": config, "seeds": [], "first_episode": first}
        with ShardWriter(path, attrs) as writer:
            for _ in range(episodes_per_shard):
                arrays, params = synthetic_episode(rng, frames)
                writer.add_episode(arrays, int(rng.integers(2**32)), params)
                episodes.append((arrays, params))
        entries.append(shard_summary(path, index, first, writer.n_episodes, writer.n_frames))
    write_manifest(folder, config, entries)
    return episodes
