"""Rigid-fit helpers of the rule-based slip tests (DESIGN.md §4, Dong et al. ICRA 2019)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tacdex.perception.contact import ContactEstimate


def fit_rigid_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares 2-D rotation R and translation t with dst ~ src @ R.T + t (Kabsch)."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    h = (src - cs).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, cd - cs @ r.T


def rot(angle: float) -> np.ndarray:
    """2 x 2 rotation matrix by ``angle`` (rad, counter-clockwise)."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def entering_fraction(contact: ContactEstimate, velocity_px: np.ndarray) -> float:
    """Share of the contact core swept anew per frame when the contact moves by
    ``velocity_px`` (du, dv) per frame: speed x the core's width across the motion / area."""
    core = contact.core_small if contact.core_small is not None else contact.mask_small
    ys, xs = np.nonzero(core)
    speed = float(np.hypot(*velocity_px))
    if len(ys) < 3 or speed == 0:
        return 0.0
    s = contact.scale
    area = len(ys) * s * s
    cov = np.cov(np.stack([xs, ys]).astype(np.float64)) * s * s
    normal = np.array([-velocity_px[1], velocity_px[0]]) / speed
    width = 4.0 * math.sqrt(max(float(normal @ cov @ normal), 0.0)) + s
    return speed * width / area


def robust_rigid(
    src: np.ndarray, dst: np.ndarray, cfg: Any
) -> tuple[np.ndarray, np.ndarray, float]:
    """Rigid fit dst ~ src R^T + t to the markers that move together with the most
    displaced ones; returns (following mask, residuals, median fitted shift px)."""
    disp = np.linalg.norm(dst - src, axis=1)
    sel = disp >= np.percentile(disp, 60)
    if sel.sum() < 3:
        sel = np.ones(len(src), bool)
    res = np.zeros(len(src))
    shift = 0.0
    for _ in range(3):
        r, t = fit_rigid_2d(src[sel], dst[sel])
        fitted = src @ r.T + t
        res = np.linalg.norm(fitted - dst, axis=1)
        shift = float(np.median(np.linalg.norm(fitted - src, axis=1)[sel]))
        tau = max(cfg.residual_px, cfg.follow_tolerance * shift)
        new_sel = res <= tau
        if new_sel.sum() < 3 or np.array_equal(new_sel, sel):
            break
        sel = new_sel
    tau = max(cfg.residual_px, cfg.follow_tolerance * shift)
    return res <= tau, res, shift
