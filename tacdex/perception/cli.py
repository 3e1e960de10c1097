"""``tacdex estimate``, ``tacdex calibrate`` and ``tacdex eval``: the perception commands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from tacdex.errors import ConfigError, InputError


def register(sub: argparse._SubParsersAction) -> None:
    """Add the perception subcommands to the ``tacdex`` parser."""
    p = sub.add_parser(
        "estimate",
        help="contact geometry (and slip over a sequence) from tactile images",
        description="Estimate the contact in IMAGE (or every frame of --sequence) against "
        "the no-contact --reference image.",
    )
    p.add_argument("image", nargs="?", help="PNG/JPEG tactile image")
    p.add_argument("--reference", required=True, help="no-contact reference image (PNG/JPEG)")
    p.add_argument("--sequence", help="folder of images (sorted by name) or a video file")
    p.add_argument(
        "--mm-per-px",
        type=float,
        default=None,
        help="image scale (default 0.106, GelSlim 3.0, or the calibration's)",
    )
    p.add_argument("--calibration", help="CAL.json from `tacdex calibrate --out`: rectify first")
    p.add_argument("--fps", type=float, default=90.0, help="frame rate of --sequence (Hz)")
    p.add_argument("--json", action="store_true", help="print JSON (one line per frame)")
    p.add_argument(
        "--estimator",
        choices=["opencv", "cnn"],
        default="opencv",
        help="estimator family (default opencv, the most accurate on the held-out suite)",
    )
    p.set_defaults(func=cmd_estimate)

    c = sub.add_parser(
        "calibrate",
        help="marker grid, rectifying homography and scale from a no-contact frame",
    )
    c.add_argument("reference", metavar="REF_IMAGE", help="no-contact image of the sensor")
    c.add_argument("--pitch-mm", type=float, required=True, help="marker grid pitch (mm)")
    c.add_argument("--out", help="write the calibration JSON here")
    c.add_argument("--json", action="store_true", help="print the calibration as JSON")
    c.set_defaults(func=cmd_calibrate)

    e = sub.add_parser("eval", help="accuracy of the estimators on a fresh simulated held-out set")
    e.add_argument("--seed", type=int, default=0, help="seed of the held-out set")
    e.add_argument("--n", type=int, default=20, help="number of episodes")
    e.add_argument("--frames", type=int, default=30, help="frames at full press per episode")
    e.add_argument("--report", help="write a PNG report here")
    e.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    e.add_argument(
        "--estimator",
        choices=["opencv", "cnn"],
        default="opencv",
        help="estimator family (default opencv, the most accurate on the held-out suite)",
    )
    e.add_argument(
        "--hard",
        action="store_true",
        help="hardest image randomisation: strong noise, uneven light, blur, JPEG, missing markers",
    )
    e.add_argument(
        "--slip-network",
        choices=["frame", "markers"],
        default="frame",
        help="opencv: the slip network over the frame features (default) or the one that also "
        "reads every contact marker",
    )
    e.set_defaults(func=cmd_eval)


def _scale(args: argparse.Namespace, cal: object | None) -> float:
    if args.mm_per_px is not None:
        return float(args.mm_per_px)
    if cal is not None:
        return float(cal.mm_per_px)  # type: ignore[attr-defined]
    from tacdex.sim.config import gelslim3

    return gelslim3().mm_per_px


def cmd_estimate(args: argparse.Namespace) -> int:
    """Run ``tacdex estimate``."""
    from tacdex.perception.calibration import Calibration
    from tacdex.perception.cnn import load_estimator
    from tacdex.perception.io import iter_sequence, read_image

    if (args.image is None) == (args.sequence is None):
        raise InputError("give either IMAGE or --sequence DIR_OR_VIDEO (exactly one)")
    if args.mm_per_px is not None and not args.mm_per_px > 0:
        raise ConfigError("--mm-per-px", args.mm_per_px, "a scale > 0 (mm per pixel)")
    if not args.fps > 0:
        raise ConfigError("--fps", args.fps, "a frame rate > 0 (Hz)")
    cal = Calibration.load(args.calibration) if args.calibration else None
    ref = read_image(args.reference)
    if cal is not None:
        ref = cal.rectify(ref)
    scale = _scale(args, cal)
    est = load_estimator(args.estimator)
    if args.image is not None:
        img = read_image(args.image)
        if cal is not None:
            img = cal.rectify(img)
        e = est.estimate_images(img, ref, scale)
        out = e.contact.to_json()
        out["markers"] = None if e.markers is None else int(e.markers.found.sum())
        out["mm_per_px"] = scale
        if args.json:
            print(json.dumps(out))
        else:
            _print_human(out)
        return 0
    for i, img in enumerate(iter_sequence(args.sequence)):
        if cal is not None:
            img = cal.rectify(img)
        e = est.estimate_images(img, ref, scale, t_s=i / args.fps)
        s = e.slip
        row = {
            "frame": i,
            "t_s": i / args.fps,
            "contact": e.contact.contact,
            "type": e.contact.type,
            "slip": s.state.name.lower(),
            "slip_confidence": s.confidence,
            "slip_fraction": s.slip_fraction if math.isfinite(s.slip_fraction) else None,
            "flow": {
                "markers": None if e.markers is None else len(e.markers.ref_px),
                "found": None if e.markers is None else int(e.markers.found.sum()),
                "inferred": None if e.markers is None else int(e.markers.inferred.sum()),
                "contact_markers": s.n_contact_markers,
                "mean_px": s.flow_mean_px,
                "max_px": s.flow_max_px,
            },
        }
        if args.json:
            print(json.dumps(row), flush=True)
        else:
            print(f"{i:5d} {row['type']:6s} slip={row['slip']:8s} flow max {s.flow_max_px:6.2f} px")
    return 0


def _print_human(out: dict[str, object]) -> None:
    print(f"contact: {out['contact']}  type: {out['type']}  area: {out['area_mm2']:.2f} mm^2")
    line = out.get("line")
    if isinstance(line, dict):
        print(
            f"line: angle {line['angle_deg']:.2f} deg, offset {line['offset_mm']:.3f} mm, "
            f"length {line['length_mm']:.2f} mm"
        )


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Run ``tacdex calibrate``."""
    from tacdex.perception.calibration import calibrate
    from tacdex.perception.io import read_image

    if not args.pitch_mm > 0:
        raise ConfigError("--pitch-mm", args.pitch_mm, "a marker pitch > 0 (mm)")
    cal = calibrate(read_image(args.reference), args.pitch_mm)
    if args.out:
        cal.save(args.out)
    d = cal.to_json()
    if args.json:
        print(json.dumps(d))
    else:
        print(
            f"{d['markers']} markers on a {d['grid'][0]} x {d['grid'][1]} grid, "
            f"rms residual {d['rms_residual_px']:.3f} px, {d['mm_per_px']:.5f} mm/px"
        )
        if args.out:
            print(f"saved {Path(args.out)}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """Run ``tacdex eval``."""
    from tacdex.perception.evaluation import evaluate

    if args.n < 1:
        raise ConfigError("--n", args.n, "an integer >= 1")
    if args.seed < 0:
        raise ConfigError("--seed", args.seed, "an integer >= 0")
    if args.frames < 2:
        raise ConfigError("--frames", args.frames, "an integer >= 2")
    if args.slip_network != "frame" and args.estimator != "opencv":
        raise ConfigError("--slip-network", args.slip_network, "'frame' with --estimator cnn")
    out = evaluate(
        args.seed,
        args.n,
        args.frames,
        report=args.report,
        estimator=args.estimator,
        hard=args.hard,
        slip_network=args.slip_network,
    )
    if args.json:
        print(json.dumps(out))
    else:
        json.dump(out, sys.stdout, indent=2)
        print()
    return 0
