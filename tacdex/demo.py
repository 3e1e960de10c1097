"""``tacdex demo``: the main job with sensible defaults.

Default (``--scene reorient``): the live dual-palm loop, headless. The planner finds the
primitive chain that moves a box lying on one face to another face and pose; each primitive
runs closed on the simulated GelSlims' images (tactile feedback: estimators, object belief,
contact-state QPs, object-state correction). Writes ``DIR/demo.rrd`` (3D scene with palms,
box and table; both tactile images with marker flow; estimated vs true contact lines;
controller signals; a blueprint) and prints a JSON summary with the paths.

``--scene press``: a scripted press / slide / twist of a box edge against one simulated
GelSlim 3.0, run through the OpenCV estimators, written as ``DIR/demo.rrd`` and a PNG contact
sheet; prints their paths and a summary of the estimates against the truth.

``--viewer`` opens the recording in the rerun viewer where a display exists, ``--serve``
serves it in the rerun web viewer.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from tacdex.errors import ConfigError

#: The default reorientation task: the box lying on its -z face at the origin goes to its
#: +x face 5 cm along x (the planner picks the primitive chain).
DEMO_START = "0,0,0,-z"
DEMO_GOAL = "0.05,0,0,+x"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` command."""
    d = sub.add_parser(
        "demo",
        help="run the demo: the live dual-palm tactile loop reorienting a box (headless)",
        description="The live loop on the default reorientation task: a planned primitive chain "
        "moves a box to another face and pose with tactile feedback; writes an .rrd and prints "
        "a summary. --scene press: the scripted press / slide / twist of a box edge on one "
        "GelSlim (an .rrd and a PNG contact sheet).",
    )
    d.add_argument(
        "--out", type=Path, default=Path("out"), metavar="DIR", help="output folder (default ./out)"
    )
    d.add_argument("--seed", type=int, default=0, metavar="S", help="seed of all randomness")
    d.add_argument(
        "--frames",
        type=int,
        default=None,
        metavar="N",
        help="press: slide/twist frames (default 60); reorient: stop the live loop after N "
        "sensor frames (a short preview; default: run the whole chain)",
    )
    d.add_argument(
        "--scene",
        choices=["reorient", "press"],
        default="reorient",
        help="reorient (default): the live dual-palm loop moving a box to another face "
        "through a planned primitive chain; press: scripted box edge on one sensor",
    )
    d.add_argument("--start", default=DEMO_START, metavar="X,Y,YAW_DEG,FACE", help="reorient start")
    d.add_argument("--goal", default=DEMO_GOAL, metavar="X,Y,YAW_DEG,FACE", help="reorient goal")
    d.add_argument(
        "--viewer", action="store_true", help="open the recording in the rerun viewer (a display)"
    )
    d.add_argument(
        "--serve", action="store_true", help="serve the recording in the rerun web viewer"
    )
    d.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    if args.frames is not None and args.frames < 1:
        raise ConfigError("frames", args.frames, "an integer >= 1")
    if args.scene == "reorient":
        summary = _reorient(args)
    else:
        summary = _press(args)
    print(json.dumps(summary, indent=2, default=str))
    _show(Path(summary["rrd"]), args.viewer, args.serve)
    return 0


def _press(args: argparse.Namespace) -> dict[str, object]:
    """The scripted press / slide / twist of a box edge on one GelSlim."""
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
        frames=60 if args.frames is None else args.frames,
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
    return summary


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 4) if values else None


def _reorient(args: argparse.Namespace) -> dict[str, object]:
    """The live loop: plan a reorientation of the box and execute it on tactile feedback."""
    from tacdex.cli import quiet_import_pybullet
    from tacdex.control.chain import run_chain

    quiet_import_pybullet()
    args.out.mkdir(parents=True, exist_ok=True)
    rrd = args.out / "demo.rrd"
    t0 = time.perf_counter()
    result = run_chain(
        args.start, args.goal, "tactile", args.seed, str(rrd), max_frames=args.frames
    )
    steps = result["steps"]
    return {
        "rrd": str(rrd),
        "task": {"start": args.start, "goal": args.goal, "feedback": "tactile"},
        "primitives": [s["primitive"] for s in steps],
        "complete": bool(result["complete"]),
        "success": bool(result["success"]),
        "pos_err_mm": result["pos_err_mm"],
        "rot_err_deg": result["rot_err_deg"],
        "pose_est_err_mm": [s["pose_est_err_mm"] for s in steps],
        "pose_est_err_deg": [s["pose_est_err_deg"] for s in steps],
        "slip_events": sum(int(s["slip_events"]) for s in steps),
        "sensor_frames": sum(int(s["frames"]) for s in steps),
        "loop_hz": result["loop_hz"],
        "wall_s": round(time.perf_counter() - t0, 2),
        "plan": result["plan"],
        "steps": steps,
    }


def _show(rrd: Path, viewer: bool, serve: bool) -> None:
    """Open ``rrd`` in the native viewer (where a display exists) and / or serve it on the web."""
    import os
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "rerun"]
    if viewer:
        display = sys.platform in ("darwin", "win32") or bool(
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        )
        if display:
            subprocess.Popen([*cmd, str(rrd)], start_new_session=True)
            print(f"viewer: opened {rrd}", file=sys.stderr)
        else:
            print(f"viewer: no display here; open the file with `rerun {rrd}`", file=sys.stderr)
    if serve:
        print(f"serving {rrd} in the rerun web viewer (Ctrl-C stops)", file=sys.stderr)
        try:
            subprocess.call([*cmd, "--serve-web", str(rrd)])
        except KeyboardInterrupt:
            pass
