"""Interleaved A/B of the live tactile loop between two revisions; prints one JSON object.

The loop's rate moves by tens of percent over a day on this shared machine, so a change of a
few percent shows only against the old code run alternately with it. This script runs one
tactile execution (``tacdex.control.trials.run_one``, the run of ``bench_loop.py``) with each
revision's ``tacdex`` package in turn, in fresh processes, ``--rounds`` times, and reports the
control ticks per second of each round, their medians and the ratio. It also compares the
two revisions' results (the ``tacdex run --json`` fields without the timings, and the final
pose estimate) on every primitive for seeds 0 and 1, so a speed-up can be checked to leave
the loop's behaviour unchanged.

Usage (from the repository root):
    python benchmarks/ab_loop.py [--base REV] [--new REV] [--primitive P] [--rounds N]

``--new`` defaults to the working tree, ``--base`` to ``HEAD``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from ab_render import _run, _tree

_PRELUDE = r"""
from tacdex.cli import quiet_import_pybullet
quiet_import_pybullet()
from threadpoolctl import threadpool_limits
threadpool_limits(limits=1, user_api="blas")
from tacdex.control.trials import run_one
"""

_TIME = (
    _PRELUDE
    + r"""
r = run_one("PRIMITIVE", "tactile", 0)
print(r.loop_hz)
"""
)

_RESULTS = (
    _PRELUDE
    + r"""
import hashlib, json
h = hashlib.sha256()
for p in ("grasp", "pull", "pivot", "push"):
    for seed in (0, 1):
        r = run_one(p, "tactile", seed)
        j = r.as_json()
        for k in ("loop_hz", "frame_hz", "real_time_factor", "wall_s", "time_fraction"):
            j.pop(k, None)
        j["estimate"] = None if r.estimate is None else r.estimate.round(12).tolist()
        h.update(json.dumps(j, sort_keys=True, default=str).encode())
print(h.hexdigest())
"""
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD", help="git revision of the baseline (HEAD)")
    ap.add_argument("--new", default=None, help="git revision to compare (the working tree)")
    ap.add_argument("--primitive", default="grasp", choices=["grasp", "pull", "pivot", "push"])
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (3)")
    ap.add_argument("--no-check", action="store_true", help="skip the comparison of the results")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be >= 1")
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as d:
        trees = {"base": _tree(args.base, root, Path(d)), "new": _tree(args.new, root, Path(d))}
        code = _TIME.replace("PRIMITIVE", args.primitive)
        hz: dict[str, list[float]] = {"base": [], "new": []}
        for _ in range(args.rounds):
            for k, tree in trees.items():
                hz[k].append(round(float(_run(code, tree)), 2))
        digest = None if args.no_check else {k: _run(_RESULTS, t) for k, t in trees.items()}
    med = {k: statistics.median(v) for k, v in hz.items()}
    out = {
        "base": args.base,
        "new": args.new or "working tree",
        "primitive": args.primitive,
        "rounds": args.rounds,
        "loop_hz": hz,
        "median_loop_hz": med,
        "ratio_new_over_base": round(med["new"] / med["base"], 4),
        "identical_results": None if digest is None else digest["base"] == digest["new"],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
