"""Dataset generation: a pure shard function run by a local process pool or by Ray.

:func:`generate_shard` renders a list of episode seeds into one shard file; it depends on
nothing but its arguments, so the dataset is byte-identical whatever the number of
workers, the order shards finish in, or the backend. :func:`generate_dataset` prepares the
folder, skips shards that are already complete (resume), runs the rest and writes the
manifest last. A run killed at any moment leaves only whole shards under their final names
(plus temporary files, removed by the next run).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tacdex.datasets.config import GeneratorConfig
from tacdex.datasets.manifest import sha256_file, write_manifest
from tacdex.datasets.schema import (
    DATASET_FILE,
    DATASET_FORMAT,
    MANIFEST_FILE,
    SCHEMA_VERSION,
    SHARD_PATTERN,
)
from tacdex.datasets.shard import TMP_MARKER, ShardReader, ShardWriter, atomic_write_text
from tacdex.errors import ConfigError, DatasetError
from tacdex.workers import check_not_bootstrapping, run_in_workers

BACKENDS: tuple[str, ...] = ("local", "ray")
LOCK_FILE = ".lock"


def episode_seed(seed: int, episode: int) -> int:
    """Seed of dataset-wide episode number ``episode`` under master seed ``seed``."""
    state = np.random.SeedSequence([int(seed), int(episode)]).generate_state(1, np.uint64)
    return int(state[0])


def shard_seeds(config: GeneratorConfig, index: int) -> list[int]:
    """Episode seeds of shard ``index``."""
    return [episode_seed(config.seed, e) for e in config.shard_episodes(index)]


def shard_summary(
    path: Path, index: int, first_episode: int, n_episodes: int, n_frames: int
) -> dict:
    """Manifest entry of a finished shard (hashes the file)."""
    return {
        "file": path.name,
        "index": index,
        "first_episode": first_episode,
        "n_episodes": n_episodes,
        "n_frames": n_frames,
        "bytes": path.stat().st_size,
        "sha256": sha256_file(path),
    }


def generate_shard(
    seeds: Sequence[int],
    path: str | os.PathLike,
    config: GeneratorConfig | None = None,
    *,
    first_episode: int = 0,
    index: int = 0,
) -> dict[str, Any]:
    """Render the episodes of ``seeds`` into the shard ``path`` (written atomically).

    Pure: the file's bytes depend only on the arguments.

    Args:
        seeds: one seed per episode (see :func:`episode_seed`).
        path: final shard file name.
        config: generator config (frames per episode, sensor, randomisation).
        first_episode: dataset-wide number of the first episode.
        index: shard number within the dataset.

    Returns:
        The shard's manifest entry (file, index, first_episode, n_episodes, n_frames,
        bytes, sha256).
    """
    from tacdex.datasets.episodes import render_episode

    config = config or GeneratorConfig()
    path = Path(path)
    attrs = {
        "generator_config": config.to_dict(),
        "seeds": [int(s) for s in seeds],
        "first_episode": int(first_episode),
        "shard_index": int(index),
    }

    def codec(name: str) -> str | None:
        return None if name == "none" else name

    with ShardWriter(
        path,
        attrs,
        compression=codec(config.compression),
        image_compression=codec(config.image_compression),
    ) as writer:
        for seed in seeds:
            arrays, params = render_episode(int(seed), config)
            writer.add_episode(arrays, int(seed), params)
    return shard_summary(path, index, first_episode, writer.n_episodes, writer.n_frames)


def _init_worker(die_with_parent: bool = True) -> None:
    """Pool worker set-up: one OpenCV thread; a local worker dies with its parent (Linux)."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover - opencv is a dependency
        pass
    if die_with_parent and sys.platform.startswith("linux"):
        import ctypes
        import signal

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _run_task(task: tuple[list[int], str, dict, int, int]) -> dict[str, Any]:
    seeds, path, config, first_episode, index = task
    return generate_shard(
        seeds, path, GeneratorConfig.from_dict(config), first_episode=first_episode, index=index
    )


def _existing_shard(path: Path, config: GeneratorConfig, index: int) -> dict | None:
    """Manifest entry of an already complete, matching shard, or None (then it is redone)."""
    if not path.is_file():
        return None
    try:
        with ShardReader(path) as reader:
            attrs = reader.attrs
            ok = (
                attrs.get("generator_config") == config.to_dict()
                and attrs.get("seeds") == shard_seeds(config, index)
                and attrs.get("shard_index") == index
            )
            n_frames, n_episodes = reader.n_frames, reader.n_episodes
    except (DatasetError, OSError, KeyError, ValueError):
        ok = False
    if not ok:
        path.unlink()
        return None
    first = config.shard_episodes(index).start
    return shard_summary(path, index, first, n_episodes, n_frames)


