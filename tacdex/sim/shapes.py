"""Rigid object shapes that touch the gel, with vectorised vertical ray casts.

Every shape is convex and centred on its body origin. ``lowest_surface_z`` casts vertical
rays (along +z of the sensor frame S) through gel points (x, y) and returns the z of the
object's lower surface there: the indentation of the undeformed gel plane z = 0 is
``max(0, -z)``. All lengths are in metres; poses are 4 x 4 homogeneous transforms X_SO
(object O in sensor S).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from numba import njit

from tacdex.errors import ConfigError

_EPS = 1e-12


def _check_size(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "a finite size > 0 (m)")


def _slab(p: np.ndarray, d: float, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Entry/exit ray parameters of a slab |p + t d| <= half (arrays, inf where unbounded)."""
    if abs(d) < _EPS:
        inside = np.abs(p) <= half
        lo = np.where(inside, -np.inf, np.inf).astype(p.dtype)
        hi = np.where(inside, np.inf, -np.inf).astype(p.dtype)
        return lo, hi
    inv = 1.0 / d
    t1 = (-half - p) * inv
    t2 = (half - p) * inv
    return np.minimum(t1, t2), np.maximum(t1, t2)


def _quadric(
    p1: np.ndarray, p2: np.ndarray, d1: float, d2: float, r2: float, extra: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Entry/exit parameters of (p1 + t d1)^2 + (p2 + t d2)^2 (+ extra terms) <= r2."""
    a = d1 * d1 + d2 * d2
    b = p1 * d1 + p2 * d2
    c = p1 * p1 + p2 * p2 - r2
    if extra is not None:
        c = c + extra
    if a < _EPS:
        inside = c <= 0
        return (
            np.where(inside, -np.inf, np.inf).astype(p1.dtype),
            np.where(inside, np.inf, -np.inf).astype(p1.dtype),
        )
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0.0))
    miss = disc < 0
    lo = np.where(miss, np.inf, (-b - sq) / a)
    hi = np.where(miss, -np.inf, (-b + sq) / a)
    return lo, hi


def _local_rays(
    X_SO: np.ndarray, x: np.ndarray, y: np.ndarray
) -> tuple[list[np.ndarray], np.ndarray]:
    """Ray origins (x, y, 0) in the object frame (3 arrays over the grid) and the direction.

    ``x`` is a row vector (1, W) and ``y`` a column vector (H, 1) of sensor coordinates (m).
    """
    R = X_SO[:3, :3]
    c = X_SO[:3, 3]
    dx = x - c[0]
    dy = y - c[1]
    origins = [(R[0, i] * dx + R[1, i] * dy - R[2, i] * c[2]).astype(np.float32) for i in range(3)]
    return origins, R[2, :].copy()


class _PenetrationByRays:
    """``penetrating_pixels`` for a shape with a :meth:`lowest_surface_z` (cylinders and
    spheres; the box has a compiled pass of its own)."""

    def penetrating_pixels(
        self,
        X_SO: np.ndarray,
        mask: np.ndarray,
        origin: tuple[int, int],
        x_m: np.ndarray,
        y_m: np.ndarray,
        shift: tuple[int, int],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The candidate pixels the shape penetrates (see :meth:`Box.penetrating_pixels`):
        its :meth:`lowest_surface_z` at every candidate (row-major, as ``cv2.findNonZero``
        lists them), those below the gel plane kept."""
        nz = cv2.findNonZero(mask)
        if nz is None:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.float32)
        nz = nz.reshape(-1, 2)
        rows = nz[:, 1].astype(np.intp) + origin[0]
        cols = nz[:, 0].astype(np.intp) + origin[1]
        z = self.lowest_surface_z(X_SO, x_m[cols], y_m[rows])  # type: ignore[attr-defined]
        hit = np.isfinite(z) & (z < 0)
        return rows[hit] - shift[0], cols[hit] - shift[1], -z[hit]


_CORNERS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
_EDGES = [
    (a, b)
    for a in range(8)
    for b in range(a + 1, 8)
    if np.count_nonzero(_CORNERS[a] != _CORNERS[b]) == 1
]
#: The edges' first and second corner indices (the :meth:`Box.edges` pairs as two arrays).
EDGE_A = np.array([a for a, _ in _EDGES])
EDGE_B = np.array([b for _, b in _EDGES])


