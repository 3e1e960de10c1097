"""Synthetic images and simulator frames for the perception tests."""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np

from tacdex.sim import Box, GelSlimModel, ImageOptions, Sphere, gelslim3
from tacdex.sim.transforms import pose, rpy_matrix

H, W = 320, 427
PITCH_PX = 15.1


def grid_points(shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """A regular marker grid (u, v) px, shifted by ``shift``."""
    us = np.arange(PITCH_PX / 2, W, PITCH_PX)
    vs = np.arange(PITCH_PX / 2, H, PITCH_PX)
    uu, vv = np.meshgrid(us, vs)
    return np.stack([uu.ravel(), vv.ravel()], 1) + np.asarray(shift)


def draw_markers(points: np.ndarray, background: float = 115.0, radius: float = 3.0) -> np.ndarray:
    """Grey RGB image with anti-aliased dark dots at sub-pixel ``points``."""
    shift = 4
    layer = np.zeros((H, W), np.uint8)
    for u, v in points:
        if -5 < u < W + 5 and -5 < v < H + 5:
            centre = (round(u * 16), round(v * 16))
            cv2.circle(layer, centre, int(radius * 16), 255, -1, cv2.LINE_AA, shift)
    g = background * (1 - 0.85 * layer / 255.0)
    return np.repeat(np.clip(g + 0.5, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2)


def box_edge_frame(
    yaw: float = 0.5,
    offset_m: tuple[float, float] = (0.001, 0.002),
    press_m: float = 0.5e-3,
    roll: float = math.pi / 4,
    options: ImageOptions | None = None,
    seed: int = 0,
    markers: bool = True,
):
    """A simulated frame of a box edge pressed into the gel (line contact)."""
    shape = Box((0.03, 0.02, 0.02))
    config = gelslim3() if markers else gelslim3().with_(marker_darkness=0.0)
    model = GelSlimModel(config, options or ImageOptions(), seed=seed)
    r = rpy_matrix(roll, 0.0, yaw)
    x = pose(r, (offset_m[0], offset_m[1], shape.lowest_offset(r) - press_m))
    return model.render(shape, x, 0.5)


def sphere_frame(radius_m: float = 0.006, press_m: float = 0.4e-3, seed: int = 0):
    """A simulated frame of a sphere pressed into the gel (point-like contact)."""
    shape = Sphere(radius_m)
    model = GelSlimModel(gelslim3(), ImageOptions(), seed=seed)
    x = pose(None, (0.0, 0.0, radius_m - press_m))
    return model.render(shape, x, 0.5)


def box_face_frame(press_m: float = 0.3e-3):
    """A simulated frame of a small box face pressed flat (patch contact)."""
    shape = Box((0.012, 0.01, 0.01))
    model = GelSlimModel(gelslim3(), ImageOptions(), seed=0)
    x = pose(None, (0.0, 0.0, 0.005 - press_m))
    return model.render(shape, x, 0.5)


def run_cli(argv: list[str], capsys) -> tuple[int, str]:
    """Run a perception subcommand in-process: its exit code and what it printed."""
    from tacdex.perception import cli

    parser = argparse.ArgumentParser(prog="tacdex")
    sub = parser.add_subparsers(dest="command")
    cli.register(sub)
    args = parser.parse_args(argv)
    code = args.func(args)
    return code, capsys.readouterr().out
