"""Object-state estimation from touch: the box pose from contact edges and palm kinematics.

Each palm keeps a belief of the box pose in its sensor frame, ``X_SO``. Between frames the
belief rides with the palm (the contact sticks). Each tactile frame, the box edges that the
belief predicts inside the camera's footprint are looked for in the estimated contact
region (:class:`tacdex.perception.contact.ContactEstimate` mask, never ground truth):
straight lines are found in the region by RANSAC (:func:`ransac_lines`), each predicted edge
is matched to a line of similar angle and position, the imprint's outer boundary along it is
fitted (:func:`boundary_fit`), and the belief is rotated about the sensor normal through
the box's centre and shifted along the edge normal so that its edge matches the fit. One
edge observes two of the three in-plane degrees of freedom (not where the box lies along
it, which the rotation about the centre leaves as it was), a corner (two edges) all three.
The world estimate is ``X_WS (measured palm) @ X_SO``, fused over palms.

The gel's elastic skirt widens the imprint past the true edge by a fixed amount per sensor,
``edge_bias_m``; :func:`tacdex.control.tactile_loop.calibrate_edge_bias` measures it once
with a known press, as one calibrates a real sensor with a known object.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from numba import njit

from tacdex.errors import ConfigError
from tacdex.sim.transforms import mean_rotation

Segment = tuple[np.ndarray, np.ndarray]


def _wrap_line(a: float) -> float:
    return (a + math.pi / 2) % math.pi - math.pi / 2


def _clip(p0: np.ndarray, p1: np.ndarray, hx: float, hy: float) -> Segment | None:
    """Liang-Barsky clip of segment p0-p1 to the rectangle |x| <= hx, |y| <= hy."""
    d = p1 - p0
    t0, t1 = 0.0, 1.0
    # the tests in Python floats (the same IEEE arithmetic as numpy scalars, without their
    # per-operation overhead)
    x0, y0, dx, dy = float(p0[0]), float(p0[1]), float(d[0]), float(d[1])
    for p, q in ((-dx, x0 + hx), (dx, hx - x0), (-dy, y0 + hy), (dy, hy - y0)):
        if abs(p) < 1e-15:
            if q < 0:
                return None
            continue
        r = q / p
        if p < 0:
            t0 = max(t0, r)
        else:
            t1 = min(t1, r)
        if t0 > t1:
            return None
    return p0 + t0 * d, p0 + t1 * d


def contact_face(size_m: tuple[float, float, float], X_SO: np.ndarray) -> np.ndarray:
    """(4, 2) corners in S (x, y, m) of the box face lying on the gel (normal nearest -z_S)."""
    R = X_SO[:3, :3]
    normal_body = -R[2]  # R.T @ (0, 0, -1)
    axis = int(np.argmax(np.abs(normal_body)))
    sign = 1.0 if normal_body[axis] > 0 else -1.0
    o1, o2 = [k for k in range(3) if k != axis]
    h = 0.5 * np.asarray(size_m, float)
    pts = np.zeros((4, 3))
    pts[:, axis] = sign * h[axis]
    pts[:, o1] = np.array([-1.0, 1.0, 1.0, -1.0]) * h[o1]
    pts[:, o2] = np.array([-1.0, -1.0, 1.0, 1.0]) * h[o2]
    return pts @ R[:2].T + X_SO[:2, 3]


def visible_edges(
    size_m: tuple[float, float, float],
    X_SO: np.ndarray,
    footprint_m: tuple[float, float],
    margin_m: float = 0.002,
    min_length_m: float = 0.006,
) -> list[tuple[Segment, np.ndarray]]:
    """Edges of the contact face inside the camera footprint (shrunk by ``margin_m``).

    Returns ``((p0, p1), inward)`` per edge: its clipped end points in S and the unit
    in-plane normal pointing into the face.
    """
    corners = contact_face(size_m, X_SO)
    centre = corners.mean(0)
    hx, hy = footprint_m[0] / 2 - margin_m, footprint_m[1] / 2 - margin_m
    out = []
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        seg = _clip(a, b, hx, hy)
        if seg is None:
            continue
        dx, dy = float(seg[1][0] - seg[0][0]), float(seg[1][1] - seg[0][1])
        if math.hypot(dx, dy) < min_length_m:
            continue
        ex, ey = float(b[0] - a[0]), float(b[1] - a[1])
        length = math.hypot(ex, ey)
        n = np.array([-ey / length, ex / length])
        if n @ (centre - a) < 0:
            n = -n
        out.append((seg, n))
    return out


_SEEDED = threading.local()


def _seeded(seed: int) -> np.random.Generator:
    """``np.random.default_rng(seed)`` in the state it starts in, ~15x cheaper: a generator
    per seed (and thread) is kept and its bit generator's start state restored."""
    cache = _SEEDED.__dict__.setdefault("generators", {})
    if seed not in cache:
        bits = np.random.PCG64(seed)
        cache[seed] = (np.random.Generator(bits), bits.state)
    rng, state = cache[seed]
    rng.bit_generator.state = state
    return rng


