"""The compiled (numba) inner loops equal the numpy expressions they replaced, bit for bit,
on random inputs: the simulator's frames and the loop's results must not move when an inner
loop is compiled (``benchmarks/ab_loop.py`` checks the whole loop the same way)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.control.object_belief import _score_lines
from tacdex.sim.shapes import Box, _box_lowest_z
from tacdex.sim.shear import _brush_step, _move_anchors


def _numpy_brush(rows, cols, xc, yr, at, ux_prev, uy_prev, carried, R, t, u_per_pa, p):
    """The brush update as numpy expressions (the shipped code before compilation)."""
    x, y = xc[cols], yr[rows]
    new = at < 0
    ux, uy = ux_prev[at], uy_prev[at]
    ux[new], uy[new] = carried[:, 0], carried[:, 1]
    px, py = x + ux, y + uy
    nx = R[0, 0] * px
    nx += R[0, 1] * py
    nx += t[0]
    nx -= x
    ny = R[1, 0] * px
    ny += R[1, 1] * py
    ny += t[1]
    ny -= y
    nx[new], ny[new] = ux[new], uy[new]
    norm = nx * nx
    norm += ny * ny
    np.sqrt(norm, out=norm)
    u_max = u_per_pa * p
    slip = norm > u_max
    scale = np.where(slip, u_max / np.maximum(norm, np.float32(1e-12)), np.float32(1.0))
    return x, y, nx * scale, ny * scale, slip


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_brush_step_is_the_numpy_update(seed):
    rng = np.random.default_rng(seed)
    H, W, n, m = 40, 50, 600, 500
    xc = (rng.standard_normal(W) * 1e-2).astype(np.float32)
    yr = (rng.standard_normal(H) * 1e-2).astype(np.float32)
    rows, cols = rng.integers(0, H, n), rng.integers(0, W, n)
    at = rng.integers(-1, m, n).astype(np.int32)  # -1: newly touching
    ux_prev = (rng.standard_normal(m) * 1e-4).astype(np.float32)
    uy_prev = (rng.standard_normal(m) * 1e-4).astype(np.float32)
    carried = (rng.standard_normal((int((at < 0).sum()), 2)) * 1e-4).astype(np.float32)
    th = rng.uniform(-0.05, 0.05)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]], np.float32)
    t = (rng.standard_normal(2) * 1e-4).astype(np.float32)
    p = rng.uniform(0, 2e4, n).astype(np.float32)  # some points slip, some stick
    u_per_pa = np.float32(0.5 / 1e8)
    args = (rows, cols, xc, yr, at, ux_prev, uy_prev, carried, R, t, u_per_pa, p)
    x, y, nx, ny, out, slip = _brush_step(*args)
    ex, ey, enx, eny, eslip = _numpy_brush(*args)
    assert 0 < slip.sum() < n
    for got, want in ((x, ex), (y, ey), (nx, enx), (ny, eny), (out[:, 0], enx), (out[:, 1], eny)):
        assert got.dtype == want.dtype == np.float32
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(slip, eslip)


def test_anchors_move_as_two_scatters():
    pos = np.full(30, -1, np.int32)
    old, new = np.array([1, 4, 7, 9]), np.array([4, 5, 9, 20, 21])
    pos[old] = np.arange(4)
    want = pos.copy()
    want[old] = -1
    want[new] = np.arange(5)
    _move_anchors(pos, old, new)
    np.testing.assert_array_equal(pos, want)


def _numpy_box_z(box: Box, X_SO, x, y):
    """:meth:`Box.lowest_surface_z` as numpy expressions (the code before compilation)."""
    R, c = X_SO[:3, :3], X_SO[:3, 3]
    lo = hi = inside = None
    for i in range(3):
        a, b, d = float(R[0, i]), float(R[1, i]), float(R[2, i])
        half = 0.5 * float(box.size_m[i])
        k = -(a * float(c[0]) + b * float(c[1]) + d * float(c[2]))
        if abs(d) < 1e-12:
            ok = np.abs(a * x + b * y + k) <= half
            inside = ok if inside is None else inside & ok
            continue
        enter = (-a / d) * x + (-b / d) * y + (-(k + math.copysign(half, d)) / d)
        leave = enter + 2.0 * half / abs(d)
        lo = enter if lo is None else np.maximum(lo, enter)
        hi = leave if hi is None else np.minimum(hi, leave)
    hit = lo <= hi
    if inside is not None:
        hit &= inside
    return np.where(hit, lo, np.inf).astype(np.float32)


@pytest.mark.parametrize("tilted", [True, False])
def test_box_surface_is_the_numpy_slab_test(tilted):
    from tacdex.sim.transforms import pose, rpy_matrix

    rng = np.random.default_rng(7)
    box = Box((0.03, 0.02, 0.015))
    x, y = rng.uniform(-0.03, 0.03, 5000), rng.uniform(-0.03, 0.03, 5000)
    for _ in range(20):
        # an edge-down box, or one flat on a face (two axes parallel to the rays)
        rpy = rng.uniform(-1, 1, 3) if tilted else (0.0, 0.0, rng.uniform(-3, 3))
        X = pose(rpy_matrix(*rpy), rng.uniform(-0.005, 0.005, 3) + np.array([0, 0, 0.007]))
        got = box.lowest_surface_z(X, x, y)
        want = _numpy_box_z(box, X, x, y)
        assert np.isfinite(got).any() and np.isinf(got).any()
        np.testing.assert_array_equal(got, want)
    assert _box_lowest_z(x[:0], y[:0], np.zeros((3, 4)), np.zeros(3, bool)).shape == (0,)


def _numpy_best_line(pts, pairs, tol, stride):
    a, b = pts[pairs[:, 0]], pts[pairs[:, 1]]
    d = b - a
    norm = np.linalg.norm(d, axis=1)
    ok = norm > 4 * tol
    if not ok.any():
        return None
    a, d = a[ok], d[ok] / norm[ok, None]
    nx, ny = -d[:, 1], d[:, 0]
    off = a[:, 0] * nx + a[:, 1] * ny
    sub = pts[::stride]
    dist = np.abs(nx[:, None] * sub[:, 0] + ny[:, None] * sub[:, 1] - off[:, None])
    best = int(np.argmax(np.count_nonzero(dist < tol, axis=1)))
    return np.abs(pts[:, 0] * nx[best] + pts[:, 1] * ny[best] - off[best]) < tol


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_line_scoring_is_the_numpy_scoring(seed):
    rng = np.random.default_rng(seed)
    # two noisy edges of an imprint and clutter, in metres
    s = rng.uniform(-0.01, 0.01, (2, 300))
    edge1 = np.stack([s[0], 0.3 * s[0] + 0.002], 1)
    edge2 = np.stack([0.004 + 0.0 * s[1], s[1]], 1)
    pts = np.concatenate([edge1, edge2, rng.uniform(-0.01, 0.01, (200, 2))])
    pts += rng.normal(0, 2e-4, pts.shape)
    pairs = rng.integers(0, len(pts), (120, 2))
    ok, inl = _score_lines(pts, pairs, 8e-4, 4)
    want = _numpy_best_line(pts, pairs, 8e-4, 4)
    assert ok and want is not None and want.sum() > 100
    np.testing.assert_array_equal(inl, want)
    same = np.zeros((5, 2), np.int64)  # every pair degenerate: no line
    assert not _score_lines(pts, same, 8e-4, 4)[0] and _numpy_best_line(pts, same, 8e-4, 4) is None


def test_nearest_grid_answers_as_the_kd_tree():
    from scipy.spatial import cKDTree

    from tacdex.perception.markers import NearestGrid

    rng = np.random.default_rng(0)
    for _ in range(60):
        n = int(rng.integers(1, 700))
        pts = rng.uniform(0, 400, (n, 2))
        near = pts[rng.integers(0, n, 200)] + rng.normal(0, 4, (200, 2))
        q = np.concatenate([near, rng.uniform(-50, 450, (100, 2))])
        gate = float(rng.uniform(2, 9))
        want = cKDTree(pts).query(q, k=1, distance_upper_bound=gate)
        got = NearestGrid(pts, gate).query(q)
        assert np.isfinite(want[0]).any() and np.isinf(want[0]).any()
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    # a point exactly one gate away is outside it, as for the tree
    pts, q = np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[3.0, 0.0], [5.0, 0.0]])
    d, j = NearestGrid(pts, 3.0).query(q)
    assert np.isinf(d).all() and (j == 2).all()


def test_neighbour_flow_is_the_sparse_product():
    from tacdex.perception.markers import MarkerTracker

    rng = np.random.default_rng(1)
    grid = np.stack(np.meshgrid(np.arange(20) * 15.0, np.arange(15) * 15.0), -1).reshape(-1, 2)
    tracker = MarkerTracker(grid + rng.normal(0, 0.5, grid.shape))
    adj = tracker._adj
    for k in range(20):
        disp, ok = rng.normal(0, 2, grid.shape), rng.random(len(grid)) < 0.7
        if k == 0:
            disp[3] = np.nan  # a NaN spreads to its neighbours, as in the product
        okf = ok.astype(np.float64)
        count = adj @ okf
        want = (adj @ (disp * okf[:, None])) / np.maximum(count, 1.0)[:, None]
        flow, got_count = tracker._neighbour_flow(disp, ok)
        np.testing.assert_array_equal(got_count, count)
        np.testing.assert_array_equal(flow, want)


def test_blob_stats_are_opencvs_statistics_and_the_bincounts():
    import cv2

    from tacdex.perception.markers import _clear_blobs, blob_stats

    rng = np.random.default_rng(2)
    hp = rng.integers(0, 60, (120, 160)).astype(np.uint8)
    hp = cv2.GaussianBlur(hp, (0, 0), 1.5)
    _, binary = cv2.threshold(hp, 30, 255, cv2.THRESH_BINARY)
    for ltype in (cv2.CV_16U, cv2.CV_32S):
        n, labels, cv_stats, _ = cv2.connectedComponentsWithStats(
            binary, connectivity=8, ltype=ltype
        )
        n_plain, plain = cv2.connectedComponents(binary, connectivity=8, ltype=ltype)
        # the labels alone are the labels the statistics route gives
        assert n_plain == n
        np.testing.assert_array_equal(plain, labels)
        stats, got = blob_stats(labels, hp, n, 29.0)
        # area and bounding box as OpenCV's statistics (row 0, the background, left zero)
        np.testing.assert_array_equal(stats[1:, 0], cv_stats[1:, cv2.CC_STAT_AREA])
        np.testing.assert_array_equal(stats[1:, 1], cv_stats[1:, cv2.CC_STAT_LEFT])
        np.testing.assert_array_equal(stats[1:, 2], cv_stats[1:, cv2.CC_STAT_TOP])
        width = stats[1:, 3] - stats[1:, 1] + 1
        height = stats[1:, 4] - stats[1:, 2] + 1
        np.testing.assert_array_equal(width, cv_stats[1:, cv2.CC_STAT_WIDTH])
        np.testing.assert_array_equal(height, cv_stats[1:, cv2.CC_STAT_HEIGHT])
        # the numpy form of the sums: bincounts over the thresholded pixels in row-major order
        xy = cv2.findNonZero(binary).reshape(-1, 2)
        flat = xy[:, 1].astype(np.intp) * binary.shape[1] + xy[:, 0]
        lab = labels.ravel().take(flat).astype(np.intp)
        weight = hp.ravel().take(flat).astype(np.float64) - 29.0
        want = [
            np.bincount(lab, weights=weight, minlength=n),
            np.bincount(lab, weights=weight * xy[:, 0].astype(np.float64), minlength=n),
            np.bincount(lab, weights=weight * xy[:, 1].astype(np.float64), minlength=n),
        ]
        assert n > 20
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)
        # clearing components: their pixels, and only theirs, leave the mask
        rejected = rng.random(n) < 0.3
        rejected[0] = False
        assert rejected.any()
        want_mask = binary.copy()
        want_mask.ravel()[flat[rejected.take(lab)]] = 0
        mask = binary.copy()
        _clear_blobs(labels, mask, np.flatnonzero(rejected), stats)
        np.testing.assert_array_equal(mask, want_mask)


def test_touching_pixels_are_the_numpy_selection():
    from tacdex.sim.sensor_model import _TOUCH_TOLERANCE, _touching

    rng = np.random.default_rng(3)
    h, w, n = 60, 80, 2000
    flat = rng.choice(h * w, n, replace=False)
    rows, cols = flat // w, flat % w
    pen_m = rng.uniform(0, 1e-3, n).astype(np.float32)
    pen_mm = pen_m * np.float32(1e3)
    skirt = rng.uniform(0, 1.0, (h, w)).astype(np.float32)
    skirt[rows[:50], cols[:50]] = pen_mm[:50]  # flat-face pixels: skirt = penetration
    k_n = np.float32(8e7)
    touch = pen_mm >= skirt.reshape(-1)[rows * w + cols] * _TOUCH_TOLERANCE
    r, c, p = _touching(rows, cols, pen_m, pen_mm, skirt, k_n)
    assert 50 <= touch.sum() < n
    np.testing.assert_array_equal(r, rows[touch])
    np.testing.assert_array_equal(c, cols[touch])
    np.testing.assert_array_equal(p, pen_m[touch] * k_n)


def test_box_penetration_pass_is_the_per_point_route():
    import cv2

    from tacdex.sim.transforms import pose, rpy_matrix

    rng = np.random.default_rng(4)
    box = Box((0.03, 0.02, 0.015))
    H, W, mpp = 160, 214, 2.12e-4
    x_m = ((np.arange(W) - (W - 1) / 2) * mpp).astype(np.float32)
    y_m = ((np.arange(H) - (H - 1) / 2) * mpp).astype(np.float32)
    for _ in range(10):
        X = pose(rpy_matrix(*rng.uniform(-0.3, 0.3, 3)), [0.0, 0.0, 0.0])
        X[2, 3] = box.lowest_offset(X[:3, :3]) - 1.5e-3  # its lowest point 1.5 mm deep
        mask = (rng.random((90, 120)) < 0.8).astype(np.uint8)
        origin, shift = (30, 40), (25, 35)
        # the route for any shape: candidates, their surface, those below the gel plane
        nz = cv2.findNonZero(mask).reshape(-1, 2)
        cr, cc = nz[:, 1].astype(np.intp) + origin[0], nz[:, 0].astype(np.intp) + origin[1]
        z = box.lowest_surface_z(X, x_m[cc], y_m[cr])
        hit = np.isfinite(z) & (z < 0)
        r, c, d = box.penetrating_pixels(X, mask, origin, x_m, y_m, shift)
        assert 100 < hit.sum() < len(hit)
        np.testing.assert_array_equal(r, cr[hit] - shift[0])
        np.testing.assert_array_equal(c, cc[hit] - shift[1])
        np.testing.assert_array_equal(d, -z[hit])


def test_strip_columns_are_the_reduceat_extremes():
    from tacdex.sim.sensor_model import _strip_columns

    rng = np.random.default_rng(5)
    rows = np.sort(rng.integers(20, 90, 500))
    cols = rng.integers(0, 200, 500)
    cuts = np.rint(np.arange(9) * (120 / 8)).astype(np.int64)
    c0, c1 = _strip_columns(rows, cols, cuts, 7)
    at = np.searchsorted(rows, np.stack([cuts[:-1] - 7, cuts[1:] + 7], 1).ravel())
    pad = np.append(cols, 0)
    lo, hi = np.minimum.reduceat(pad, at)[::2], np.maximum.reduceat(pad, at)[::2]
    empty = at[1::2] <= at[::2]
    assert empty.any() and not empty.all()
    np.testing.assert_array_equal(c0[~empty], lo[~empty])
    np.testing.assert_array_equal(c1[~empty], hi[~empty])
    assert (c1[empty] < c0[empty]).all()
