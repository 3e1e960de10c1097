"""``tacdex demo``: the main job with sensible defaults.

A scripted press / slide / twist of a box edge against a simulated GelSlim 3.0, run through
the OpenCV estimators (which see only the images), written as a rerun recording (.rrd) and a
PNG contact sheet (RGB with the true and the estimated contact line, depth, marker flow over
the stick/slip masks); prints their paths and a summary of the estimates against the truth.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    d = sub.add_parser(
        "demo",
        help="run the demo: press / slide / twist a box edge on a simulated GelSlim",
        description="Render a scripted box-edge interaction; write an .rrd and a contact sheet.",
    )
    d.add_argument(
        "--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default ./out)"
    )
    d.add_argument("--seed", type=int, default=0, metavar="S", help="seed of all randomness")
    d.add_argument("--frames", type=int, default=60, metavar="N", help="slide/twist frames")
    d.add_argument(
        "--scene",
        choices=["press", "reorient"],
        default="press",
        help="press: scripted box edge on one sensor (default); reorient: the live dual-palm "
        "loop moving a box to another face through a planned primitive chain (slow: minutes)",
    )
    d.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    if args.scene == "reorient":
        return _reorient(args)
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.sim import ImageOptions, ScriptedPress, SlipState, render_scripted
    from tacdex.viz.contact_sheet import contact_sheet
    from tacdex.viz.rerun_log import write_recording

    scenario = ScriptedPress(
        object="box",
        size_mm=(30.0, 30.0, 30.0),
        rpy_rad=(math.pi / 4, 0.0, math.radians(30.0)),
        press_m=0.6e-3,
        slide_m=(0.0015, 0.0015),
        twist_rad=math.radians(6.0),
        friction=0.5,
        frames=args.frames,
        approach_frames=15,
    )
    frames = render_scripted(scenario, options=ImageOptions.noisy(), seed=args.seed)
    estimator = OpenCVEstimator()
    estimates = []
    for f in frames:
        e = estimator.estimate(f)
        line = None if e.contact.line is None else e.contact.line.as_array()
        estimates.append((line, int(e.slip.state)))
    rrd = write_recording(frames, args.out / "demo.rrd", estimates=estimates)
    png = contact_sheet(frames, args.out / "demo_contact_sheet.png", rows=4, estimates=estimates)
    states = np.bincount([f.slip_state for f in frames], minlength=4)
    angle_err, offset_err = [], []
    for f, (line, _) in zip(frames, estimates, strict=True):
        if line is not None and np.all(np.isfinite(f.contact_line)):
            d = (line[0] - f.contact_line[0] + np.pi / 2) % np.pi - np.pi / 2
            angle_err.append(abs(np.degrees(d)))
            offset_err.append(abs(line[1] - f.contact_line[1]) * 1e3)
    slip_acc = np.mean([f.slip_state == s for f, (_, s) in zip(frames, estimates, strict=True)])
    summary = {
        "rrd": str(rrd),
        "contact_sheet": str(png),
        "frames": len(frames),
        "slip_states": {SlipState(i).name.lower(): int(n) for i, n in enumerate(states)},
        "max_normal_force_n": round(max(f.normal_force_n for f in frames), 3),
        "estimates": {
            "line_angle_err_deg_median": _median(angle_err),
            "line_offset_err_mm_median": _median(offset_err),
            "slip_accuracy": round(float(slip_acc), 3),
        },
    }
    print(json.dumps(summary, indent=2))
    return 0


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 4) if values else None


def _reorient(args: argparse.Namespace) -> int:
    """The live loop: plan a reorientation of the box and execute it on tactile feedback."""
    from tacdex.control.chain import run_chain

    args.out.mkdir(parents=True, exist_ok=True)
    rrd = args.out / "demo_reorient.rrd"
    result = run_chain("0,0,0,-z", "0.05,0,0,+x", feedback="tactile", seed=args.seed, rrd=str(rrd))
    result["rrd"] = str(rrd)
    print(json.dumps(result, indent=2, default=str))
    return 0
