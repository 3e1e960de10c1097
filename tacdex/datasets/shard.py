"""HDF5 shards: a crash-safe writer and a lazy reader (h5py only, nothing pickled).

A shard is written under a temporary name (``<name>.tmp-<pid>``) and renamed to its final
name only after it is complete and synced to disk, so a shard file that exists under its
final name is always whole. Attributes are JSON strings or plain numbers; the reader parses
them with :func:`json.loads` and never unpickles anything.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tacdex.datasets.schema import (
    EPISODE_DTYPES,
    EPISODE_KEYS,
    EPISODE_PARAM_KEYS,
    FRAME_DTYPES,
    FRAME_KEYS,
    IMAGE_KEYS,
    SCHEMA_VERSION,
    SHARD_FORMAT,
    SIM_FRAME_KEYS,
)
from tacdex.errors import DatasetError

#: Most rows per chunk for small per-frame arrays (images use one frame per chunk).
SMALL_CHUNK_ROWS = 256
#: Target chunk size (bytes) of small per-frame arrays, so one row read stays cheap.
SMALL_CHUNK_BYTES = 64 * 1024
TMP_MARKER = ".tmp-"
#: Camera images, stored with ``image_compression``.
RAW_IMAGE_KEYS = frozenset({"rgb", "rgb_ref"})


def temp_path(path: Path) -> Path:
    """Temporary name a file is written under before it is renamed to ``path``."""
    return path.with_name(f"{path.name}{TMP_MARKER}{os.getpid()}")


def fsync_path(path: Path) -> None:
    """Flush a file (or a directory entry) to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_text(path: Path, text: str) -> None:
    """Write a text file under a temporary name, sync it and rename it to ``path``."""
    tmp = temp_path(path)
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_path(path.parent)


