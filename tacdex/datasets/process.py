"""Offline processing: run the estimators over recorded frames and store the estimates.

Two sources:

- a tacdex dataset folder: every episode is one task (estimators may keep state within an
  episode), run by a process pool; the results file holds the frame index (shard, row,
  episode, frame in episode, time) beside the estimates, and a report (JSON + PNG)
  compares them with the ground truth;
- a folder of images or a video plus a no-contact reference image (real sensors, no
  ground truth): estimates only, in frame order.

The results file (HDF5, written under a temporary name and renamed) has groups ``index``
and ``estimates`` (fields of :data:`tacdex.datasets.estimators.ESTIMATE_FIELDS`) and JSON
attributes describing the source.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from tacdex.datasets.estimators import (
    CONTACT_TYPES,
    EstimatorFamily,
    FrameEstimator,
    empty_estimates,
    store_estimate,
)
from tacdex.datasets.manifest import load_manifest
from tacdex.datasets.schema import RESULTS_FORMAT, SCHEMA_VERSION
from tacdex.datasets.shard import ShardReader, fsync_path, temp_path
from tacdex.errors import ConfigError, DatasetError, InputError
from tacdex.workers import check_not_bootstrapping, run_in_workers

EstimatorFactory = Callable[[], FrameEstimator]

_worker: dict[str, Any] = {}


def _init_worker(factory: EstimatorFactory, single_thread: bool = True) -> None:
    """Build the worker's estimator; pool workers use one OpenCV thread each."""
    if single_thread:
        import cv2

        cv2.setNumThreads(1)
    _worker["estimator"] = factory()
    _worker["readers"] = {}


def _episode_task(task: tuple[int, str, int, int, int]) -> tuple[int, dict[str, np.ndarray]]:
    """Estimate every frame of one episode: (task id, shard path, episode, start, length)."""
    task_id, path, episode, start, length = task
    readers: dict[str, ShardReader] = _worker["readers"]
    reader = readers.get(path) or readers.setdefault(path, ShardReader(path))
    frames, eps = reader.file["frames"], reader.file["episodes"]
    rows = slice(start, start + length)
    rgb = frames["rgb"][rows]
    markers = frames["markers_px"][rows]
    rgb_ref = eps["rgb_ref"][episode]
    markers_ref = eps["markers_ref_px"][episode]
    mm_per_px = float(reader.attrs["mm_per_px"])
    estimator: FrameEstimator = _worker["estimator"]
    out = empty_estimates(length)
    batched = getattr(estimator, "estimate_episode", None)
    if batched is not None:
        t_s = frames["t_s"][rows]
        rows_out = batched(rgb, rgb_ref, mm_per_px, markers, markers_ref, t_s)
    else:
        estimator.reset()
        rows_out = [
            estimator(rgb[i], rgb_ref, mm_per_px, markers[i], markers_ref) for i in range(length)
        ]
    for i, row in enumerate(rows_out):
        store_estimate(out, i, row)
    return task_id, out


def _run_tasks(
    tasks: list[tuple], factory: EstimatorFactory, workers: int
) -> Iterable[tuple[int, dict]]:
    if workers == 1:
        _init_worker(factory, single_thread=False)
        try:
            yield from map(_episode_task, tasks)
        finally:
            for reader in _worker.pop("readers", {}).values():
                reader.close()
        return
    yield from run_in_workers(
        _episode_task, tasks, workers, initializer=_init_worker, initargs=(factory,)
    )


def _slip_network_attr(factory: object) -> dict[str, str]:
    """``{"slip_network": name}`` for a perception family that has one (the OpenCV path's
    network, as run), else nothing."""
    network = getattr(factory, "slip_network_used", None)
    return {"slip_network": str(network)} if network else {}