@dataclass(frozen=True)
class Box:
    """A box with full extents ``size_m`` = (x, y, z) in metres, centred on its origin."""

    size_m: tuple[float, float, float]

    def __post_init__(self) -> None:
        if len(self.size_m) != 3:
            raise ConfigError("Box.size_m", self.size_m, "three sizes (x, y, z) in m")
        for s in self.size_m:
            _check_size("Box.size_m", s)

    kind = "box"

    @property
    def half(self) -> np.ndarray:
        """Half extents (m), (x, y, z)."""
        return 0.5 * np.asarray(self.size_m, dtype=np.float64)

    def lowest_offset(self, R_SO: np.ndarray) -> float:
        """Distance (m) from the centre down to the lowest surface point, for rotation R_SO."""
        return float(np.sum(self.half * np.abs(R_SO[2, :])))

    def vertices(self) -> np.ndarray:
        """The 8 corners in the object frame (8 x 3, m)."""
        return self._corners.copy()

    @cached_property
    def _corners(self) -> np.ndarray:
        return _CORNERS * self.half

    @cached_property
    def _half(self) -> tuple[float, float, float]:
        return tuple(0.5 * float(s) for s in self.size_m)

    def edges(self) -> list[tuple[int, int]]:
        """Index pairs of the 12 edges into :meth:`vertices`."""
        return _EDGES

    def lowest_surface_z(self, X_SO: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """z (m) of the lower surface above each (x, y); +inf where the ray misses.

        A vertical ray through (x, y) enters slab i of the box (|p_i| <= half_i along the
        box's axis i) at a z that is an affine function of (x, y), and leaves it at that
        plus the slab's thickness along the ray; the surface is where the last slab is
        entered, if before the first is left. Evaluated in float64, returned as float32.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        return _box_lowest_z(x, y, *self._slabs(X_SO))

    def penetrating_pixels(
        self,
        X_SO: np.ndarray,
        mask: np.ndarray,
        origin: tuple[int, int],
        x_m: np.ndarray,
        y_m: np.ndarray,
        shift: tuple[int, int],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The candidate pixels the box penetrates, in one pass: ``mask`` (h x w uint8) marks
        candidates at image offset ``origin`` (row, col); returns their rows and columns
        minus ``shift`` and the penetration (m, float32, > 0), in row-major order, as
        :meth:`lowest_surface_z` at each candidate's (``x_m[col]``, ``y_m[row]``) would."""
        coef, parallel = self._slabs(X_SO)
        return _box_penetration(
            np.ascontiguousarray(mask, dtype=np.uint8),
            origin[0],
            origin[1],
            x_m,
            y_m,
            shift[0],
            shift[1],
            coef,
            parallel,
        )

    def _slabs(self, X_SO: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The slab test's coefficients for pose ``X_SO`` (see :func:`_box_lowest_z`)."""
        R = X_SO[:3, :3]
        c = X_SO[:3, 3]
        # per axis i: (-a/d, -b/d, -(k + sign(d) half)/d, 2 half/|d|) of a slab the ray
        # crosses, or (a, b, k, half) of one it runs parallel to (inside everywhere or nowhere)
        coef = np.empty((3, 4))
        parallel = np.zeros(3, np.bool_)
        for i in range(3):
            a, b, d = float(R[0, i]), float(R[1, i]), float(R[2, i])
            half = self._half[i]
            # Ray origin (x, y, 0) along axis i of the box: a x + b y + k.
            k = -(a * float(c[0]) + b * float(c[1]) + d * float(c[2]))
            if abs(d) < _EPS:
                parallel[i] = True
                coef[i] = (a, b, k, half)
            else:
                coef[i] = (-a / d, -b / d, -(k + math.copysign(half, d)) / d, 2.0 * half / abs(d))
        return coef, parallel

    def footprint_below(self, X_SO: np.ndarray, z_max: float) -> np.ndarray | None:
        """Points (N x 2, m) whose convex hull in the x-y plane holds the part below z_max.

        None when no part of the box lies below ``z_max``.
        """
        V = self._corners @ X_SO[:3, :3].T + X_SO[:3, 3]
        za = V[EDGE_A, 2] - z_max
        zb = V[EDGE_B, 2] - z_max
        cross = za * zb < 0
        t = (za[cross] / (za[cross] - zb[cross]))[:, None]
        Va, Vb = V[EDGE_A[cross]], V[EDGE_B[cross]]
        P = np.concatenate([V[V[:, 2] <= z_max], Va + t * (Vb - Va)])
        if len(P) < 3:
            return None
        return P[:, :2]


@dataclass(frozen=True)
class Cylinder(_PenetrationByRays):
    """A cylinder of ``radius_m`` and ``length_m`` with its axis along the object's x axis."""

    radius_m: float
    length_m: float

    kind = "cylinder"

    def __post_init__(self) -> None:
        _check_size("Cylinder.radius_m", self.radius_m)
        _check_size("Cylinder.length_m", self.length_m)

    def lowest_offset(self, R_SO: np.ndarray) -> float:
        """Distance (m) from the centre down to the lowest surface point, for rotation R_SO."""
        az = abs(float(R_SO[2, 0]))
        return 0.5 * self.length_m * az + self.radius_m * math.sqrt(max(0.0, 1.0 - az * az))

    def lowest_surface_z(self, X_SO: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """z (m) of the lower surface above each (x, y); +inf where the ray misses."""
        p, d = _local_rays(X_SO, x, y)
        lo, hi = _slab(p[0], float(d[0]), 0.5 * self.length_m)
        qlo, qhi = _quadric(p[1], p[2], float(d[1]), float(d[2]), self.radius_m**2)
        lo = np.maximum(lo, qlo)
        hi = np.minimum(hi, qhi)
        return np.where(lo <= hi, lo, np.inf)

    def footprint_below(self, X_SO: np.ndarray, z_max: float) -> np.ndarray | None:
        """Points (N x 2, m) whose convex hull in the x-y plane holds the part below z_max
        (None when nothing lies below it)."""
        n_ang, n_len = 96, 33
        ang = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
        xs = np.linspace(-0.5, 0.5, n_len) * self.length_m
        ring = np.stack([np.cos(ang), np.sin(ang)], 1) * self.radius_m
        side = np.concatenate(
            [np.column_stack([np.full(n_ang, xv), ring]) for xv in xs]
            + [
                np.column_stack([np.full(n_ang, s * 0.5 * self.length_m), ring * f])
                for s in (-1, 1)
                for f in (0.25, 0.5, 0.75)
            ]
        )
        P = side @ X_SO[:3, :3].T + X_SO[:3, 3]
        below = P[P[:, 2] <= z_max]
        if len(below) == 0:
            return None
        pad = max(2 * np.pi * self.radius_m / n_ang, self.length_m / (n_len - 1))
        xy = below[:, :2]
        ring8 = pad * np.array(
            [[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 8, False)]
        )
        return (xy[:, None, :] + ring8[None] * np.sqrt(2)).reshape(-1, 2)


@dataclass(frozen=True)
class Sphere(_PenetrationByRays):
    """A sphere of ``radius_m``."""

    radius_m: float

    kind = "sphere"

    def __post_init__(self) -> None:
        _check_size("Sphere.radius_m", self.radius_m)

    def lowest_offset(self, R_SO: np.ndarray) -> float:
        """Distance (m) from the centre down to the lowest surface point: the radius."""
        return float(self.radius_m)

    def lowest_surface_z(self, X_SO: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """z (m) of the lower surface above each (x, y); +inf where the ray misses."""
        c = X_SO[:3, 3]
        dx = (x - c[0]).astype(np.float32)
        dy = (y - c[1]).astype(np.float32)
        r2 = dx * dx + dy * dy
        h2 = self.radius_m**2 - r2
        return np.where(h2 >= 0, c[2] - np.sqrt(np.maximum(h2, 0)), np.inf).astype(np.float32)

    def footprint_below(self, X_SO: np.ndarray, z_max: float) -> np.ndarray | None:
        """Points (N x 2, m) whose convex hull in the x-y plane holds the part below z_max
        (None when nothing lies below it)."""
        c = X_SO[:3, 3]
        h = z_max - (c[2] - self.radius_m)
        if h <= 0:
            return None
        rho = math.sqrt(max(0.0, self.radius_m**2 - (self.radius_m - min(h, self.radius_m)) ** 2))
        if h >= self.radius_m:
            rho = self.radius_m
        n = 32
        ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
        r = rho / np.cos(np.pi / n)  # circumscribed polygon
        return c[:2] + r * np.stack([np.cos(ang), np.sin(ang)], 1)


Shape = Box | Cylinder | Sphere


def make_shape(kind: str, size_mm: tuple[float, ...]) -> Shape:
    """Build a shape from the CLI's ``--object`` and ``--size-mm`` (mm).

    box: (x, y, z); cylinder: (diameter, length); sphere: (diameter).
    """
    expected = {"box": 3, "cylinder": 2, "sphere": 1}
    if kind not in expected:
        raise ConfigError("object", kind, f"one of {sorted(expected)}")
    if len(size_mm) != expected[kind]:
        raise ConfigError(
            "size_mm", size_mm, f"{expected[kind]} comma-separated sizes for a {kind}"
        )
    for s in size_mm:
        if not (math.isfinite(s) and s > 0):
            raise ConfigError("size_mm", size_mm, "sizes > 0 (mm)")
    m = [s * 1e-3 for s in size_mm]
    if kind == "box":
        return Box((m[0], m[1], m[2]))
    if kind == "cylinder":
        return Cylinder(radius_m=m[0] / 2, length_m=m[1])
    return Sphere(radius_m=m[0] / 2)


@njit("f4(f8, f8, f8[:, :], b1[:])", cache=True, nogil=True, inline="always")
def _slab_z(x, y, coef, parallel):
    """The box's lower surface z above (x, y) (m, float32; +inf where the ray misses): the
    last slab entry ``max_i(enter_i)`` where it comes before the first exit ``min_i(enter_i
    + thickness_i)`` (and (x, y) lies inside every slab parallel to the ray); float64
    arithmetic in numpy's order, rounded to float32 at the end."""
    lo = -np.inf
    hi = np.inf
    first = True
    for i in range(3):
        a, b, k, w = coef[i, 0], coef[i, 1], coef[i, 2], coef[i, 3]
        if parallel[i]:
            if not abs(a * x + b * y + k) <= w:
                return np.float32(np.inf)
            continue
        enter = a * x + b * y + k
        leave = enter + w
        if first:
            lo, hi, first = enter, leave, False
        else:
            lo = max(lo, enter)
            hi = min(hi, leave)
    return np.float32(lo) if lo <= hi else np.float32(np.inf)


@njit("f4[::1](f8[:], f8[:], f8[:, :], b1[:])", cache=True, nogil=True)
def _box_lowest_z(x, y, coef, parallel):
    """:meth:`Box.lowest_surface_z` per point (:func:`_slab_z`)."""
    n = len(x)
    out = np.empty(n, np.float32)
    for j in range(n):
        out[j] = _slab_z(x[j], y[j], coef, parallel)
    return out


@njit(
    "Tuple((i8[::1], i8[::1], f4[::1]))(u1[:, ::1], i8, i8, f4[::1], f4[::1], i8, i8, "
    "f8[:, :], b1[:])",
    cache=True,
    nogil=True,
)
def _box_penetration(mask, row0, col0, x_m, y_m, row_shift, col_shift, coef, parallel):
    """:meth:`Box.penetrating_pixels`: row-major over the mask's candidates, those with a
    finite surface below the gel plane (z < 0)."""
    h, w = mask.shape
    cap = 0
    for v in range(h):
        for u in range(w):
            cap += mask[v, u] != 0
    rows = np.empty(cap, np.int64)
    cols = np.empty(cap, np.int64)
    depth = np.empty(cap, np.float32)
    n = 0
    for v in range(h):
        y = np.float64(y_m[v + row0])
        for u in range(w):
            if mask[v, u] == 0:
                continue
            z = _slab_z(np.float64(x_m[u + col0]), y, coef, parallel)
            if np.isfinite(z) and z < 0:
                rows[n] = v + row0 - row_shift
                cols[n] = u + col0 - col_shift
                depth[n] = -z
                n += 1
    return rows[:n].copy(), cols[:n].copy(), depth[:n].copy()
