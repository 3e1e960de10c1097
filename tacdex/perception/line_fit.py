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
    # (small arrays: sums as BLAS dot products, slices of the sorted axis instead of masks,
    # ndarray methods instead of numpy functions; each saves microseconds per call)
    order = np.argsort(t_n)
    t = np.asarray(t_n, np.float64)[order]
    c = np.take(colour, order, axis=0).astype(np.float64)  # take: ~3x faster than c[order]
    ones = np.ones(n)
    total = ones @ c
    ramp = np.arange(n + 1)
    plus = np.zeros(n + 1, np.int64)
    t0 = 0.0
    score = np.zeros(n)
    for _ in range(iterations):
        k0 = int(t.searchsorted(t0, side="right"))  # side = t > t0 from index k0 on
        if k0 == 0 or k0 == n:
            return 0.0
        below = ones[:k0] @ c[:k0]
        cb = below / k0
        ca = (total - below) / (n - k0)
        w = ca - cb
        if not w.any():
            return t0
        score = c @ w - 0.5 * (ca @ ca - cb @ cb)  # > 0: looks like the +normal flank
        # errors of the split before index k: the +flank pixels before k plus the -flank
        # pixels from k on, = 2 P(k) - k + (n - P(n)) with P(k) the +flank count before k
        np.cumsum(score > 0, out=plus[1:])
        k = int((2 * plus - ramp).argmin())
        new = t[0] if k == 0 else (t[-1] if k == n else 0.5 * (t[k - 1] + t[k]))
        done = abs(new - t0) < 0.5
        t0 = float(new)
        if done:
            break
    # sub-pixel: the discriminant changes sign smoothly across the ridge; a straight-line
    # fit near the split gives the crossing between pixel rows (t is sorted: the pixels
    # within near_px of the split are one slice)
    lo = int(t.searchsorted(t0 - near_px, side="left"))
    hi = int(t.searchsorted(t0 + near_px, side="right"))
    if hi - lo >= 6 and t[hi - 1] > t[lo]:
        tn, sn = t[lo:hi], score[lo:hi]
        # least-squares line sn ~ slope * tn + icpt in closed form
        tm, sm = float(tn.sum()) / len(tn), float(sn.sum()) / len(sn)
        dt = tn - tm
        slope = float(dt @ (sn - sm)) / float(dt @ dt)
        icpt = sm - slope * tm
        if slope > 0 and abs(-icpt / slope - t0) <= near_px:
            t0 = float(-icpt / slope)
    return t0
