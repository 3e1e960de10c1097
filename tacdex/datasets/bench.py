"""``tacdex bench dataset``: generation, processing and loader throughput on this machine.

:func:`bench_dataset` generates the same dataset with 1 and with 2 workers (and checks the
two are byte-identical), processes it with the OpenCV and with the CNN estimators
(``processing``, ``processing_cnn``) with 1 and 2 workers, and
reads it through a torch DataLoader with 0 and 2 workers. It returns one JSON-serialisable
dict of absolute figures and ratios against the single-worker baselines of the same run.

``host.cpu_scaling_2_vs_1_before`` / ``_after`` is the speed-up this host gave two
processes over one on a pure-CPU loop just before and just after the runs
(:func:`tacdex.workers.cpu_scaling`; 2 on idle, dedicated cores). On a shared virtual
machine it drifts within seconds (1.23 and 1.53 around one run on the development host, 1.93
and 1.89 around the next): where the two differ, or fall well under 2, the 2-worker speed-ups
of that run say more about the host than about the code.

Rates are given overall (wall time of the whole call, worker start-up included: about a
second to spawn and import per pool) and steady-state (``steady_*``: after each worker's
first result, which is what a long run sees); the loader is timed on its second pass.
``processing_cnn.onnx_cache`` says whether the CNN workers started from cached ONNX graphs
(``warm``; :mod:`tacdex.perception.cnn.onnx_cache`), exported them (``cold``: the first
run on a machine) or ran with the cache off.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

DEFAULTS: dict[str, Any] = {
    "episodes": 24,
    "frames": 24,
    "episodes_per_shard": 2,
    "sensor": "gelslim3",
    "image_scale": 1.0,
    "seed": 0,
    "loader_keys": "rgb,rgb_ref,markers_px,slip_state,contact_line",
    "batch_size": 32,
}


def _opt(args: argparse.Namespace | None, name: str) -> Any:
    value = getattr(args, name, None) if args is not None else None
    return DEFAULTS[name] if value is None else value


def _time_loader(root: Path, keys: tuple[str, ...], workers: int, batch: int) -> dict[str, float]:
    import torch.utils.data

    from tacdex.datasets.loader import TactileDataset

    ds = TactileDataset(root, keys=keys)
    loader = torch.utils.data.DataLoader(
        ds,
        batch_size=batch,
        num_workers=workers,
        persistent_workers=workers > 0,
        shuffle=True,
        generator=torch.Generator().manual_seed(0),
    )
    # collate in this process with one thread, as each DataLoader worker does (OpenMP
    # threads fighting over 2 cores make torch.stack ~10x slower)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        times = []
        for _ in range(2):  # the second pass runs with the workers already started
            t0 = time.perf_counter()
            n = 0
            for batch_data in loader:
                n += int(next(iter(batch_data.values())).shape[0])
            times.append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(threads)
    return {
        "samples": n,
        "first_pass_s": times[0],
        "elapsed_s": times[1],
        "samples_per_s": n / times[1],
    }


def _cpu_costs(config: Any, root: Path, keys: tuple[str, ...]) -> dict[str, float]:
    """CPU time (one thread, this process) per frame of each stage.

    On a shared machine wall-clock speed-ups depend on the other load; these costs do
    not, and ``2000 / ms`` is the throughput two otherwise idle cores could reach.
    """
    import cv2
    import torch

    from tacdex.datasets.estimators import PerceptionEstimator
    from tacdex.datasets.generate import generate_shard, shard_seeds
    from tacdex.datasets.loader import TactileDataset
    from tacdex.datasets.shard import ShardReader

    threads = cv2.getNumThreads(), torch.get_num_threads()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory(prefix="tacdex-bench-cpu-") as tmp:
            t0 = time.process_time()
            entry = generate_shard(shard_seeds(config, 0), Path(tmp) / "s.h5", config)
            gen_ms = (time.process_time() - t0) * 1e3 / entry["n_frames"]
        estimator = PerceptionEstimator()
        with ShardReader(root / "shard-00000.h5") as reader:
            arrays = reader.episode_arrays(0)
            mm = float(arrays["mm_per_px"])
            estimator.reset()
            t0 = time.process_time()
            for rgb in arrays["rgb"]:
                estimator(rgb, arrays["rgb_ref"], mm)
            est_ms = (time.process_time() - t0) * 1e3 / len(arrays["rgb"])
        ds = TactileDataset(root, keys=keys)
        n = min(len(ds), 256)
        t0 = time.process_time()
        for i in range(n):
            ds[i]
        load_ms = (time.process_time() - t0) * 1e3 / n
    finally:
        cv2.setNumThreads(threads[0])
        torch.set_num_threads(threads[1])
    return {
        "generation_ms_per_frame": gen_ms,
        "processing_ms_per_frame": est_ms,
        "loader_getitem_ms_per_sample": load_ms,
        "generation_2core_fps_bound": 2000 / gen_ms,
        "processing_2core_fps_bound": 2000 / est_ms,
        "loader_getitem_2core_sps_bound": 2000 / load_ms,
    }


def bench_dataset(args: argparse.Namespace | None = None) -> dict[str, Any]:
    """Measure generation, processing and loading; returns the figures as a dict.

    ``args`` may carry ``episodes``, ``frames``, ``episodes_per_shard``, ``sensor``,
    ``image_scale``, ``seed``, ``loader_keys`` (comma-separated) and ``batch_size``;
    missing ones take :data:`DEFAULTS`.
    """
    from tacdex.datasets.config import GeneratorConfig
    from tacdex.datasets.estimators import EstimatorFamily
    from tacdex.datasets.generate import generate_dataset
    from tacdex.datasets.process import process_dataset
    from tacdex.workers import cpu_scaling

    config = GeneratorConfig(
        seed=int(_opt(args, "seed")),
        episodes=int(_opt(args, "episodes")),
        episodes_per_shard=int(_opt(args, "episodes_per_shard")),
        frames_per_episode=int(_opt(args, "frames")),
        sensor=str(_opt(args, "sensor")),
        image_scale=float(_opt(args, "image_scale")),
    )
    keys = tuple(k for k in str(_opt(args, "loader_keys")).split(",") if k)
    batch = int(_opt(args, "batch_size"))
    out: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count()},
        "config": config.to_dict(),
        "image": list(config.sensor_config().shape),
    }
    # what two processes get from this host (2 on idle, dedicated cores), around the runs
    host = {"cpu_scaling_2_vs_1_before": cpu_scaling(2)}
    with tempfile.TemporaryDirectory(prefix="tacdex-bench-") as tmp:
        gen: dict[str, Any] = {}
        manifests = {}
        for workers in (1, 2):
            root = Path(tmp) / f"w{workers}"
            done: list[tuple[float, int]] = []
            t0 = time.perf_counter()
            manifests[workers] = generate_dataset(
                root,
                config,
                workers=workers,
                progress=False,
                on_shard=lambda e, done=done: done.append((time.perf_counter(), e["n_frames"])),
            )
            elapsed = time.perf_counter() - t0
            frames = manifests[workers]["n_frames"]
            gen[f"workers_{workers}"] = {
                "elapsed_s": elapsed,
                "frames_per_s": frames / elapsed,
                "first_shard_s": done[0][0] - t0,
                # after each worker's first shard: throughput without the start-up
                "steady_frames_per_s": (
                    sum(n for _, n in done[workers:]) / (done[-1][0] - done[workers - 1][0])
                    if len(done) > workers
                    else None
                ),
            }
        gen["speedup_2_vs_1"] = gen["workers_2"]["frames_per_s"] / gen["workers_1"]["frames_per_s"]
        steady = [gen[f"workers_{w}"]["steady_frames_per_s"] for w in (1, 2)]
        gen["steady_speedup_2_vs_1"] = steady[1] / steady[0] if all(steady) else None
        gen["identical_bytes"] = [s["sha256"] for s in manifests[1]["shards"]] == [
            s["sha256"] for s in manifests[2]["shards"]
        ]
        gen["frames"] = manifests[1]["n_frames"]
        out["generation"] = gen
        root = Path(tmp) / "w1"
        for family, key in (("opencv", "processing"), ("cnn", "processing_cnn")):
            proc: dict[str, Any] = {"estimator": family}
            if family == "cnn":  # whether its workers start from cached ONNX graphs
                proc["onnx_cache"] = _onnx_cache_state()
            for workers in (1, 2):
                summary = process_dataset(
                    root,
                    Path(tmp) / f"results-{family}{workers}.h5",
                    workers=workers,
                    estimator=EstimatorFamily(family),
                    report=False,
                )
                proc[f"workers_{workers}"] = {
                    k: summary[k]
                    for k in ("elapsed_s", "frames_per_s", "first_result_s", "steady_frames_per_s")
                }
            proc["speedup_2_vs_1"] = (
                proc["workers_2"]["frames_per_s"] / proc["workers_1"]["frames_per_s"]
            )
            steady = [proc[f"workers_{w}"]["steady_frames_per_s"] for w in (1, 2)]
            proc["steady_speedup_2_vs_1"] = steady[1] / steady[0] if all(steady) else None
            out[key] = proc
        load: dict[str, Any] = {"keys": list(keys), "batch_size": batch}
        for workers in (0, 2):
            load[f"num_workers_{workers}"] = _time_loader(root, keys, workers, batch)
        load["speedup_2_vs_0"] = (
            load["num_workers_2"]["samples_per_s"] / load["num_workers_0"]["samples_per_s"]
        )
        out["loader"] = load
        out["cpu"] = _cpu_costs(config, root, keys)
    host["cpu_scaling_2_vs_1_after"] = cpu_scaling(2)
    out["host"] = host
    out["goals"] = {
        "generation_speedup_2_vs_1_ge_1.7": gen["speedup_2_vs_1"] >= 1.7,
        "generation_steady_speedup_2_vs_1_ge_1.7": (gen["steady_speedup_2_vs_1"] or 0.0) >= 1.7,
        "generation_identical_bytes": gen["identical_bytes"],
        "processing_ge_1000_fps": (out["processing"]["workers_2"]["steady_frames_per_s"] or 0.0)
        >= 1000,
        "cnn_processing_ge_2000_fps": (
            out["processing_cnn"]["workers_2"]["steady_frames_per_s"] or 0.0
        )
        >= 2000,
        "loader_ge_1000_sps": load["num_workers_2"]["samples_per_s"] >= 1000,
        "loader_in_process_ge_1000_sps": load["num_workers_0"]["samples_per_s"] >= 1000,
    }
    return out


def _onnx_cache_state() -> str:
    """``warm`` when both shipped CNN graphs are in the ONNX cache, ``off`` when the cache
    is turned off, else ``cold`` (the first worker exports and caches them)."""
    from tacdex.perception.cnn import onnx_cache
    from tacdex.perception.cnn.estimator import SHIPPED

    if onnx_cache.cache_dir() is None:
        return "off"
    warm = all(onnx_cache.read(path, kind) is not None for kind, path in SHIPPED.items())
    return "warm" if warm else "cold"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``tacdex bench dataset`` / ``benchmarks/bench_dataset.py``."""
    d = DEFAULTS
    parser.add_argument(
        "--episodes", type=int, default=None, help=f"episodes generated (default {d['episodes']})"
    )
    parser.add_argument(
        "--frames", type=int, default=None, help=f"frames per episode (default {d['frames']})"
    )
    parser.add_argument(
        "--episodes-per-shard",
        type=int,
        default=None,
        help=f"episodes per HDF5 shard (default {d['episodes_per_shard']})",
    )
    parser.add_argument("--sensor", default=None, help=f"sensor preset (default {d['sensor']})")
    parser.add_argument(
        "--image-scale",
        type=float,
        default=None,
        help=f"image size relative to the sensor's (default {d['image_scale']})",
    )
    parser.add_argument("--seed", type=int, default=None, help=f"seed (default {d['seed']})")
    parser.add_argument(
        "--loader-keys",
        default=None,
        help=f"comma-separated keys the loader reads (default {d['loader_keys']})",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help=f"loader batch size (default {d['batch_size']})",
    )
    parser.add_argument("--json", action="store_true", help="(default) print one JSON object")
