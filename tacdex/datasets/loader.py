"""A torch Dataset over a tacdex dataset folder, opening shards lazily in each worker.

>>> ds = TactileDataset("data/", keys=("rgb", "rgb_ref", "slip_state"),
...                     filter={"slip_state": [2, 3]})
>>> loader = torch.utils.data.DataLoader(ds, batch_size=32, num_workers=2)

Shard files are opened on first access in the process that reads them (a DataLoader
worker never inherits an open HDF5 handle from its parent), read-only, through h5py.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch.utils.data

from tacdex.datasets.manifest import load_manifest
from tacdex.datasets.schema import (
    EPISODE_PARAM_KEYS,
    FRAME_KEYS,
    IMAGE_KEYS,
    SAMPLE_KEYS,
    STATIC_SAMPLE_KEYS,
)
from tacdex.datasets.shard import ShardReader
from tacdex.errors import ConfigError, DatasetError

#: Keys a filter may test: small per-frame arrays and the episode's scenario parameters.
FILTER_KEYS: tuple[str, ...] = (
    *(k for k in FRAME_KEYS if k not in IMAGE_KEYS and k != "markers_px"),
    *EPISODE_PARAM_KEYS,
)
DEFAULT_KEYS: tuple[str, ...] = (
    "rgb",
    "rgb_ref",
    "markers_px",
    "markers_ref_px",
    "mm_per_px",
    "slip_state",
    "contact_line",
    "normal_force_n",
)

Filter = Mapping[str, Any] | Callable[[dict[str, np.ndarray]], np.ndarray]


def _check_keys(keys: Iterable[str], allowed: Sequence[str], field: str) -> tuple[str, ...]:
    keys = tuple(keys)
    unknown = [k for k in keys if k not in allowed]
    if unknown or not keys:
        raise ConfigError(field, unknown or keys, f"a non-empty subset of {list(allowed)}")
    return keys


def _labels(reader: ShardReader, keys: Iterable[str]) -> dict[str, np.ndarray]:
    """Per-frame values of ``keys`` for every frame of one shard (episode params expanded)."""
    out: dict[str, np.ndarray] = {}
    length = reader.episodes("length")
    for key in keys:
        if key in EPISODE_PARAM_KEYS:
            out[key] = np.repeat(reader.episodes(key), length, axis=0)
        else:
            out[key] = reader.frames(key)
    return out


def _filter_mask(spec: Filter, labels: dict[str, np.ndarray], n: int) -> np.ndarray:
    if callable(spec):
        mask = np.asarray(spec(labels), dtype=bool)
        if mask.shape != (n,):
            raise ConfigError(
                "filter", mask.shape, f"a callable returning a bool mask of shape ({n},)"
            )
        return mask
    mask = np.ones(n, dtype=bool)
    for key, wanted in spec.items():
        values = labels[key]
        if values.ndim != 1:
            raise ConfigError("filter", key, "keys with one value per frame (use a callable)")
        allowed = np.atleast_1d(np.asarray(list(wanted) if isinstance(wanted, set) else wanted))
        mask &= np.isin(values, allowed)
    return mask


class TactileDataset(torch.utils.data.Dataset):
    """Frames of a tacdex dataset as a map-style torch Dataset.

    Args:
        root: the dataset folder (with ``manifest.json``).
        keys: sample keys to return; any of :data:`tacdex.datasets.schema.SAMPLE_KEYS`
            (per-frame arrays, plus ``rgb_ref`` / ``markers_ref_px`` of the frame's episode
            and ``mm_per_px``).
        transform: optional callable applied to each sample dict.
        filter: keep only some frames: a mapping ``{key: value or list of values}`` over
            :data:`FILTER_KEYS` (e.g. ``{"slip_state": [2, 3]}``,
            ``{"object_kind": 0}``), or a callable taking a dict of those per-frame arrays
            (one shard at a time) and returning a boolean mask.

    A sample is a dict of numpy arrays (``mm_per_px`` a float); torch's default collate
    turns them into tensors.

    With ``num_workers > 0`` each batch reaches the main process through freshly allocated
    shared memory, which costs more than reading it: on the 2-core development machine
    about 12 ms per 13 MB (a batch of 32 ``rgb`` frames) against 3 ms for the same stack in
    ordinary memory, so a loader of images can be faster in-process
    (``benchmarks/bench_dataset.py`` reports both). ``rgb_ref`` is the same for every frame
    of an episode; leaving it out of ``keys`` halves the traffic of an image loader.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        keys: Iterable[str] = DEFAULT_KEYS,
        transform: Callable[[dict[str, Any]], Any] | None = None,
        filter: Filter | None = None,
    ) -> None:
        self.root = Path(root)
        self.keys = _check_keys(keys, SAMPLE_KEYS, "keys")
        self.transform = transform
        manifest = load_manifest(self.root)
        self._paths = [self.root / s["file"] for s in manifest["shards"]]
        for path in self._paths:
            if not path.is_file():
                raise DatasetError("shard listed in the manifest is missing", path=path)
        filter_keys: tuple[str, ...] = ()
        if filter is not None and not callable(filter):
            filter_keys = _check_keys(filter.keys(), FILTER_KEYS, "filter")
        elif filter is not None:
            filter_keys = FILTER_KEYS
        shard_ids, rows, episodes = [], [], []
        self._mm_per_px: list[float] = []
        for i, path in enumerate(self._paths):
            with ShardReader(path) as reader:
                n = reader.n_frames
                self._mm_per_px.append(float(reader.attrs["mm_per_px"]))
                mask = np.ones(n, dtype=bool)
                if filter is not None:
                    mask = _filter_mask(filter, _labels(reader, filter_keys), n)
                local = np.repeat(np.arange(reader.n_episodes), reader.episodes("length"))
            idx = np.flatnonzero(mask)
            shard_ids.append(np.full(idx.size, i, dtype=np.int32))
            rows.append(idx.astype(np.int64))
            episodes.append(local[idx].astype(np.int64))
        empty = np.zeros(0, np.int64)
        #: shard number, row in the shard and episode row in the shard of every sample
        self.shard_index = np.concatenate(shard_ids) if shard_ids else empty.astype(np.int32)
        self.row_index = np.concatenate(rows) if rows else empty
        self.episode_row_index = np.concatenate(episodes) if episodes else empty
        self._frame_keys = tuple(k for k in self.keys if k in FRAME_KEYS)
        self._static_keys = tuple(k for k in self.keys if k in STATIC_SAMPLE_KEYS)
        self._readers: dict[int, ShardReader] = {}
        self._handles: dict[int, tuple[dict[str, Any], dict[str, Any]]] = {}
        self._pid = os.getpid()
        self._static_cache: dict[tuple[int, int], dict[str, np.ndarray]] = {}

    def __len__(self) -> int:
        return int(self.row_index.size)

    def _reader(self, shard: int) -> ShardReader:
        if self._pid != os.getpid():  # forked into a worker: never reuse the parent's handles
            self._readers = {}
            self._handles = {}
            self._static_cache = {}
            self._pid = os.getpid()
        reader = self._readers.get(shard)
        if reader is None:
            reader = self._readers[shard] = ShardReader(self._paths[shard])
        return reader

    def _datasets(self, shard: int) -> tuple[dict[str, Any], dict[str, Any]]:
        """Open h5py datasets of the sample keys in one shard (cached per process)."""
        handles = self._handles.get(shard) if self._pid == os.getpid() else None
        if handles is None:
            reader = self._reader(shard)
            frames, eps = reader.file["frames"], reader.file["episodes"]
            handles = (
                {k: frames[k] for k in self._frame_keys},
                {k: eps[k] for k in self._static_keys},
            )
            self._handles[shard] = handles
        return handles

    def location(self, index: int) -> tuple[Path, int]:
        """(shard file, row in the shard) of sample ``index``."""
        return self._paths[int(self.shard_index[index])], int(self.row_index[index])

    def __getitem__(self, index: int) -> Any:
        if not -len(self) <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} samples")
        index = int(index) % len(self)
        shard, row = int(self.shard_index[index]), int(self.row_index[index])
        frames, eps = self._datasets(shard)
        sample: dict[str, Any] = {k: ds[row] for k, ds in frames.items()}
        if self._static_keys:
            episode = int(self.episode_row_index[index])
            cached = self._static_cache.get((shard, episode))
            if cached is None:
                cached = {k: ds[episode] for k, ds in eps.items()}
                if len(self._static_cache) > 64:
                    self._static_cache.clear()
                self._static_cache[(shard, episode)] = cached
            sample.update({k: v.copy() for k, v in cached.items()})
        if "mm_per_px" in self.keys:
            sample["mm_per_px"] = self._mm_per_px[shard]
        return self.transform(sample) if self.transform is not None else sample

    def close(self) -> None:
        """Close every shard file this process opened."""
        self._handles = {}
        for reader in self._readers.values():
            reader.close()
        self._readers = {}

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_readers"] = {}
        state["_handles"] = {}
        state["_static_cache"] = {}
        return state
