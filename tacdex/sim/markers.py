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
    """Bilinear samples of an H x W (x C) field at sub-pixel points (u, v): M (x C).

    Points are clamped to the field; on its last row / column the sample is that edge's
    value (the interpolation cell is the one just inside).
    """
    H, W = field.shape[:2]
    u = np.clip(pts_px[:, 0], 0, W - 1)
    v = np.clip(pts_px[:, 1], 0, H - 1)
    u0 = np.minimum(np.floor(u).astype(np.int64), max(W - 2, 0))
    v0 = np.minimum(np.floor(v).astype(np.int64), max(H - 2, 0))
    return _bilinear(field, u0, v0, u - u0, v - v0)


def _bilinear(
    field: np.ndarray, u0: np.ndarray, v0: np.ndarray, fu: np.ndarray, fv: np.ndarray
) -> np.ndarray:
    """Bilinear interpolation of ``field`` in the cells (u0, v0) at fractions (fu, fv)."""
    H, W = field.shape[:2]
    u1 = u0 + 1 if W > 1 else u0
    v1 = v0 + 1 if H > 1 else v0
    if field.ndim == 3:
        fu, fv = fu[:, None], fv[:, None]
    f00 = field[v0, u0]
    f01 = field[v0, u1]
    f10 = field[v1, u0]
    f11 = field[v1, u1]
    return (f00 * (1 - fu) + f01 * fu) * (1 - fv) + (f10 * (1 - fu) + f11 * fu) * fv


class FieldSampler:
    """Bilinear samples of ROI fields at fixed points (the rest markers), set up once.

    Args:
        pts_px: M x 2 sample points (u, v) in image pixels.

    :meth:`sample` gives the same numbers as :func:`sample_field` at the points that lie
    in the ROI, with the points' cells and fractions computed once.
    """

    def __init__(self, pts_px: np.ndarray) -> None:
        pts = np.asarray(pts_px, dtype=np.float32)
        self.u = pts[:, 0]
        self.v = pts[:, 1]
        self.u0 = np.floor(self.u).astype(np.int64)
        self.v0 = np.floor(self.v).astype(np.int64)
        self.fu = self.u.astype(np.float64) - self.u0
        self.fv = self.v.astype(np.float64) - self.v0

    def sample(self, field: np.ndarray, roi: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray]:
        """``(inside, values)``: which points lie in ``roi`` and the field (h x w x C) there."""
        rs, cs = roi
        inside = (self.u >= cs.start) & (self.u <= cs.stop - 1)
        inside &= self.v >= rs.start
        inside &= self.v <= rs.stop - 1
        h, w = field.shape[:2]
        u0 = self.u0[inside] - cs.start
        v0 = self.v0[inside] - rs.start
        fu = self.fu[inside]
        fv = self.fv[inside]
        # A point on the ROI's last column / row: interpolate in the cell just inside.
        if w > 1 and u0.max(initial=0) > w - 2:
            edge = u0 > w - 2
            u0, fu = np.where(edge, w - 2, u0), np.where(edge, 1.0, fu)
        if h > 1 and v0.max(initial=0) > h - 2:
            edge = v0 > h - 2
            v0, fv = np.where(edge, h - 2, v0), np.where(edge, 1.0, fv)
        if field.ndim == 3:
            fu, fv = fu[:, None], fv[:, None]
        flat = field.reshape(h * w, -1) if field.ndim == 3 else field.reshape(-1)
        at = v0 * w + u0
        f00 = flat[at]
        f01 = flat[at + 1]
        at += w
        f10 = flat[at]
        f11 = flat[at + 1]
        gu = 1 - fu
        return inside, (f00 * gu + f01 * fu) * (1 - fv) + (f10 * gu + f11 * fu) * fv


def pixel_grid(shape: tuple[int, int]) -> np.ndarray:
    """H x W x 2 float32 image of each pixel's own (u, v) coordinates (px)."""
    H, W = shape
    grid = np.empty((H, W, 2), np.float32)
    grid[..., 0] = np.arange(W, dtype=np.float32)[None, :]
    grid[..., 1] = np.arange(H, dtype=np.float32)[:, None]
    return grid
