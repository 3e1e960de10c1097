"""``tacdex bench``: the project's speed figures, as JSON."""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``bench`` command group."""
    b = sub.add_parser("bench", help="measure speed figures (JSON)")
    bsub = b.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
    bsub.required = True
    r = bsub.add_parser("render", help="sensor render fps vs pybullet's camera")
    r.add_argument("--json", action="store_true", help="print one JSON object (the default)")
    r.add_argument(
        "--sensor",
        choices=["gelslim3", "gelsight_mini"],
        default="gelslim3",
        help="sensor model to render (default gelslim3)",
    )
    r.add_argument("--repeats", type=int, default=3, help="repeats; the best is kept")
    r.set_defaults(func=_render)
    d = bsub.add_parser("dataset", help="dataset generation, processing and loading speed")
    from tacdex.datasets.bench import add_arguments

    add_arguments(d)
    d.set_defaults(func=_dataset)


def _render(args: argparse.Namespace) -> int:
    from tacdex.errors import ConfigError
    from tacdex.sim import sensor_config
    from tacdex.sim.benchmark import bench_render

    if args.repeats < 1:
        raise ConfigError("--repeats", args.repeats, "an integer >= 1")
    print(json.dumps(bench_render(sensor_config(args.sensor), repeats=args.repeats)))
    return 0


def _dataset(args: argparse.Namespace) -> int:
    from tacdex.datasets.bench import bench_dataset

    print(json.dumps(bench_dataset(args)))
    return 0
