"""Dataset summary: sizes, label balance and the generator config (``tacdex dataset info``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from tacdex.datasets.manifest import load_manifest
from tacdex.datasets.schema import OBJECT_KINDS
from tacdex.datasets.shard import ShardReader
from tacdex.errors import DatasetError
from tacdex.sim.frame import SlipState


def dataset_info(folder: str | os.PathLike) -> dict[str, Any]:
    """Summarise a dataset folder.

    Returns a JSON-serialisable dict: ``n_shards``, ``n_episodes``, ``n_frames``,
    ``bytes``, ``image`` (``height_px``, ``width_px``, ``mm_per_px``, ``markers``),
    ``slip_state`` (frames per class), ``object_kind`` (episodes per kind),
    ``contact_fraction`` (frames with contact), ``normal_force_n`` (mean, max),
    ``frames_per_episode`` (min, max) and the generator ``config``.

    Raises:
        DatasetError: no manifest, or a listed shard is missing or unreadable.
    """
    root = Path(folder)
    manifest = load_manifest(root)
    slip = np.zeros(len(SlipState), dtype=np.int64)
    kinds = np.zeros(len(OBJECT_KINDS), dtype=np.int64)
    lengths: list[np.ndarray] = []
    contact = 0
    force_sum, force_max = 0.0, 0.0
    image: dict[str, Any] = {}
    n_bytes = 0
    for entry in manifest["shards"]:
        path = root / entry["file"]
        if not path.is_file():
            raise DatasetError("shard listed in the manifest is missing", path=path)
        n_bytes += path.stat().st_size
        with ShardReader(path) as reader:
            if reader.n_frames == 0:
                continue
            states = reader.frames("slip_state")
            slip += np.bincount(states, minlength=len(SlipState))[: len(SlipState)]
            kind = reader.episodes("object_kind")
            kinds += np.bincount(kind, minlength=len(OBJECT_KINDS))[: len(OBJECT_KINDS)]
            lengths.append(reader.episodes("length"))
            force = reader.frames("normal_force_n")
            contact += int(np.count_nonzero(states != SlipState.NONE))
            force_sum += float(force.sum())
            force_max = max(force_max, float(force.max()))
            if not image:
                frames = reader.file["frames"]
                image = {
                    "height_px": int(frames["rgb"].shape[1]),
                    "width_px": int(frames["rgb"].shape[2]),
                    "mm_per_px": float(reader.attrs["mm_per_px"]),
                    "markers": int(frames["markers_px"].shape[1]),
                }
    n_frames = int(manifest["n_frames"])
    all_lengths = np.concatenate(lengths) if lengths else np.zeros(1, np.int64)
    return {
        "path": str(root),
        "n_shards": int(manifest["n_shards"]),
        "n_episodes": int(manifest["n_episodes"]),
        "n_frames": n_frames,
        "bytes": n_bytes,
        "image": image,
        "slip_state": {s.name.lower(): int(slip[s]) for s in SlipState},
        "object_kind": {k: int(kinds[i]) for i, k in enumerate(OBJECT_KINDS)},
        "contact_fraction": contact / n_frames if n_frames else 0.0,
        "normal_force_n": {"mean": force_sum / n_frames if n_frames else 0.0, "max": force_max},
        "frames_per_episode": {"min": int(all_lengths.min()), "max": int(all_lengths.max())},
        "config": manifest["config"],
    }
