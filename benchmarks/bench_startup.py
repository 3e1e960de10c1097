"""Start-up of the estimator commands: cold ``tacdex estimate`` calls; prints one JSON object.

A user runs ``tacdex estimate IMAGE --reference REF --json`` once per image, and every
``dataset process`` worker builds its estimator afresh, so the time to import and build an
estimator family is paid again and again. This script renders one box-edge frame and its
reference to PNG files, then times ``--calls`` cold calls of the CLI on them (fresh
processes, alternating the variants) and, in fresh interpreters, building each family
(``load_estimator``) and whether that imported torch. Variants: ``opencv``; ``cnn``, the
CNN family with its ONNX graphs in the cache (:mod:`tacdex.perception.cnn.onnx_cache`; a
private cache folder, filled by one call before the timed ones); ``cnn_uncached``, the
cache turned off (``TACDEX_CACHE_DIR=""``: both models exported at every start, as before
the cache). Wall-clock seconds, medians.

Usage: python benchmarks/bench_startup.py [--calls 5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_BUILD = r"""
import sys, time
t = time.perf_counter()
from tacdex.perception import load_estimator
load_estimator(FAMILY)
print(time.perf_counter() - t, "torch" in sys.modules)
"""


def _cold_cli(args: list[str], env: dict[str, str]) -> float:
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "tacdex.cli", *args], capture_output=True, check=True, env=env
    )
    return time.perf_counter() - t


def _build(family: str, env: dict[str, str]) -> tuple[float, bool]:
    code = _BUILD.replace("FAMILY", repr(family))
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env
    )
    seconds, torch = run.stdout.split()
    return float(seconds), torch == "True"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5, help="cold calls per family")
    args = ap.parse_args(argv)
    from tacdex.perception.io import write_image
    from tacdex.sim import ScriptedPress, render_scripted

    frame = render_scripted(ScriptedPress(rpy_rad=(math.pi / 4, 0.0, 0.4), frames=1))[0]
    out: dict[str, object] = {"calls": args.calls}
    with tempfile.TemporaryDirectory(prefix="tacdex-startup-") as tmp:
        img, ref = Path(tmp) / "img.png", Path(tmp) / "ref.png"
        write_image(img, frame.rgb)
        write_image(ref, frame.rgb_ref)
        cached = {**os.environ, "TACDEX_CACHE_DIR": str(Path(tmp) / "cache")}
        variants = {
            "opencv": ("opencv", cached),
            "cnn": ("cnn", cached),
            "cnn_uncached": ("cnn", {**os.environ, "TACDEX_CACHE_DIR": ""}),
        }
        cli = ["estimate", str(img), "--reference", str(ref), "--json"]
        _cold_cli([*cli, "--estimator", "cnn"], cached)  # fills the private cache
        times: dict[str, list[float]] = {v: [] for v in variants}
        builds: dict[str, list[float]] = {v: [] for v in variants}
        imports_torch: dict[str, bool] = {}
        for _ in range(args.calls):
            for name, (family, env) in variants.items():
                times[name].append(_cold_cli([*cli, "--estimator", family], env))
                seconds, torch = _build(family, env)
                builds[name].append(seconds)
                imports_torch[name] = torch
        for name in variants:
            out[name] = {
                "estimate_cli_s_median": statistics.median(times[name]),
                "build_s_median": statistics.median(builds[name]),
                "imports_torch": imports_torch[name],
            }
    med = {name: out[name]["estimate_cli_s_median"] for name in variants}  # type: ignore[index]
    out["ratio_cli_opencv_over_cnn"] = med["opencv"] / med["cnn"]
    out["ratio_cli_cnn_over_cnn_uncached"] = med["cnn"] / med["cnn_uncached"]
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