class ShardWriter:
    """Append episodes to a new shard; the file appears under ``path`` only on success.

    Use as a context manager: on a clean exit the shard is closed, synced and renamed; on an
    exception the temporary file is deleted and nothing appears under ``path``.

    Args:
        path: final file name of the shard.
        attrs: extra attributes (JSON-serialisable values are stored as JSON strings).
        compression: ``"lzf"`` (default), ``"gzip"`` (level 1) or ``None``, for every
            array except the camera images.
        image_compression: the same for ``rgb`` / ``rgb_ref`` (default ``None``: sensor
            noise makes lzf save only ~15 % on them while halving write and read speed).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        attrs: Mapping[str, Any],
        compression: str | None = "lzf",
        image_compression: str | None = None,
    ) -> None:
        for value in (compression, image_compression):
            if value not in ("lzf", "gzip", None):
                raise DatasetError(f"unknown compression {value!r}", path=path)
        self._image_compression = image_compression
        self.path = Path(path)
        self.tmp = temp_path(self.path)
        self._compression = compression
        self._attrs = dict(attrs)
        self._file: h5py.File | None = None
        self.n_frames = 0
        self.n_episodes = 0
        self.mm_per_px: float | None = None

    def __enter__(self) -> ShardWriter:
        self._file = h5py.File(self.tmp, "w", track_order=False)
        self._file.create_group("frames")
        self._file.create_group("episodes")
        return self

    def _dataset(self, group: str, key: str, dtype: np.dtype, row_shape: tuple[int, ...]):
        grp = self._file[group]
        if key in grp:
            ds = grp[key]
            if ds.shape[1:] != row_shape:
                raise DatasetError(
                    f"{group}/{key} has rows of shape {row_shape}, earlier rows {ds.shape[1:]}",
                    path=self.path,
                )
            return ds
        image = key in IMAGE_KEYS or key in ("rgb_ref",)
        row_bytes = max(1, int(np.prod(row_shape, dtype=np.int64)) * dtype.itemsize)
        rows = 1 if image else max(1, min(SMALL_CHUNK_ROWS, SMALL_CHUNK_BYTES // row_bytes))
        opts: dict[str, Any] = {}
        compression = self._image_compression if key in RAW_IMAGE_KEYS else self._compression
        if compression == "gzip":
            opts = {"compression": "gzip", "compression_opts": 1}
        elif compression == "lzf":
            opts = {"compression": "lzf"}
        return grp.create_dataset(
            key,
            shape=(0, *row_shape),
            maxshape=(None, *row_shape),
            chunks=(rows, *row_shape),
            dtype=dtype,
            track_times=False,
            **opts,
        )

    @staticmethod
    def _append(ds: h5py.Dataset, values: np.ndarray) -> None:
        n = ds.shape[0]
        ds.resize(n + values.shape[0], axis=0)
        ds[n:] = values

    def add_episode(
        self, arrays: Mapping[str, np.ndarray], seed: int, params: Mapping[str, Any]
    ) -> None:
        """Append one episode.

        Args:
            arrays: the layout of :func:`tacdex.sim.frame.stack_frames`: every per-frame key
                stacked (T, ...), plus ``rgb_ref`` (H, W, 3), ``markers_ref_px`` (M, 2) and
                ``mm_per_px`` (scalar).
            seed: the episode's seed.
            params: the randomised scenario parameters (keys of ``EPISODE_PARAM_KEYS``).
        """
        if self._file is None:
            raise DatasetError("ShardWriter used outside its context", path=self.path)
        missing = [k for k in (*SIM_FRAME_KEYS, "rgb_ref", "markers_ref_px") if k not in arrays]
        if missing:
            raise DatasetError(f"episode is missing arrays {missing}", path=self.path)
        t = int(np.asarray(arrays["t_s"]).shape[0])
        if t < 1:
            raise DatasetError("an episode needs at least one frame", path=self.path)
        mm_per_px = float(arrays["mm_per_px"])
        if self.mm_per_px is not None and mm_per_px != self.mm_per_px:
            raise DatasetError(
                f"mm_per_px {mm_per_px} differs from the shard's {self.mm_per_px}", path=self.path
            )
        self.mm_per_px = mm_per_px
        per_frame = {
            k: np.asarray(arrays[k]).astype(FRAME_DTYPES[k], copy=False) for k in SIM_FRAME_KEYS
        }
        first_episode = int(self._attrs.get("first_episode", 0))
        per_frame["episode"] = np.full(t, first_episode + self.n_episodes, dtype=np.int64)
        per_frame["frame_in_episode"] = np.arange(t, dtype=np.int32)
        for key in FRAME_KEYS:
            value = per_frame[key]
            if value.shape[0] != t:
                raise DatasetError(
                    f"{key} has {value.shape[0]} frames, t_s has {t}", path=self.path
                )
            self._append(self._dataset("frames", key, FRAME_DTYPES[key], value.shape[1:]), value)
        episode = {
            "start": np.int64(self.n_frames),
            "length": np.int64(t),
            "seed": np.uint64(seed),
            "rgb_ref": np.asarray(arrays["rgb_ref"]),
            "markers_ref_px": np.asarray(arrays["markers_ref_px"]),
            **{k: np.asarray(params[k]) for k in EPISODE_PARAM_KEYS},
        }
        for key in EPISODE_KEYS:
            value = np.asarray(episode[key]).astype(EPISODE_DTYPES[key], copy=False)[None]
            self._append(
                self._dataset("episodes", key, EPISODE_DTYPES[key], value.shape[1:]), value
            )
        self.n_frames += t
        self.n_episodes += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        f, self._file = self._file, None
        if exc_type is not None:
            f.close()
            self.tmp.unlink(missing_ok=True)
            return
        attrs = {
            "format": SHARD_FORMAT,
            "schema_version": SCHEMA_VERSION,
            **self._attrs,
            "n_frames": self.n_frames,
            "n_episodes": self.n_episodes,
            "mm_per_px": self.mm_per_px if self.mm_per_px is not None else float("nan"),
        }
        for key, value in attrs.items():
            f.attrs[key] = value if isinstance(value, int | float) else json.dumps(value)
        f.close()
        fsync_path(self.tmp)
        os.replace(self.tmp, self.path)
        fsync_path(self.path.parent)


def _parse_attr(value: Any) -> Any:
    """An attribute as plain data: JSON strings parsed, anything else left as inert bytes."""
    if isinstance(value, np.void):
        return bytes(value)  # opaque blob (e.g. a pickle): kept as bytes, never loaded
    if isinstance(value, bytes):
        try:
            value = value.decode("utf-8")
        except UnicodeDecodeError:
            return value
    if isinstance(value, str):
        try:
            return json.loads(value)
        except json.JSONDecodeError:
            return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


class ShardReader:
    """Lazy read access to one shard (opens the file on first use, read-only).

    Args:
        path: the shard file.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._attrs: dict[str, Any] | None = None

    @property
    def file(self) -> h5py.File:
        """The open h5py file (opened on first access)."""
        if self._file is None:
            try:
                f = h5py.File(self.path, "r", rdcc_nbytes=4 << 20)
            except (OSError, ValueError) as exc:
                raise DatasetError(f"cannot open shard as HDF5 ({exc})", path=self.path) from None
            fmt = _parse_attr(f.attrs.get("format"))
            version = _parse_attr(f.attrs.get("schema_version"))
            if fmt != SHARD_FORMAT:
                f.close()
                raise DatasetError(f"not a tacdex shard (format={fmt!r})", path=self.path)
            if version != SCHEMA_VERSION:
                f.close()
                raise DatasetError(
                    f"schema version {version!r} is not the supported {SCHEMA_VERSION}",
                    path=self.path,
                )
            self._file = f
        return self._file

    @property
    def attrs(self) -> dict[str, Any]:
        """All attributes, JSON strings parsed."""
        if self._attrs is None:
            self._attrs = {k: _parse_attr(v) for k, v in self.file.attrs.items()}
        return self._attrs

    @property
    def n_frames(self) -> int:
        """Number of frames in the shard."""
        return int(self.attrs["n_frames"])

    @property
    def n_episodes(self) -> int:
        """Number of episodes in the shard."""
        return int(self.attrs["n_episodes"])

    def frame_keys(self) -> list[str]:
        """Per-frame keys present in the shard."""
        return list(self.file["frames"].keys())

    def frame(self, index: int, keys: Iterable[str] = FRAME_KEYS) -> dict[str, np.ndarray]:
        """Read the arrays of one frame (row ``index``)."""
        frames = self.file["frames"]
        return {k: frames[k][index] for k in keys}

    def frames(self, key: str, rows: slice = slice(None)) -> np.ndarray:
        """Read one per-frame key for a range of rows."""
        return self.file["frames"][key][rows]

    def episodes(self, key: str) -> np.ndarray:
        """Read one per-episode key for every episode of the shard."""
        return self.file["episodes"][key][()]

    def episode_arrays(self, index: int) -> dict[str, np.ndarray]:
        """The :func:`tacdex.sim.frame.stack_frames` layout of episode ``index`` (0-based)."""
        eps = self.file["episodes"]
        start, length = int(eps["start"][index]), int(eps["length"][index])
        out = {k: self.file["frames"][k][start : start + length] for k in SIM_FRAME_KEYS}
        out["rgb_ref"] = eps["rgb_ref"][index]
        out["markers_ref_px"] = eps["markers_ref_px"][index]
        out["mm_per_px"] = np.float64(self.attrs["mm_per_px"])
        return out

    def close(self) -> None:
        """Close the file (it reopens on next use)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        # An open h5py handle must not travel to DataLoader workers: each reopens lazily.
        return {"path": self.path, "_file": None, "_attrs": None}