def ransac_lines(
    points_m: np.ndarray,
    n_lines: int = 2,
    tol_m: float = 0.0008,
    iters: int = 120,
    min_points: int = 25,
    seed: int = 0,
    corner_m: float = 0.003,
    score_points: int = 200,
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Up to ``n_lines`` dominant straight lines in a point set (sequential RANSAC).

    Each line is (point, unit direction, inliers), refitted by principal axis on its
    inliers farther than ``corner_m`` from the other lines (the imprint rounds its
    corners); a fixed ``seed`` keeps the result deterministic.
    """
    rng = _seeded(seed)
    pts = np.ascontiguousarray(points_m, dtype=float)
    found: list[np.ndarray] = []
    for _ in range(n_lines):
        if len(pts) < min_points:
            break
        pairs = rng.integers(0, len(pts), (iters, 2))
        # hypotheses are scored on an evenly strided subset of at most ``score_points``
        # points; the winner's inliers are then taken from all points
        inl = _best_line_inliers(pts, pairs, tol_m, max(1, -(-len(pts) // score_points)))
        if inl is None:
            break
        if np.count_nonzero(inl) < min_points:
            break
        found.append(pts[inl])
        pts = pts[~inl]
    first = [_pca(q) for q in found]
    out = []
    for i, q in enumerate(found):
        # leave out the rounded corner where another line meets this one
        keep = np.ones(len(q), bool)
        for k, (c, d) in enumerate(first):
            if k != i:
                keep &= np.abs((q - c) @ np.array([-d[1], d[0]])) > corner_m
        if np.count_nonzero(keep) >= min_points // 2:
            q = q[keep]
        c, d = _pca(q)
        out.append((c, d, len(q)))
    return out


def _best_line_inliers(
    pts: np.ndarray, pairs: np.ndarray, tol_m: float, stride: int
) -> np.ndarray | None:
    """Inlier mask (K bool) of the best line through the point pairs ``pairs`` (I x 2
    indices into the K x 2 ``pts``), scored by its inliers among every ``stride``-th point;
    None when no pair is farther apart than ``4 tol_m``."""
    ok, inl = _score_lines(pts, pairs, tol_m, stride)
    return inl if ok else None


@njit("Tuple((b1, b1[::1]))(f8[:, :], i8[:, :], f8, i8)", cache=True, nogil=True)
def _score_lines(pts, pairs, tol, stride):
    """:func:`_best_line_inliers` as loops, in numpy's float64 order: for each pair (a, b)
    with ``|b - a| > 4 tol``, the normal ``n = (-d_y, d_x)`` of ``d = (b - a) / |b - a|``
    and ``off = a . n``; a point's distance is ``|n_x p_x + n_y p_y - off|``; the first
    pair with the most subset points within ``tol`` wins."""
    best_count = -1
    bnx = bny = boff = 0.0
    k = pts.shape[0]
    for h in range(pairs.shape[0]):
        a0, a1 = pts[pairs[h, 0], 0], pts[pairs[h, 0], 1]
        d0 = pts[pairs[h, 1], 0] - a0
        d1 = pts[pairs[h, 1], 1] - a1
        norm = np.sqrt(d0 * d0 + d1 * d1)
        if not norm > 4 * tol:
            continue
        nx = -(d1 / norm)
        ny = d0 / norm
        off = a0 * nx + a1 * ny
        count = 0
        for j in range(0, k, stride):
            if abs(nx * pts[j, 0] + ny * pts[j, 1] - off) < tol:
                count += 1
        if count > best_count:
            best_count, bnx, bny, boff = count, nx, ny, off
    inl = np.empty(k, np.bool_)
    for j in range(k):
        inl[j] = abs(pts[j, 0] * bnx + pts[j, 1] * bny - boff) < tol
    return best_count >= 0, inl


def _pca(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centroid and principal direction of (K, 2) points (closed-form 2 x 2 eigenvector)."""
    c = q.sum(axis=0) / len(q)  # = q.mean(0), minus its overhead
    r = q - c
    sxx = float(r[:, 0] @ r[:, 0])
    syy = float(r[:, 1] @ r[:, 1])
    sxy = float(r[:, 0] @ r[:, 1])
    a = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    return c, np.array([math.cos(a), math.sin(a)])


def boundary_fit(
    points_m: np.ndarray,
    c: np.ndarray,
    d: np.ndarray,
    seg: Segment,
    inward: np.ndarray,
    band_m: float = 0.003,
    bin_m: float = 0.0015,
    trim_m: float = 0.003,
    open_ends: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray] | None:
    """Fit the imprint's outer boundary near the line (c, d) along the predicted edge ``seg``.

    The contact region's strip along an edge varies in width, its outer side (the end of
    the gel's skirt) does not: per ``bin_m`` along the edge, the outermost region point
    within ``band_m`` of the line is kept, ``trim_m`` clear of the segment's ends, and a
    line is fitted to them. An end where the segment was only clipped by the camera's
    view margin (no box corner there, the imprint rounds corners only) is not trimmed but
    extended by ``open_ends[k]`` (m, 0: a corner or unknown). Returns (point, unit
    direction) or None with under 5 bins.
    """
    n_out = np.array([-d[1], d[0]])
    if n_out @ inward > 0:
        n_out = -n_out
    rel = np.asarray(points_m, float) - c
    across = rel @ n_out
    along = rel @ d
    ends = sorted(
        (((seg[0] - c) @ d, open_ends[0]), ((seg[1] - c) @ d, open_ends[1])), key=lambda e: e[0]
    )
    a0 = ends[0][0] + (-ends[0][1] if ends[0][1] > 0 else trim_m)
    a1 = ends[1][0] - (-ends[1][1] if ends[1][1] > 0 else trim_m)
    keep = (np.abs(across) < band_m) & (along > a0) & (along < a1)
    if np.count_nonzero(keep) < 5:
        return None
    along, across = along[keep], across[keep]
    idx = np.floor(along / bin_m).astype(np.int64)
    lo = int(idx.min())
    outer = np.full(int(idx.max()) - lo + 1, -np.inf)
    np.maximum.at(outer, idx - lo, across)
    filled = np.flatnonzero(outer > -np.inf)
    if len(filled) < 5:
        return None
    outer = outer[filled]
    centre = (filled + lo + 0.5) * bin_m
    q = c + centre[:, None] * d + outer[:, None] * n_out
    return _pca(q)


def region_points_m(mask: np.ndarray, m_per_px: float, stride: int = 2) -> np.ndarray:
    """(K, 2) sensor-frame coordinates (m) of the mask's pixels (every ``stride``-th)."""
    H, W = mask.shape
    v, u = np.nonzero(mask[::stride, ::stride])
    u = u * stride
    v = v * stride
    return np.stack([(u - (W - 1) / 2) * m_per_px, (v - (H - 1) / 2) * m_per_px], 1)


@dataclass(frozen=True)
class BeliefConfig:
    """Object-state estimator settings.

    Attributes:
        gate_m: largest distance (m) between a predicted edge and the detected line
            matched to it.
        gain: fraction of the measured correction applied per frame, in (0, 1].
        edge_bias_m: how far the imprint's edge lies outside the true edge (m).
        max_angle_rad: larger edge rotations in one frame are rejected as outliers (rad).
        settled_edges: edges a palm's belief must have used before ``settled_angle_rad``
            applies to it.
        settled_angle_rad: the outlier limit (rad) on the rotation a fitted edge asks of a
            settled belief. A settled belief rides with a sticking contact, which turns the
            box in the palm by well under a degree per frame; a fit that asks for more comes
            from an imprint the palm is losing (breaking contact leaves a short, skewed
            edge), and applying it would turn the belief by as much.
    """

    gate_m: float = 0.012
    gain: float = 0.5
    edge_bias_m: float = 0.0
    max_angle_rad: float = math.radians(12.0)
    settled_edges: int = 20
    settled_angle_rad: float = math.radians(4.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gate_m) and self.gate_m > 0):
            raise ConfigError("gate_m", self.gate_m, "a finite value > 0 m")
        if not (0.0 < self.gain <= 1.0):
            raise ConfigError("gain", self.gain, "(0, 1]")
        if not (math.isfinite(self.edge_bias_m) and abs(self.edge_bias_m) < 0.005):
            raise ConfigError("edge_bias_m", self.edge_bias_m, "|value| < 0.005 m")
        if not (0.0 < self.max_angle_rad < math.pi / 2):
            raise ConfigError("max_angle_rad", self.max_angle_rad, "(0, pi/2) rad")
        if not (isinstance(self.settled_edges, int) and self.settled_edges >= 0):
            raise ConfigError("settled_edges", self.settled_edges, "an integer >= 0")
        if not (0.0 < self.settled_angle_rad <= self.max_angle_rad):
            raise ConfigError("settled_angle_rad", self.settled_angle_rad, "(0, max_angle_rad]")


