"""The renderer's shortcuts give the results of the plain computations they replace."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from tacdex.sim import GelSlimModel, ImageOptions, gel, gelslim3
from tacdex.sim.benchmark import BENCH_SCENARIO
from tacdex.sim.markers import FieldSampler, sample_field
from tacdex.sim.shapes import Box, _local_rays, _slab
from tacdex.sim.shear import ShearMemory
from tacdex.sim.transforms import quat_matrix, rpy_matrix


def test_windowed_pyramid_matches_whole_image():
    """Filtering only a window around the support gives the whole image's coarse blur."""
    rng = np.random.default_rng(0)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(40, 330, 2))
        r0, c0 = int(rng.integers(0, h - 10)), int(rng.integers(0, w - 10))
        r1, c1 = int(rng.integers(r0 + 5, h + 1)), int(rng.integers(c0 + 5, w + 1))
        for channels in (1, 3):
            img = np.zeros((h, w, channels), np.float32)
            img[r0:r1, c0:c1] = rng.random((r1 - r0, c1 - c0, channels))
            img = img[..., 0] if channels == 1 else img
            whole = gel._coarse_blur(img, 7.5)
            part = gel._coarse_blur(img, 7.5, (r0, r1, c0, c1))
            np.testing.assert_allclose(part, whole, rtol=0, atol=1e-6 * float(np.abs(whole).max()))


def test_band_covers_every_pixel_within_reach():
    """Every pixel within the kernel's reach of a penetrated pixel is in a band rectangle."""
    model = GelSlimModel(gelslim3())
    rng = np.random.default_rng(1)
    r = model._reach
    for _ in range(30):
        h, w = (int(v) for v in rng.integers(60, 320, 2))
        # A thick random segment of penetrated pixels, as a box edge makes.
        t = np.linspace(0, 1, 400)
        a, b = rng.uniform([0, 0], [h, w]), rng.uniform([0, 0], [h, w])
        pts = a + t[:, None] * (b - a) + rng.normal(0, 2, (400, 2))
        rows = np.clip(pts[:, 0].astype(np.intp), 0, h - 1)
        cols = np.clip(pts[:, 1].astype(np.intp), 0, w - 1)
        order = np.argsort(rows, kind="stable")  # the renderer's pixels come row by row
        rows, cols = rows[order], cols[order]
        covered = np.zeros((h, w), bool)
        for sr, sc in model._band((h, w), rows, cols):
            covered[sr, sc] = True
        near = np.zeros((h, w), bool)
        for rr, cc in zip(rows, cols, strict=True):
            near[max(rr - r, 0) : rr + r + 1, max(cc - r, 0) : cc + r + 1] = True
        assert not (near & ~covered).any()


def test_box_ray_cast_matches_slab_intersection():
    """The affine box ray cast agrees with the slab-by-slab intersection of the rays."""
    box = Box((0.03, 0.02, 0.01))
    rng = np.random.default_rng(2)
    for _ in range(20):
        R = rpy_matrix(*rng.uniform(-math.pi, math.pi, 3))
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = [*rng.uniform(-0.005, 0.005, 2), box.lowest_offset(R) - 0.001]
        x = rng.uniform(-0.02, 0.02, 2000).astype(np.float32)
        y = rng.uniform(-0.02, 0.02, 2000).astype(np.float32)
        p, d = _local_rays(X, x.astype(np.float64), y.astype(np.float64))
        lo = np.full(len(x), -np.inf)
        hi = np.full(len(x), np.inf)
        for i in range(3):
            a, b = _slab(p[i].astype(np.float64), float(d[i]), float(box.half[i]))
            lo, hi = np.maximum(lo, a), np.minimum(hi, b)
        expected = np.where(lo <= hi, lo, np.inf)
        got = box.lowest_surface_z(X, x, y)
        # Rays that graze an edge (entry ~ exit) may go either way at float32 precision.
        clear = np.abs(lo - hi) > 1e-7
        assert np.array_equal(np.isfinite(got)[clear], np.isfinite(expected)[clear])
        hit = np.isfinite(got) & np.isfinite(expected)
        assert hit.sum() > 100
        np.testing.assert_allclose(got[hit], expected[hit], rtol=0, atol=5e-8)  # float32 origins


def test_shear_memory_does_not_depend_on_pixel_order():
    """Updating the same contact with its pixels listed in another order gives the same state."""
    H, W = 40, 50
    x = (np.arange(W) - (W - 1) / 2).astype(np.float32) * 1e-4
    y = (np.arange(H) - (H - 1) / 2).astype(np.float32) * 1e-4
    rng = np.random.default_rng(3)
    idx = np.sort(rng.choice(H * W, 600, replace=False))
    p = rng.uniform(1e3, 1e5, 600).astype(np.float32)
    motion = np.eye(4)
    motion[:2, :2] = rpy_matrix(0, 0, 0.01)[:2, :2]
    motion[:2, 3] = [2e-5, -1e-5]
    a, b = ShearMemory((H, W), x, y, 1e9, 1e-8), ShearMemory((H, W), x, y, 1e9, 1e-8)
    perm = rng.permutation(600)
    carried = rng.normal(0, 1e-6, (600, 2)).astype(np.float32)
    for _ in range(3):
        ra = a.update(idx, p, 0.5, motion, carried)
        rb = b.update(idx[perm], p[perm], 0.5, motion, carried[perm])
        np.testing.assert_array_equal(ra.u_m[perm], rb.u_m)
        np.testing.assert_array_equal(ra.slip[perm], rb.slip)
        np.testing.assert_allclose(ra.force_n, rb.force_n, rtol=1e-12)


def test_field_sampler_matches_bilinear_sampling():
    """Precomputed marker cells give :func:`sample_field`'s bilinear samples."""
    rng = np.random.default_rng(4)
    pts = rng.uniform([0, 0], [427, 320], (500, 2)).astype(np.float32)
    sampler = FieldSampler(pts)
    field = rng.normal(0, 1, (120, 200, 2)).astype(np.float32)
    roi = (slice(100, 220), slice(150, 350))
    inside, values = sampler.sample(field, roi)
    local = pts[inside] - np.array([150, 100], np.float32)
    np.testing.assert_allclose(values, sample_field(field, local), rtol=0, atol=1e-6)


def test_quaternion_matrix_is_scipys():
    rng = np.random.default_rng(5)
    for q in rng.normal(size=(200, 4)):
        np.testing.assert_array_equal(quat_matrix(q), Rotation.from_quat(q).as_matrix())


def test_scratch_images_stay_zero_between_frames():
    """The renderer's internal zero buffers are zero again after every frame."""
    model = GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=0)
    for X in BENCH_SCENARIO.poses()[::10]:
        frame = model.render(BENCH_SCENARIO.shape, X, BENCH_SCENARIO.friction)
        assert not model._pen_buf.any() and not model._stack_buf.any()
    assert frame.contact_mask.any()