def _check_out(out: Path) -> None:
    if out.is_dir():
        raise DatasetError("--out is a folder; give a results file name (RESULTS.h5)", path=out)
    if out.exists():
        try:
            with h5py.File(out, "r") as f:
                fmt = f.attrs.get("format")
        except OSError:
            fmt = None
        if fmt != RESULTS_FORMAT:
            raise DatasetError(
                "exists and is not a tacdex results file; refusing to overwrite", path=out
            )


def _write_results(
    out: Path, index: dict[str, np.ndarray], estimates: dict[str, np.ndarray], attrs: dict
) -> None:
    tmp = temp_path(out)
    try:
        with h5py.File(tmp, "w") as f:
            for group, arrays in (("index", index), ("estimates", estimates)):
                grp = f.create_group(group)
                for key, value in arrays.items():
                    grp.create_dataset(key, data=value, track_times=False)
            base = {"format": RESULTS_FORMAT, "schema_version": SCHEMA_VERSION}
            for key, value in {**base, **attrs}.items():
                f.attrs[key] = value if isinstance(value, int | float) else json.dumps(value)
        fsync_path(tmp)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def process_dataset(
    folder: str | os.PathLike,
    out: str | os.PathLike,
    *,
    workers: int = 2,
    estimator: EstimatorFactory | None = None,
    report: bool = True,
) -> dict[str, Any]:
    """Estimate every frame of a dataset and write ``out`` (plus a report when asked).

    Args:
        folder: dataset folder (with a manifest).
        out: results file (HDF5).
        workers: worker processes (1 runs in this process).
        estimator: picklable factory of the :class:`FrameEstimator` each worker runs
            (default: ``EstimatorFamily("opencv")``).
        report: also write ``<out stem>.report.json`` and ``.report.png`` comparing the
            estimates with the dataset's ground truth.

    Returns:
        A summary: frames, elapsed seconds, frames per second (overall, and steady-state
        after the first result, i.e. without the worker start-up), the output paths and,
        with ``report``, the report's metrics.
    """
    # here, not only in the pool: with one worker there is none, and the run would go on
    check_not_bootstrapping("tacdex.datasets.process_dataset")
    if not (isinstance(workers, int) and 1 <= workers <= 256):
        raise ConfigError("workers", workers, "an integer in [1, 256]")
    estimator = estimator or EstimatorFamily("opencv")
    root, out = Path(folder), Path(out)
    manifest = load_manifest(root)
    _check_out(out)
    tasks, offsets, truth_parts = [], [], []
    n_total = 0
    for s, entry in enumerate(manifest["shards"]):
        path = root / entry["file"]
        if not path.is_file():
            raise DatasetError("shard listed in the manifest is missing", path=path)
        with ShardReader(path) as reader:
            starts, lengths = reader.episodes("start"), reader.episodes("length")
            part = {
                "shard": np.full(reader.n_frames, s, np.int32),
                "row": np.arange(reader.n_frames, dtype=np.int64),
                **{k: reader.frames(k) for k in ("episode", "frame_in_episode", "t_s")},
                "slip_state": reader.frames("slip_state"),
                "contact_line": reader.frames("contact_line"),
            }
            for key in ("object_kind", "friction", "noise_std", "press_m"):
                part[key] = np.repeat(reader.episodes(key), lengths, axis=0)
            truth_parts.append(part)
        for e, (start, length) in enumerate(zip(starts, lengths, strict=True)):
            tasks.append((len(tasks), str(path), e, int(start), int(length)))
            offsets.append(n_total + int(start))
        n_total += int(lengths.sum())
    table = (
        {k: np.concatenate([p[k] for p in truth_parts]) for k in truth_parts[0]}
        if truth_parts
        else {}
    )
    estimates = empty_estimates(n_total)
    name = getattr(estimator, "name", getattr(estimator, "__name__", "estimator"))
    t0 = time.perf_counter()
    t_first, n_first = None, 0
    for task_id, part in _run_tasks(tasks, estimator, workers):
        start = offsets[task_id]
        n = len(next(iter(part.values())))
        for key, value in part.items():
            estimates[key][start : start + n] = value
        if t_first is None:
            t_first, n_first = time.perf_counter() - t0, n
    elapsed = time.perf_counter() - t0
    steady = elapsed - (t_first or 0.0)
    index = (
        {k: table[k] for k in ("shard", "row", "episode", "frame_in_episode", "t_s")}
        if table
        else {}
    )
    attrs = {
        "source": str(root.resolve()),
        "source_kind": "dataset",
        "estimator": str(name),
        **_slip_network_attr(estimator),
        "shards": [e["file"] for e in manifest["shards"]],
        "contact_types": list(CONTACT_TYPES),
        "has_ground_truth": 1,
        "n_frames": n_total,
    }
    _write_results(out, index, estimates, attrs)
    summary: dict[str, Any] = {
        "frames": n_total,
        "workers": workers,
        "elapsed_s": elapsed,
        "frames_per_s": n_total / elapsed if elapsed > 0 else float("inf"),
        "first_result_s": t_first,
        "steady_frames_per_s": (n_total - n_first) / steady if steady > 0 else None,
        "results": str(out),
    }
    if report and n_total:
        from tacdex.datasets.report import evaluate, write_report

        metrics = evaluate(estimates, table)
        summary["report"] = write_report(out, metrics, estimates, table)
        summary["metrics"] = metrics
    return summary


