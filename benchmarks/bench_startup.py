"""Start-up of the estimator commands: cold ``tacdex estimate`` calls; prints one JSON object.

A user runs ``tacdex estimate IMAGE --reference REF --json`` once per image, and every
``dataset process`` worker builds its estimator afresh, so the time to import and build an
estimator family is paid again and again. This script renders one box-edge frame and its
reference to PNG files, then times ``--calls`` cold calls of the CLI on them (fresh
processes, alternating the families) and, in fresh interpreters, building each family
(``load_estimator``) and whether that imported torch. Wall-clock seconds, medians.

Usage: python benchmarks/bench_startup.py [--calls 5]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_BUILD = r"""
import sys, time
t = time.perf_counter()
from tacdex.perception.estimator import load_estimator
load_estimator(FAMILY)
print(time.perf_counter() - t, "torch" in sys.modules)
"""


def _cold_cli(args: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "tacdex.cli", *args], capture_output=True, check=True)
    return time.perf_counter() - t


def _build(family: str) -> tuple[float, bool]:
    code = _BUILD.replace("FAMILY", repr(family))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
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
        times: dict[str, list[float]] = {"opencv": [], "cnn": []}
        builds: dict[str, list[float]] = {"opencv": [], "cnn": []}
        imports_torch: dict[str, bool] = {}
        for _ in range(args.calls):
            for family in times:
                cli = ["estimate", str(img), "--reference", str(ref), "--json"]
                times[family].append(_cold_cli([*cli, "--estimator", family]))
                seconds, torch = _build(family)
                builds[family].append(seconds)
                imports_torch[family] = torch
        for family in times:
            out[family] = {
                "estimate_cli_s_median": statistics.median(times[family]),
                "build_s_median": statistics.median(builds[family]),
                "imports_torch": imports_torch[family],
            }
    out["ratio_cli_opencv_over_cnn"] = (
        out["opencv"]["estimate_cli_s_median"] / out["cnn"]["estimate_cli_s_median"]  # type: ignore[index]
    )
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
