"""Line-contact helpers: undirected line angles and the ridge of an edge contact."""

from __future__ import annotations

import math

import numpy as np


def wrap_line_angle(angle_rad: float) -> float:
    """Wrap a line direction (defined modulo pi) into [-pi/2, pi/2)."""
    return (angle_rad + math.pi / 2) % math.pi - math.pi / 2


def ridge_offset(
    colour: np.ndarray, t_n: np.ndarray, iterations: int = 3, near_px: float = 3.0
) -> float:
    """Normal coordinate (px) of the ridge of a line contact, from its shading colours.

    The two flanks of an edge contact slope opposite ways, so the sensor's coloured lights
    give them different colour changes (``colour``: N x 3 signed differences of the region
    pixels at normal coordinates ``t_n``). Pixels are split by the nearest of the two flank
    colours, and the ridge is the split point along the normal that agrees best with that
    labelling. This removes the bias of the region centroid when the flanks are unequal
    (a box edge pressed at a roll other than 45 degrees). ``near_px``: half-width (px) of
    the band around the split where the sub-pixel crossing is fitted (1.5 grid cells).
    """
    n = len(t_n)
    if n < 8:
        return 0.0
    order = np.argsort(t_n)
    t = t_n[order]
    c = colour[order].astype(np.float64)
    # prefix sums of the colours along the normal: each side's mean colour in O(1)
    csum = np.cumsum(c, axis=0)
    total = csum[-1]
    t0 = 0.0
    score = np.zeros(n)
    for _ in range(iterations):
        k0 = int(np.searchsorted(t, t0, side="right"))  # side = t > t0 from index k0 on
        if k0 == 0 or k0 == n:
            return 0.0
        cb = csum[k0 - 1] / k0
        ca = (total - csum[k0 - 1]) / (n - k0)
        w = ca - cb
        if not np.any(w):
            return t0
        score = c @ w - 0.5 * (ca @ ca - cb @ cb)  # > 0: looks like the +normal flank
        q = score > 0
        # errors of the split before index k: +flank pixels left of k, -flank right of k
        err = np.zeros(n + 1, np.int64)
        np.cumsum(q, out=err[1:])
        right = np.zeros(n + 1, np.int64)
        np.cumsum(~q[::-1], out=right[1:])
        err += right[::-1]
        k = int(np.argmin(err))
        new = t[0] if k == 0 else (t[-1] if k == n else 0.5 * (t[k - 1] + t[k]))
        done = abs(new - t0) < 0.5
        t0 = float(new)
        if done:
            break
    # sub-pixel: the discriminant changes sign smoothly across the ridge; a straight-line
    # fit near the split gives the crossing between pixel rows
    near = np.abs(t - t0) <= near_px
    if near.sum() >= 6 and np.ptp(t[near]) > 0:
        tn, sn = t[near], score[near]
        # least-squares line sn ~ slope * tn + icpt in closed form
        tm, sm = tn.mean(), sn.mean()
        dt = tn - tm
        slope = float(dt @ (sn - sm)) / float(dt @ dt)
        icpt = sm - slope * tm
        if slope > 0 and abs(-icpt / slope - t0) <= near_px:
            t0 = float(-icpt / slope)
    return t0