def process_images(
    source: str | os.PathLike,
    reference: str | os.PathLike,
    out: str | os.PathLike,
    *,
    mm_per_px: float,
    estimator: EstimatorFactory | None = None,
) -> dict[str, Any]:
    """Estimate every frame of an image folder or a video against a reference image.

    Frames are processed in order as one sequence (no ground truth, no report).

    Args:
        source: folder of images (sorted by name) or a video file.
        reference: a no-contact image of the same sensor.
        out: results file (HDF5).
        mm_per_px: image scale (mm per pixel) of the sensor.
        estimator: factory of the :class:`FrameEstimator` to run (default: the OpenCV
            family).
    """
    from tacdex.perception.io import iter_sequence, list_image_files, read_image

    if not (isinstance(mm_per_px, int | float) and np.isfinite(mm_per_px) and mm_per_px > 0):
        raise ConfigError("mm_per_px", mm_per_px, "a finite number > 0")
    estimator = estimator or EstimatorFamily("opencv")
    source, out = Path(source), Path(out)
    _check_out(out)
    rgb_ref = read_image(reference)
    # a reference kept in the folder of frames is not one of them
    names = [f.name for f in list_image_files(source, reference)] if source.is_dir() else []
    est = estimator()
    est.reset()
    rows: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    for rgb in iter_sequence(source, exclude=reference):
        if rgb.shape != rgb_ref.shape:
            raise InputError(
                f"frame {len(rows)} has shape {rgb.shape}, the reference {rgb_ref.shape}"
            )
        rows.append(dict(est(rgb, rgb_ref, float(mm_per_px))))
    elapsed = time.perf_counter() - t0
    estimates = empty_estimates(len(rows))
    for i, row in enumerate(rows):
        store_estimate(estimates, i, row)
    attrs = {
        "source": str(source.resolve()),
        "source_kind": "images" if source.is_dir() else "video",
        "reference": str(Path(reference).resolve()),
        "files": names,
        "estimator": str(getattr(est, "name", type(est).__name__)),
        **_slip_network_attr(estimator),
        "contact_types": list(CONTACT_TYPES),
        "has_ground_truth": 0,
        "mm_per_px": float(mm_per_px),
        "n_frames": len(rows),
    }
    _write_results(out, {"frame": np.arange(len(rows), dtype=np.int64)}, estimates, attrs)
    return {
        "frames": len(rows),
        "elapsed_s": elapsed,
        "frames_per_s": len(rows) / elapsed if elapsed > 0 else float("inf"),
        "results": str(out),
    }
