"""``tacdex dataset generate | info | verify | process``."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from tacdex.errors import ConfigError, InputError


def _int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    return value


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=1, allow_nan=False, default=str))


def cmd_generate(args: argparse.Namespace) -> int:
    """Generate (or resume) a dataset."""
    from tacdex.datasets.config import GeneratorConfig
    from tacdex.datasets.generate import generate_dataset

    if args.episodes < 1:
        raise ConfigError("--episodes", args.episodes, "an integer >= 1")
    if args.workers < 1:
        raise ConfigError("--workers", args.workers, "an integer >= 1")
    config = GeneratorConfig(
        seed=args.seed,
        episodes=args.episodes,
        episodes_per_shard=args.episodes_per_shard,
        frames_per_episode=args.frames,
        sensor=args.sensor,
        image_scale=args.image_scale,
        image_randomisation=not args.no_randomisation,
        compression=args.compression,
        image_compression=args.image_compression,
        scenarios=args.scenarios,
    )
    new: list[dict] = []
    t0 = time.perf_counter()
    manifest = generate_dataset(
        args.out,
        config,
        workers=args.workers,
        backend=args.backend or ("ray" if args.ray_address else "local"),
        ray_address=args.ray_address,
        progress=False if args.quiet else None,
        on_shard=new.append,
    )
    elapsed = time.perf_counter() - t0
    _print_json(
        {
            "out": str(args.out),
            "shards": manifest["n_shards"],
            "episodes": manifest["n_episodes"],
            "frames": manifest["n_frames"],
            "generated_shards": len(new),
            "skipped_shards": manifest["n_shards"] - len(new),
            "elapsed_s": round(elapsed, 3),
            "frames_per_s": round(sum(e["n_frames"] for e in new) / elapsed, 2) if new else None,
        }
    )
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """Print a dataset summary as JSON."""
    from tacdex.datasets.info import dataset_info

    _print_json(dataset_info(args.dir))
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    """Verify a dataset: exit 1 naming each problem, 0 when sound."""
    from tacdex.datasets.verify import verify_dataset

    problems = verify_dataset(args.dir, checksums=not args.no_checksums)
    if args.json:
        _print_json({"ok": not problems, "problems": [vars(p) for p in problems]})
    elif problems:
        for p in problems:
            print(f"{p.file}: {p.problem}", file=sys.stderr)
        print(f"dataset {args.dir}: {len(problems)} problem(s)", file=sys.stderr)
    else:
        print(f"dataset {args.dir}: ok")
    return 1 if problems else 0


def cmd_process(args: argparse.Namespace) -> int:
    """Run the estimators over a dataset, an image folder or a video."""
    from pathlib import Path

    from tacdex.datasets.estimators import EstimatorFamily
    from tacdex.datasets.process import process_dataset, process_images
    from tacdex.datasets.schema import MANIFEST_FILE
    from tacdex.perception.families import check_slip_network

    check_slip_network(args.estimator, args.slip_network, "--slip-network")
    family = EstimatorFamily(args.estimator, slip_network=args.slip_network)
    source = Path(args.source)
    if not source.exists():
        raise InputError(f"SOURCE not found: {source} (a dataset folder, image folder or video)")
    if source.is_dir() and (source / MANIFEST_FILE).is_file():
        if args.reference is not None:
            raise ConfigError("--reference", args.reference, "only for image folders or videos")
        summary = process_dataset(
            source, args.out, workers=args.workers, estimator=family, report=not args.no_report
        )
    else:
        if args.reference is None:
            raise ConfigError(
                "--reference", None, "a no-contact image (SOURCE is not a dataset folder)"
            )
        summary = process_images(
            source, args.reference, args.out, mm_per_px=args.mm_per_px, estimator=family
        )
    metrics = summary.pop("metrics", None)
    if metrics is not None:
        summary["line_angle_err_deg"] = metrics["line_angle_err_deg"]
        summary["line_offset_err_mm"] = metrics["line_offset_err_mm"]
        summary["contact_accuracy"] = metrics["contact_accuracy"]
        summary["slip_accuracy"] = metrics["slip_accuracy"]
    from tacdex.datasets.report import _json_safe

    _print_json(_json_safe(summary))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``dataset`` (generate, info, verify, process) to the ``tacdex`` parser."""
    from tacdex.datasets.config import SCENARIO_SOURCES
    from tacdex.sim.config import SENSORS

    p = sub.add_parser("dataset", help="generate, inspect, verify and process tactile datasets")
    dsub = p.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND")
    dsub.required = True

    g = dsub.add_parser("generate", help="generate a labelled dataset (resumable)")
    g.add_argument("--out", required=True, help="dataset folder (created, or resumed)")
    g.add_argument("--episodes", type=_int, required=True, help="number of episodes")
    g.add_argument("--workers", type=_int, default=min(4, os.cpu_count() or 1), help="processes")
    g.add_argument("--seed", type=_int, default=0, help="master seed")
    g.add_argument(
        "--backend",
        choices=("local", "ray"),
        default=None,
        help="local process pool (default) or Ray (default when --ray-address is given)",
    )
    g.add_argument("--ray-address", default=None, help="Ray cluster address (implies ray)")
    g.add_argument(
        "--episodes-per-shard",
        type=_int,
        default=4,
        help="episodes per HDF5 shard, the unit of work and of resume (default 4)",
    )
    g.add_argument("--frames", type=_int, default=24, help="frames per episode")
    g.add_argument(
        "--sensor",
        choices=sorted(SENSORS),
        default="gelslim3",
        help="sensor model (default gelslim3)",
    )
    g.add_argument("--image-scale", type=float, default=1.0, help="resolution factor in [0.05, 1]")
    g.add_argument(
        "--no-randomisation", action="store_true", help="clean images (no noise / lighting)"
    )
    g.add_argument(
        "--compression",
        choices=("lzf", "gzip", "none"),
        default="lzf",
        help="compression of the depth, mask and label arrays (default lzf)",
    )
    g.add_argument(
        "--image-compression",
        choices=("lzf", "gzip", "none"),
        default="none",
        help="compression of the camera images (default none)",
    )
    g.add_argument(
        "--scenarios",
        choices=SCENARIO_SOURCES,
        default="scripted",
        help="episode distribution: the generator's own ranges (scripted, default) or tacdex "
        "eval's held-out draw from this dataset's seeds (eval; --frames 36 gives its timing)",
    )
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_generate)

    i = dsub.add_parser("info", help="frames, episodes, label balance and config (JSON)")
    i.add_argument("dir", help="dataset folder")
    i.add_argument("--json", action="store_true", help="(default) print JSON")
    i.set_defaults(func=cmd_info)

    v = dsub.add_parser("verify", help="check shards against the manifest; exit 1 on problems")
    v.add_argument("dir", help="dataset folder")
    v.add_argument("--no-checksums", action="store_true", help="skip sha256 comparison")
    v.add_argument("--json", action="store_true", help="print the problems as JSON")
    v.set_defaults(func=cmd_verify)

    from tacdex.perception.cli import add_slip_network_argument

    r = dsub.add_parser("process", help="run the estimators over a dataset, images or video")
    r.add_argument("source", help="dataset folder, folder of images, or a video file")
    r.add_argument("--out", required=True, help="results file (RESULTS.h5)")
    r.add_argument("--reference", default=None, help="no-contact image (images / video)")
    r.add_argument("--mm-per-px", type=float, default=0.106, help="image scale (images/video)")
    r.add_argument(
        "--workers",
        type=_int,
        default=min(2, os.cpu_count() or 1),
        help="processes, one episode a task (default: 2, or 1 on a one-core machine)",
    )
    r.add_argument(
        "--estimator",
        choices=("opencv", "cnn"),
        default="opencv",
        help="estimator family: opencv (default, the more accurate on the held-out suite) "
        "or cnn (the shipped convnets, batched over each episode)",
    )
    add_slip_network_argument(r)
    r.add_argument("--no-report", action="store_true", help="skip the JSON + PNG report")
    r.add_argument("--json", action="store_true", help="(default) print a JSON summary")
    r.set_defaults(func=cmd_process)


def main(argv: list[str] | None = None) -> int:
    """Run ``dataset`` subcommands standalone (``python -m tacdex.datasets.cli ...``)."""
    from tacdex.cli import standalone_main

    return standalone_main(register, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
