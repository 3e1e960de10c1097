"""Marker grid on the gel: rest positions, the drawn marker layer and its displacement.

Markers are dark dots printed on the gel surface. They ride on the surface, so a marker's
image position is its rest position plus the surface displacement field there. The image of
the displaced markers is the rest marker layer warped by that field (an inverse map, exact
to first order in the field's gradient).
"""

from __future__ import annotations

import cv2
import numpy as np

from tacdex.sim.config import SensorConfig


def marker_grid_px(
    config: SensorConfig, jitter_px: float = 0.0, rng: np.random.Generator | None = None
) -> np.ndarray:
    """Rest marker centres (M x 2 float32, (u, v) pixels), row-major over the grid.

    With ``config.marker_grid`` = (rows, cols) the markers are spread evenly with a half-pitch
    margin; otherwise a grid of ``marker_pitch_mm`` centred on the image.
    """
    H, W = config.shape
    if config.marker_grid is not None:
        rows, cols = config.marker_grid
        us = (np.arange(cols) + 0.5) * (W / cols) - 0.5
        vs = (np.arange(rows) + 0.5) * (H / rows) - 0.5
    else:
        pitch = config.marker_pitch_mm / config.mm_per_px
        nu = int(np.floor((W - pitch) / pitch)) + 1
        nv = int(np.floor((H - pitch) / pitch)) + 1
        us = (W - 1) / 2 + (np.arange(nu) - (nu - 1) / 2) * pitch
        vs = (H - 1) / 2 + (np.arange(nv) - (nv - 1) / 2) * pitch
    uu, vv = np.meshgrid(us, vs)
    pts = np.stack([uu.ravel(), vv.ravel()], 1)
    if jitter_px > 0:
        if rng is None:
            raise ValueError("marker jitter needs an explicit numpy Generator")
        pts = pts + rng.normal(0.0, jitter_px, pts.shape)
    return pts.astype(np.float32)


def marker_layer(shape: tuple[int, int], centres_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Anti-aliased marker coverage in [0, 1] (H x W float32) with dots at ``centres_px``."""
    shift = 4
    img = np.zeros(shape, dtype=np.uint8)
    scale = 1 << shift
    r = max(1, round(radius_px * scale))
    for u, v in centres_px:
        cv2.circle(
            img, (round(float(u) * scale), round(float(v) * scale)), r, 255, -1, cv2.LINE_AA, shift
        )
    return img.astype(np.float32) / 255.0


def sample_field(field: np.ndarray, pts_px: np.ndarray) -> np.ndarray:
    """Bilinear samples of an H x W (x C) field at sub-pixel points (u, v): M (x C)."""
    H, W = field.shape[:2]
    u = np.clip(pts_px[:, 0], 0, W - 1.000001)
    v = np.clip(pts_px[:, 1], 0, H - 1.000001)
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    fu = u - u0
    fv = v - v0
    if field.ndim == 3:
        fu, fv = fu[:, None], fv[:, None]
    f00 = field[v0, u0]
    f01 = field[v0, u0 + 1]
    f10 = field[v0 + 1, u0]
    f11 = field[v0 + 1, u0 + 1]
    return (f00 * (1 - fu) + f01 * fu) * (1 - fv) + (f10 * (1 - fu) + f11 * fu) * fv


def warp_layer(
    layer: np.ndarray, dx_px: np.ndarray, dy_px: np.ndarray, roi: tuple[slice, slice]
) -> np.ndarray:
    """The marker layer inside ``roi`` after the surface moved by (dx_px, dy_px) (ROI, px).

    Inverse warp: output(x) = layer(x - d(x)), with linear interpolation.
    """
    rs, cs = roi
    map_x = np.arange(cs.start, cs.stop, dtype=np.float32)[None, :] - dx_px
    map_y = np.arange(rs.start, rs.stop, dtype=np.float32)[:, None] - dy_px
    return cv2.remap(layer, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
