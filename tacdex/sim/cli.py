"""``tacdex sim render``: scripted press / slide / twist of an object against the sensor."""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from tacdex.argtypes import floats


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``sim`` command group."""
    sim = sub.add_parser("sim", help="simulate a GelSlim sensor")
    ssub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    ssub.required = True
    r = ssub.add_parser(
        "render",
        help="render a scripted press / slide / twist to an .npz (and .rrd)",
        description=(
            "Press an object into the simulated sensor, then slide and twist it at constant "
            "press; save every frame (rgb, depth, markers, ground truth) to an .npz."
        ),
    )
    r.add_argument(
        "--object",
        required=True,
        choices=["box", "cylinder", "sphere"],
        help="object pressed into the gel",
    )
    r.add_argument(
        "--size-mm",
        required=True,
        type=floats((1, 2, 3), "--size-mm"),
        metavar="DIMS",
        help="box x,y,z; cylinder diameter,length; sphere diameter (mm)",
    )
    r.add_argument(
        "--rpy-deg",
        type=floats(3, "--rpy-deg"),
        default=(45.0, 0.0, 0.0),
        metavar="R,P,Y",
        help="object orientation in the sensor frame, pybullet Euler convention (deg; "
        "default 45,0,0: a box edge along x)",
    )
    r.add_argument(
        "--offset-mm",
        type=floats(2, "--offset-mm"),
        default=(0.0, 0.0),
        metavar="X,Y",
        help="lateral position of the object centre (mm)",
    )
    r.add_argument(
        "--press-mm",
        required=True,
        type=float,
        metavar="D",
        help="how far the object goes past the undeformed gel surface (mm)",
    )
    r.add_argument(
        "--slide-mm",
        type=floats(2, "--slide-mm"),
        default=(0.0, 0.0),
        metavar="DX,DY",
        help="tangential slide over the frames (mm)",
    )
    r.add_argument(
        "--twist-deg",
        type=float,
        default=0.0,
        metavar="A",
        help="twist about the sensor normal over the frames (deg)",
    )
    r.add_argument("--friction", type=float, default=0.5, metavar="MU", help="object-gel friction")
    r.add_argument(
        "--frames", type=int, default=30, metavar="N", help="number of frames (default 30)"
    )
    r.add_argument("--noise", action="store_true", help="sensor noise, vignetting, uneven light")
    r.add_argument("--seed", type=int, default=0, metavar="S", help="seed of all randomness")
    r.add_argument(
        "--sensor",
        choices=["gelslim3", "gelsight_mini"],
        default="gelslim3",
        help="sensor model (default gelslim3: 427 x 320 px at 0.106 mm/px)",
    )
    r.add_argument(
        "--out", required=True, type=Path, metavar="FILE.npz", help="frames file to write"
    )
    r.add_argument("--rrd", type=Path, metavar="FILE.rrd", help="also log the sequence to rerun")
    r.add_argument(
        "--png-dir",
        type=Path,
        metavar="DIR",
        help="also write the images as a real sensor's would be: DIR/reference.png (the "
        "no-contact frame) and DIR/frames/000000.png, ... (a new or empty folder), ready for "
        "tacdex estimate IMAGE / --sequence DIR/frames --reference DIR/reference.png",
    )
    r.set_defaults(func=_render)


def _write_pngs(folder: Path, frames: list) -> dict[str, str]:
    """The reference and every frame's RGB image as PNG files under ``folder`` (checked to
    be new or empty before the rendering)."""
    from tacdex.perception.io import write_image

    images = folder / "frames"
    images.mkdir(parents=True, exist_ok=True)
    write_image(folder / "reference.png", frames[0].rgb_ref)
    for i, f in enumerate(frames):
        write_image(images / f"{i:06d}.png", f.rgb)
    return {"reference_png": str(folder / "reference.png"), "frames_png": str(images)}


def _render(args: argparse.Namespace) -> int:
    import numpy as np

    from tacdex.errors import ConfigError
    from tacdex.sim import ImageOptions, ScriptedPress, render_scripted, sensor_config, stack_frames

    if args.out.suffix != ".npz":
        raise ConfigError("--out", str(args.out), "a path ending in .npz")
    png = args.png_dir
    if png is not None and png.exists() and (not png.is_dir() or any(png.iterdir())):
        raise ConfigError("--png-dir", str(png), "a new or empty folder")  # before rendering
    scenario = ScriptedPress(
        object=args.object,
        size_mm=tuple(args.size_mm),
        rpy_rad=tuple(math.radians(v) for v in args.rpy_deg),
        offset_m=tuple(v * 1e-3 for v in args.offset_mm),
        press_m=args.press_mm * 1e-3,
        slide_m=tuple(v * 1e-3 for v in args.slide_mm),
        twist_rad=math.radians(args.twist_deg),
        friction=args.friction,
        frames=args.frames,
    )
    options = ImageOptions.noisy() if args.noise else ImageOptions()
    frames = render_scripted(scenario, sensor_config(args.sensor), options, seed=args.seed)
    data = stack_frames(frames)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.stem}.tmp-{os.getpid()}.npz")
    np.savez_compressed(tmp, **data)
    os.replace(tmp, args.out)
    out = {"npz": str(args.out), "frames": len(frames), "mm_per_px": float(frames[0].mm_per_px)}
    if png is not None:
        out.update(_write_pngs(png, frames))
    if args.rrd is not None:
        from tacdex.viz.rerun_log import write_recording

        out["rrd"] = str(write_recording(frames, args.rrd))
    print(json.dumps(out))
    return 0
