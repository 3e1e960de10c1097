"""``tacdex estimate``, ``tacdex calibrate``, ``tacdex calibrate-indentation`` and ``tacdex eval``:
the perception commands."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from tacdex.errors import ConfigError, InputError

if TYPE_CHECKING:
    import numpy as np

    from tacdex.perception.estimator import Estimate, Estimator


def register(sub: argparse._SubParsersAction) -> None:
    """Add the perception subcommands to the ``tacdex`` parser."""
    p = sub.add_parser(
        "estimate",
        help="contact geometry (and slip over a sequence) from tactile images",
        description="Estimate the contact in IMAGE (or every frame of --sequence, or of a "
        "live --camera) against the no-contact --reference image.",
    )
    p.add_argument("image", nargs="?", help="PNG/JPEG tactile image")
    p.add_argument(
        "--reference",
        help="no-contact reference image (PNG/JPEG); with --camera it may be left out: the "
        "median of the first --reference-frames frames (gel untouched) is used",
    )
    p.add_argument(
        "--sequence",
        help="folder of images (sorted by name; the --reference file, if it is there, is not "
        "a frame) or a video file",
    )
    p.add_argument(
        "--camera", type=int, metavar="INDEX", help="live sensor camera (OpenCV device index)"
    )
    p.add_argument(
        "--reference-frames",
        type=int,
        default=10,
        help="--camera without --reference: frames averaged into the reference (default 10)",
    )
    p.add_argument(
        "--max-frames", type=int, default=None, help="stop after this many frames (stream)"
    )
    _add_scale_arguments(p)
    p.add_argument("--fps", type=float, default=90.0, help="frame rate of --sequence (Hz)")
    p.add_argument("--json", action="store_true", help="print JSON (one line per frame)")
    p.add_argument(
        "--estimator",
        choices=["opencv", "cnn"],
        default="opencv",
        help="estimator family (default opencv, the most accurate on the held-out suite)",
    )
    add_slip_network_argument(p)
    p.add_argument(
        "--indentation",
        metavar="MODEL.npz",
        help="also reconstruct the indentation map of IMAGE with this photometric model "
        "(from `tacdex calibrate-indentation --out`)",
    )
    p.add_argument(
        "--depth-out",
        metavar="DEPTH.npy",
        help="with --indentation: write the map there (H x W float32, mm)",
    )
    p.set_defaults(func=cmd_estimate)

    g = sub.add_parser(
        "calibrate-indentation",
        help="photometric indentation model of a real sensor from ball presses",
        description="Fit the colour-to-slope map of a GelSight-family sensor from images of a "
        "ball of known diameter pressed into its gel (one press per image, clear of the "
        "border), against the no-contact --reference image.",
    )
    g.add_argument("images", nargs="+", metavar="BALL_IMAGE", help="PNG/JPEG ball presses")
    g.add_argument("--reference", required=True, help="no-contact reference image (PNG/JPEG)")
    g.add_argument("--ball-diameter-mm", type=float, required=True, help="ball diameter (mm)")
    _add_scale_arguments(g)
    g.add_argument("--out", required=True, metavar="MODEL.npz", help="write the model here")
    g.add_argument("--json", action="store_true", help="print the fit as one JSON object")
    g.set_defaults(func=cmd_calibrate_indentation)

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
    add_slip_network_argument(e)
    e.set_defaults(func=cmd_eval)


def add_slip_network_argument(p: argparse.ArgumentParser) -> None:
    """``--slip-network`` (the OpenCV path's slip network; default: its default)."""
    p.add_argument(
        "--slip-network",
        choices=["frame", "markers"],
        default=None,
        help="opencv: the slip network that also reads every contact marker (markers, the "
        "default) or the one over the frame features only (frame)",
    )


def _add_scale_arguments(p: argparse.ArgumentParser) -> None:
    """``--mm-per-px`` and ``--calibration``, shared by the commands that read real images."""
    p.add_argument(
        "--mm-per-px",
        type=float,
        default=None,
        help="image scale (default 0.106, GelSlim 3.0, or the calibration's)",
    )
    p.add_argument("--calibration", help="CAL.json from `tacdex calibrate --out`: rectify first")


def _mm_per_px_arg(args: argparse.Namespace) -> float | None:
    """``--mm-per-px`` (None when not given), refused unless > 0."""
    if args.mm_per_px is not None and not args.mm_per_px > 0:
        raise ConfigError("--mm-per-px", args.mm_per_px, "a scale > 0 (mm per pixel)")
    return args.mm_per_px


def _reference_and_scale(args: argparse.Namespace) -> tuple[object | None, np.ndarray, float]:
    """The calibration (or None), the rectified reference image and the image scale."""
    from tacdex.perception.calibration import Calibration, image_scale
    from tacdex.perception.io import read_image

    mm_per_px = _mm_per_px_arg(args)
    cal = Calibration.load(args.calibration) if args.calibration else None
    ref = read_image(args.reference)
    if cal is not None:
        ref = cal.rectify(ref)
    return cal, ref, image_scale(mm_per_px, cal)


def _indentation_json(
    args: argparse.Namespace, img: np.ndarray, ref: np.ndarray, scale: float
) -> dict[str, object]:
    """``--indentation``: the map's summary (and ``--depth-out``, written via a temporary
    name)."""
    import numpy as np

    from tacdex.perception.indentation import GradientModel, IndentationEstimator

    depth = IndentationEstimator(GradientModel.load(args.indentation)).estimate(img, ref, scale)
    if args.depth_out:
        out = Path(args.depth_out)
        tmp = out.with_name(out.name + ".tmp.npy")
        np.save(tmp, depth)
        tmp.replace(out)
    return {
        "max_mm": round(float(depth.max()), 4),
        "volume_mm3": round(float(depth.sum(dtype=np.float64)) * scale * scale, 4),
        "depth_out": args.depth_out,
    }


def cmd_estimate(args: argparse.Namespace) -> int:
    """Run ``tacdex estimate``."""
    from tacdex.perception import load_estimator
    from tacdex.perception.families import check_slip_network
    from tacdex.perception.io import read_image

    sources = [args.image is not None, args.sequence is not None, args.camera is not None]
    if sum(sources) != 1:
        raise InputError(
            "give either IMAGE, --sequence DIR_OR_VIDEO or --camera INDEX (exactly one)"
        )
    if args.reference is None and args.camera is None:
        raise InputError("--reference REF_IMAGE is required (with --camera it may be left out)")
    if not args.fps > 0:
        raise ConfigError("--fps", args.fps, "a frame rate > 0 (Hz)")
    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError("--max-frames", args.max_frames, "an integer >= 1")
    if args.indentation and args.image is None:
        raise InputError("--indentation reconstructs one IMAGE, not a --sequence")
    if args.depth_out and not args.indentation:
        raise InputError("--depth-out needs --indentation MODEL.npz")
    if args.depth_out and not args.depth_out.endswith(".npy"):
        raise ConfigError("--depth-out", args.depth_out, "a .npy file name")
    check_slip_network(args.estimator, args.slip_network, "--slip-network")
    est = load_estimator(args.estimator, args.slip_network)
    if args.image is None:
        return _estimate_stream(args, est)
    cal, ref, scale = _reference_and_scale(args)
    img = read_image(args.image)
    if cal is not None:
        img = cal.rectify(img)
    e = est.estimate_images(img, ref, scale)
    out = e.contact.to_json()
    out["markers"] = None if e.markers is None else int(e.markers.found.sum())
    out["mm_per_px"] = scale
    if args.indentation:
        out["indentation"] = _indentation_json(args, img, ref, scale)
    if args.json:
        print(json.dumps(out))
    else:
        _print_human(out)
    return 0


def _estimate_stream(args: argparse.Namespace, est: Estimator) -> int:
    """``tacdex estimate --sequence`` / ``--camera``: one line per frame, read through the
    real-sensor interface (:class:`tacdex.sensor.CameraGelSlim`)."""
    from tacdex.sensor import CameraConfig, CameraGelSlim

    config = CameraConfig(
        args.sequence if args.camera is None else args.camera,
        reference=args.reference,
        reference_frames=args.reference_frames,
        calibration=args.calibration,
        mm_per_px=_mm_per_px_arg(args),
        fps=args.fps,
    )
    with CameraGelSlim(config) as sensor:
        try:
            for i, frame in enumerate(sensor):
                _print_frame(args, i, frame.t_s, est.estimate(frame))
                if args.max_frames is not None and i + 1 >= args.max_frames:
                    break  # without reading (waiting for) one more frame
        except KeyboardInterrupt:  # a live camera runs until stopped
            pass
    return 0


def _print_frame(args: argparse.Namespace, i: int, t_s: float, e: Estimate) -> None:
    """One ``--sequence`` JSON line (or a human one) of frame ``i``'s estimate."""
    s = e.slip
    row = {
        "frame": i,
        "t_s": t_s,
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


def cmd_calibrate_indentation(args: argparse.Namespace) -> int:
    """Run ``tacdex calibrate-indentation``."""
    from tacdex.perception.ball_press import find_ball_press
    from tacdex.perception.indentation import fit_gradient_model
    from tacdex.perception.io import read_image

    d = args.ball_diameter_mm
    if not (math.isfinite(d) and d > 0):
        raise ConfigError("--ball-diameter-mm", d, "a ball diameter > 0 (mm)")
    if not args.out.endswith(".npz"):
        raise ConfigError("--out", args.out, "a .npz file name")
    cal, ref, scale = _reference_and_scale(args)
    presses = []
    for path in args.images:
        img = read_image(path)
        if cal is not None:
            img = cal.rectify(img)
        try:
            presses.append(find_ball_press(img, ref, scale, d))
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
    model = fit_gradient_model(presses)
    model.save(args.out)
    out = {
        "presses": [{"image": p, **b.to_json()} for p, b in zip(args.images, presses, strict=True)],
        "ball_diameter_mm": d,
        "mm_per_px": scale,
        "rms_slope_error": round(model.rms_slope_error, 5),
        "out": args.out,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for p in out["presses"]:
            print(f"{p['image']}: contact radius {p['radius_mm']:.3f} mm at {p['centre_px']} px")
        print(f"rms slope error {out['rms_slope_error']:.4f}; saved {args.out}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """Run ``tacdex eval``."""
    from tacdex.perception.evaluation import evaluate
    from tacdex.perception.families import check_slip_network

    if args.n < 1:
        raise ConfigError("--n", args.n, "an integer >= 1")
    if args.seed < 0:
        raise ConfigError("--seed", args.seed, "an integer >= 0")
    if args.frames < 2:
        raise ConfigError("--frames", args.frames, "an integer >= 2")
    check_slip_network(args.estimator, args.slip_network, "--slip-network")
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