def prepare_folder(out: Path, config: GeneratorConfig) -> None:
    """Create ``out`` for ``config`` or accept it for resume; never touch foreign data.

    Raises:
        DatasetError: ``out`` is a file, a non-empty folder that is not a tacdex dataset,
            or a dataset made with another configuration.
    """
    if out.exists() and not out.is_dir():
        raise DatasetError("exists and is not a folder; refusing to overwrite it", path=out)
    marker = out / DATASET_FILE
    if out.is_dir() and not marker.is_file():
        if any(out.iterdir()):
            raise DatasetError(
                "folder exists, is not empty and is not a tacdex dataset (no dataset.json); "
                "refusing to write into it: choose another --out",
                path=out,
            )
    if marker.is_file():
        try:
            info = json.loads(marker.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"dataset.json is not valid JSON ({exc})", path=out) from None
        if not isinstance(info, dict) or info.get("format") != DATASET_FORMAT:
            raise DatasetError("dataset.json is not a tacdex dataset marker", path=out)
        if info.get("schema_version") != SCHEMA_VERSION:
            raise DatasetError(
                f"holds a dataset of schema version {info.get('schema_version')!r}, this tacdex "
                f"writes version {SCHEMA_VERSION}; choose another --out",
                path=out,
            )
        old = info.get("config")
        if old != config.to_dict():
            diff = sorted(
                k
                for k, v in config.to_dict().items()
                if not isinstance(old, dict) or old.get(k) != v
            )
            raise DatasetError(
                f"already holds a dataset generated with other settings ({', '.join(diff)}); "
                "re-run with the same arguments to resume, or choose another --out",
                path=out,
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    text = {"format": DATASET_FORMAT, "schema_version": SCHEMA_VERSION, "config": config.to_dict()}
    atomic_write_text(marker, json.dumps(text, indent=1) + "\n")


@contextlib.contextmanager
def _folder_lock(out: Path) -> Iterator[None]:
    with open(out / LOCK_FILE, "w") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DatasetError("another generation run is writing this dataset", path=out) from None
        yield


def _results(
    tasks: list[tuple], workers: int, backend: str, ray_address: str | None
) -> Iterator[dict[str, Any]]:
    if not tasks:
        return
    if backend == "ray":
        try:
            from ray.util.multiprocessing import Pool as RayPool
        except ImportError:
            raise ConfigError(
                "backend", "ray", "installed Ray: pip install 'tacdex[ray]'"
            ) from None
        pool = RayPool(
            processes=workers, initializer=_init_worker, initargs=(False,), ray_address=ray_address
        )
        try:
            yield from pool.imap_unordered(_run_task, tasks)
        finally:
            pool.terminate()
        return
    yield from run_in_workers(_run_task, tasks, workers, initializer=_init_worker)


def generate_dataset(
    out: str | os.PathLike,
    config: GeneratorConfig,
    *,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    progress: bool | None = None,
    on_shard: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Generate (or finish) the dataset ``config`` describes in the folder ``out``.

    Args:
        out: dataset folder; created if missing, resumed if it holds the same config.
        config: what to generate.
        workers: parallel worker processes (>= 1).
        backend: ``local`` (process pool) or ``ray`` (``ray.util.multiprocessing.Pool``).
        ray_address: Ray cluster address (``None``: the running / a new local Ray). Ray
            workers write their shards straight to ``out``, so on a multi-node cluster
            ``out`` must be on storage every node mounts at the same path.
        progress: tqdm progress bar; ``None`` shows it only on a terminal.
        on_shard: called with each newly finished shard's manifest entry.

    Returns:
        The manifest.
    """
    # here, not only in the pool: the folder lock below would fail first, misleadingly
    check_not_bootstrapping("tacdex.datasets.generate_dataset")
    if not (isinstance(workers, int) and 1 <= workers <= 1024):
        raise ConfigError("workers", workers, "an integer in [1, 1024]")
    if backend not in BACKENDS:
        raise ConfigError("backend", backend, f"one of {list(BACKENDS)}")
    if ray_address is not None and backend != "ray":
        raise ConfigError("ray_address", ray_address, "only with backend 'ray'")
    out = Path(out)
    prepare_folder(out, config)
    with _folder_lock(out):
        for tmp in out.glob(f"*{TMP_MARKER}*"):
            tmp.unlink()
        done: list[dict[str, Any]] = []
        tasks = []
        for index in range(config.n_shards):
            path = out / SHARD_PATTERN.format(index=index)
            entry = _existing_shard(path, config, index)
            if entry is not None:
                done.append(entry)
                continue
            first = config.shard_episodes(index).start
            task_path = str(path.absolute())  # Ray workers may run in another directory
            tasks.append((shard_seeds(config, index), task_path, config.to_dict(), first, index))
        from tqdm import tqdm

        disable = None if progress is None else not progress
        with tqdm(
            total=config.episodes,
            initial=sum(e["n_episodes"] for e in done),
            unit="episode",
            desc="generate",
            disable=disable,
        ) as bar:
            for entry in _results(tasks, workers, backend, ray_address):
                done.append(entry)
                bar.update(entry["n_episodes"])
                if on_shard is not None:
                    on_shard(entry)
        manifest = write_manifest(out, config.to_dict(), done)
    (out / LOCK_FILE).unlink(missing_ok=True)
    return manifest


def is_complete(out: str | os.PathLike) -> bool:
    """True when the folder has a manifest (generation finished)."""
    return (Path(out) / MANIFEST_FILE).is_file()