class ObjectBelief:
    """Per-palm beliefs ``X_SO`` of one box, corrected by the edges seen in the imprint.

    Args:
        size_m: nominal box extents (m).
        footprint_m: camera footprint (x, y) on the gel (m).
        n_palms: number of palms.
        config: estimator settings.
    """

    def __init__(
        self,
        size_m: tuple[float, float, float],
        footprint_m: tuple[float, float],
        n_palms: int,
        config: BeliefConfig | None = None,
    ) -> None:
        self.size_m = tuple(float(v) for v in size_m)
        self.footprint_m = footprint_m
        self.config = config or BeliefConfig()
        self.X_SO: list[np.ndarray | None] = [None] * n_palms
        self.edges_seen = [0] * n_palms
        #: edge fits rejected as outliers, per palm (``BeliefConfig.settled_angle_rad``)
        self.rejected = [0] * n_palms

    def init(self, palm: int, X_SO: np.ndarray) -> None:
        """Set palm ``palm``'s belief (pose of the box in its sensor frame, 4 x 4)."""
        self.X_SO[palm] = np.asarray(X_SO, float).copy()

    def predicted_edges(self, palm: int) -> list[tuple[Segment, np.ndarray]]:
        """Edges the belief expects in palm ``palm``'s image."""
        X = self.X_SO[palm]
        return [] if X is None else visible_edges(self.size_m, X, self.footprint_m)

    def update(self, palm: int, mask: np.ndarray | None, m_per_px: float) -> int:
        """Correct the belief from the estimated contact region ``mask`` (H x W bool).

        Returns the number of edges used (0: nothing seen, belief unchanged).
        """
        X = self.X_SO[palm]
        if X is None or mask is None or not mask.any():
            return 0
        pts = region_points_m(mask, m_per_px)
        lines = ransac_lines(pts)
        used = 0
        settled = self.edges_seen[palm] >= self.config.settled_edges
        max_dth = self.config.settled_angle_rad if settled else self.config.max_angle_rad
        for _ in range(2):  # two passes; edges are re-predicted after every correction
            edges = visible_edges(self.size_m, X, self.footprint_m)
            n_edges, stale = len(edges), False
            for k in range(n_edges):
                if stale:
                    edges, stale = visible_edges(self.size_m, X, self.footprint_m), False
                if k >= len(edges):
                    break
                seg, inward = edges[k]
                fit = self._associate(lines, seg, inward)
                if fit is not None:
                    fit = boundary_fit(
                        pts, fit[0], fit[1], seg, inward, open_ends=self._open_ends(seg)
                    )
                if fit is None:
                    continue
                c, d = fit
                t = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
                dth = _wrap_line(math.atan2(d[1], d[0]) - math.atan2(t[1], t[0]))
                if abs(dth) > max_dth:
                    self.rejected[palm] += 1
                    continue
                g = self.config.gain
                # rotate the belief by g * dth about the sensor normal through the box's
                # centre: one edge does not tell where the box lies along it, so a turn
                # about the seen stretch would move the centre along the edge by the turn
                # times their distance (a 1 deg fit error at 70 mm: 1.2 mm)
                cg, sg = math.cos(g * dth), math.sin(g * dth)
                r2 = np.array([[cg, -sg], [sg, cg]])
                X = X.copy()
                X[:2, :3] = r2 @ X[:2, :3]
                mid = r2 @ (0.5 * (seg[0] + seg[1]) - X[:2, 3]) + X[:2, 3]
                # true edge = fitted imprint edge moved inwards by the skirt bias
                n = np.array([-d[1], d[0]])
                if n @ inward < 0:
                    n = -n
                edge_pt = c + self.config.edge_bias_m * n
                shift = (edge_pt - mid) @ n  # the rotated predicted edge still passes mid
                X[:2, 3] += g * shift * n
                used += 1
                stale = True
            if used == 0:
                break
        self.X_SO[palm] = X
        self.edges_seen[palm] += used
        return used

    def _open_ends(self, seg: Segment, margin_m: float = 0.002) -> tuple[float, float]:
        """Per segment end: ``margin_m`` where the view margin clipped it, else 0 (corner)."""
        hx, hy = self.footprint_m[0] / 2 - margin_m, self.footprint_m[1] / 2 - margin_m
        return tuple(
            margin_m if (abs(p[0]) >= hx - 1e-9 or abs(p[1]) >= hy - 1e-9) else 0.0 for p in seg
        )

    def _associate(
        self, lines: list[tuple[np.ndarray, np.ndarray, int]], seg: Segment, inward: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The detected line matching a predicted edge (angle and distance gates), if any."""
        t = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
        mid = 0.5 * (seg[0] + seg[1])
        best, best_cost = None, math.inf
        for c, d, _ in lines:
            dth = abs(_wrap_line(math.atan2(d[1], d[0]) - math.atan2(t[1], t[0])))
            if dth > self.config.max_angle_rad:
                continue
            # distance of the predicted mid point from the detected line
            dist = abs((mid - c) @ np.array([-d[1], d[0]]))
            if dist > self.config.gate_m:
                continue
            cost = dist / self.config.gate_m + dth / self.config.max_angle_rad
            if cost < best_cost:
                best, best_cost = (c, d), cost
        return best

    def world(self, X_WS: list[np.ndarray]) -> np.ndarray | None:
        """Fused world estimate X_WO (4 x 4) from the palms' measured poses and beliefs."""
        ests = [W @ X for W, X in zip(X_WS, self.X_SO, strict=True) if X is not None]
        if not ests:
            return None
        out = np.eye(4)
        out[:3, 3] = np.mean([e[:3, 3] for e in ests], 0)
        out[:3, :3] = mean_rotation(np.array([e[:3, :3] for e in ests]))
        return out
