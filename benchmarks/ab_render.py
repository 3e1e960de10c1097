"""Interleaved A/B of the renderer between two revisions; prints one JSON object.

On a noisy shared machine a renderer change of a few percent is invisible between separate
runs of ``tacdex bench render``. This script renders the benchmark scene (the fixed box-edge
interaction of :mod:`tacdex.sim.benchmark`, noise on, no pybullet) with each revision's
``tacdex`` package in turn, in fresh processes, ``--rounds`` times, and reports the per-round
times (ms per frame, best of ``--passes`` passes), their medians and the ratio. It also hashes
every frame's outputs (rgb, depth, markers, masks, contact line, slip state, force) of the box
edge, sphere, cylinder and box face scenes on both sensors, so a speed-up can be checked to
leave the frames byte-identical.

Usage (from the repository root):
    python benchmarks/ab_render.py [--base REV] [--new REV] [--rounds N] [--passes P]

``--new`` defaults to the working tree, ``--base`` to ``HEAD``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

_TIME = r"""
import time, cv2
from tacdex.sim.benchmark import BENCH_SCENARIO
from tacdex.sim.config import ImageOptions, gelslim3
from tacdex.sim.sensor_model import GelSlimModel
cv2.setNumThreads(1)
m = GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=0)
poses = BENCH_SCENARIO.poses()
best = float("inf")
for _ in range(PASSES):
    m.reset()
    t = time.perf_counter()
    for X in poses:
        m.render(BENCH_SCENARIO.shape, X, BENCH_SCENARIO.friction)
    best = min(best, time.perf_counter() - t)
print(best / len(poses) * 1e3)
"""

_HASH = r"""
import hashlib, math
import numpy as np
from tacdex.sim.benchmark import BENCH_SCENARIO
from tacdex.sim.config import ImageOptions, gelsight_mini, gelslim3
from tacdex.sim.scripted import ScriptedPress
from tacdex.sim.sensor_model import GelSlimModel
scenes = [
    BENCH_SCENARIO,
    ScriptedPress(object="sphere", size_mm=(12.0,), rpy_rad=(0, 0, 0), press_m=0.8e-3,
                  slide_m=(0.001, 0.0005), twist_rad=0.0, frames=30),
    ScriptedPress(object="cylinder", size_mm=(10.0, 40.0), rpy_rad=(0, 0, 0.3),
                  press_m=0.6e-3, slide_m=(0.0, 0.002), twist_rad=0.05, frames=30),
    ScriptedPress(object="box", size_mm=(20.0, 15.0, 10.0), rpy_rad=(0, 0, 0.2),
                  press_m=0.3e-3, slide_m=(0.0015, 0.0), twist_rad=0.03, frames=30),
]
h = hashlib.sha256()
for cfg in (gelslim3(), gelsight_mini()):
    for sc in scenes:
        m = GelSlimModel(cfg, ImageOptions.noisy(), seed=3)
        for X in sc.poses():
            f = m.render(sc.shape, X, sc.friction)
            for k in ("rgb", "depth_mm", "markers_px", "contact_mask", "stick_mask",
                      "contact_line"):
                h.update(np.ascontiguousarray(getattr(f, k)).tobytes())
            h.update(repr((int(f.slip_state), float(f.normal_force_n))).encode())
print(h.hexdigest())
"""


def _tree(rev: str | None, root: Path, tmp: Path) -> Path:
    """A directory holding revision ``rev``'s ``tacdex`` package (None: the working tree)."""
    if rev is None:
        return root
    out = tmp / rev.replace("/", "_")
    out.mkdir()
    archive = subprocess.run(
        ["git", "archive", rev, "tacdex"], cwd=root, check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive, check=True)
    return out


def _run(code: str, tree: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tree
    )
    if out.returncode != 0:
        raise SystemExit(f"run failed in {tree}:\n{out.stderr[-2000:]}")
    return out.stdout.strip().splitlines()[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="HEAD", help="git revision of the baseline (HEAD)")
    ap.add_argument("--new", default=None, help="git revision to compare (the working tree)")
    ap.add_argument("--rounds", type=int, default=8, help="interleaved rounds (8)")
    ap.add_argument("--passes", type=int, default=12, help="passes per round; best kept (12)")
    args = ap.parse_args()
    if args.rounds < 1 or args.passes < 1:
        ap.error("--rounds and --passes must be >= 1")
    root = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as d:
        trees = {"base": _tree(args.base, root, Path(d)), "new": _tree(args.new, root, Path(d))}
        code = _TIME.replace("PASSES", str(args.passes))
        ms: dict[str, list[float]] = {"base": [], "new": []}
        for _ in range(args.rounds):
            for k, tree in trees.items():
                ms[k].append(round(float(_run(code, tree)), 4))
        digest = {k: _run(_HASH, tree) for k, tree in trees.items()}
    med = {k: statistics.median(v) for k, v in ms.items()}
    out = {
        "base": args.base,
        "new": args.new or "working tree",
        "rounds": args.rounds,
        "ms_per_frame": ms,
        "median_ms": med,
        "ratio_new_over_base": round(med["new"] / med["base"], 4),
        "identical_frames": digest["base"] == digest["new"],
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
