"""Ground truth of a simulated contact: slip state and the contact line in S.

Slip state from the brush model's stick/slip masks (fractions of the contact area) and the
contact's tangent stiffness (see :mod:`tacdex.sim.shear`): ``NONE`` with no contact;
``STICK`` while under 10 % of the contact slips (rim creep that no camera resolves);
``PARTIAL`` (incipient slip) while a stick region of at least 5 % remains and the load still
rises with the motion; ``GROSS`` once the stick region is under 5 %, where the shear force
has reached mu x the normal force (to within the rim's share of the load), or once the
object slides on: the tangent stiffness has fallen under 10 % of its full-stick value,
so further motion no longer raises the load. The second case is a sliding edge or sphere,
whose leading edge keeps sticking to fresh gel as the contact sweeps over it (the load is
saturated there, below mu N).

Contact line from the object's geometry, not from the image: a box's lowest edge or a
cylinder's lowest generator, projected on the gel plane; NaN unless the contact region is
elongated (principal axes ratio >= 3) along it.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.sim.frame import SlipState
from tacdex.sim.shapes import EDGE_A, EDGE_B, Box, Cylinder, Shape

PARTIAL_SLIP_FRACTION = 0.10
GROSS_STICK_FRACTION = 0.05
SLIDING_STIFFNESS_RATIO = 0.10
LINE_ASPECT = 3.0


def slip_state(n_contact: int, n_slip: int, stiffness_ratio: float = math.nan) -> SlipState:
    """Slip state from the number of contact pixels, of slipping ones, and the contact's
    tangent stiffness ratio (NaN: not measured, e.g. no tangential motion)."""
    if n_contact == 0:
        return SlipState.NONE
    slip = n_slip / n_contact
    if 1.0 - slip < GROSS_STICK_FRACTION:
        return SlipState.GROSS
    if slip >= PARTIAL_SLIP_FRACTION:
        if stiffness_ratio < SLIDING_STIFFNESS_RATIO:  # False for NaN
            return SlipState.GROSS
        return SlipState.PARTIAL
    return SlipState.STICK


def wrap_line_angle(angle: float) -> float:
    """Wrap a line direction (rad) to [-pi/2, pi/2)."""
    return (angle + math.pi / 2) % math.pi - math.pi / 2


def _line_through(shape: Shape, X_SO: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """A point (x, y) and a direction (x, y) of the geometric contact line, if any."""
    R, c = X_SO[:3, :3], X_SO[:3, 3]
    if isinstance(shape, Box):
        V = shape.vertices() @ R.T + c
        # The lowest edge: the first with the least max-end height (as min() with a key).
        k = int(np.argmin(np.maximum(V[EDGE_A, 2], V[EDGE_B, 2])))
        a, b = EDGE_A[k], EDGE_B[k]
        d = V[b, :2] - V[a, :2]
        return (V[a, :2], d) if math.hypot(d[0], d[1]) > 1e-9 else None
    if isinstance(shape, Cylinder):
        axis = R[:, 0]
        w = -(np.array([0.0, 0.0, 1.0]) - axis[2] * axis)
        nw = np.linalg.norm(w)
        if nw < 1e-9 or np.linalg.norm(axis[:2]) < 1e-9:
            return None
        p = c + shape.radius_m * w / nw
        return p[:2], axis[:2]
    return None


def contact_line(
    shape: Shape,
    X_SO: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    m_per_px: float,
) -> np.ndarray:
    """True contact line (angle_rad, offset_m, length_m) in S, NaN where not line-like.

    ``rows``, ``cols`` are the image rows and columns of the contact pixels.
    """
    nan = np.full(3, np.nan)
    n = len(rows)
    if n < 3:
        return nan
    line = _line_through(shape, X_SO)
    if line is None:
        return nan
    # Principal variances of the contact region from its second moments (px^2).
    u = cols.astype(np.float64)
    v = rows.astype(np.float64)
    mu, mv = u.mean(), v.mean()
    u -= mu
    v -= mv
    suu, svv, suv = float(u @ u) / n, float(v @ v) / n, float(u @ v) / n
    mid, rad = 0.5 * (suu + svv), math.hypot(0.5 * (suu - svv), suv)
    lo, hi = mid - rad, mid + rad
    if hi <= 0 or (lo > 1e-12 and math.sqrt(hi / lo) < LINE_ASPECT):
        return nan
    p0, d = line
    theta = wrap_line_angle(math.atan2(d[1], d[0]))
    normal = np.array([-math.sin(theta), math.cos(theta)])
    s = u * math.cos(theta) + v * math.sin(theta)
    return np.array([theta, float(normal @ p0), float(s.max() - s.min() + 1.0) * m_per_px])
