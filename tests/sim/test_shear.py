"""Stick / slip mechanics of the gel surface against closed forms and conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.sim import Box, GelSlimModel, SlipState, Sphere
from tacdex.sim.transforms import pose, rot_z, rpy_matrix

CFG = GelSlimModel().config
K_N, K_T = CFG.normal_stiffness_n_per_m3, CFG.shear_stiffness_n_per_m3


def inner_markers(f, erode_px=3):
    """Indices of markers at least ``erode_px`` inside the stick region."""
    import cv2

    stick = cv2.erode(f.stick_mask.astype(np.uint8), np.ones((2 * erode_px + 1,) * 2, np.uint8))
    uv = np.round(f.markers_ref_px).astype(int)
    return np.flatnonzero(stick[uv[:, 1], uv[:, 0]] > 0)


def test_sticking_markers_follow_translation():
    model = GelSlimModel()
    box = Box((0.012, 0.012, 0.01))
    z = box.lowest_offset(np.eye(3)) - 0.4e-3
    model.render(box, pose(None, (0, 0, z)), friction=1.0)
    slide = np.array([0.15e-3, -0.1e-3])
    f = model.render(box, pose(None, (*slide, z)), friction=1.0)
    assert f.slip_state == SlipState.STICK
    idx = inner_markers(f)
    assert len(idx) > 30
    disp = f.markers_px[idx] - f.markers_ref_px[idx]
    np.testing.assert_allclose(disp, np.broadcast_to(slide / model.m_per_px, disp.shape), atol=0.02)


def test_sticking_markers_follow_twist():
    model = GelSlimModel()
    box = Box((0.012, 0.012, 0.01))
    z = box.lowest_offset(np.eye(3)) - 0.4e-3
    model.render(box, pose(None, (0, 0, z)), friction=1.0)
    theta = math.radians(1.0)
    f = model.render(box, pose(rot_z(theta), (0, 0, z)), friction=1.0)
    idx = inner_markers(f)
    assert len(idx) > 30
    c = np.array([(CFG.width_px - 1) / 2, (CFG.height_px - 1) / 2])
    p = f.markers_ref_px[idx] - c
    Rz = rot_z(theta)[:2, :2]
    expected = p @ Rz.T - p
    np.testing.assert_allclose(f.markers_px[idx] - f.markers_ref_px[idx], expected, atol=0.02)


def sphere_twist(theta_max, n=25, mu=0.5, R=0.01, d=0.5e-3):
    model = GelSlimModel()
    s = Sphere(R)
    z = R - d
    return [
        model.render(s, pose(rot_z(theta_max * k / (n - 1)), (0, 0, z)), friction=mu)
        for k in range(n)
    ]


def test_twist_stick_radius_matches_brush_closed_form():
    """Twist theta: a ring at radius r sticks while k_t |u| <= mu k_n (d - r^2 / 2R), with
    |u| = 2 r sin(theta / 2) the chord its points travel with the object."""
    mu, R, d = 0.5, 0.01, 0.5e-3
    frames = sphere_twist(math.radians(25.0), mu=mu, R=R, d=d)
    thetas = np.linspace(0, math.radians(25.0), len(frames))
    px = CFG.m_per_px
    checked = 0
    for th, f in zip(thetas[1:], frames[1:], strict=True):
        a = K_T * 2 * math.sin(th / 2) / (mu * K_N)
        r_star = R * (-a + math.sqrt(a * a + 2 * d / R))
        r_contact = math.sqrt(f.contact_mask.sum() / math.pi) * px
        if r_star > r_contact - 2 * px:
            continue  # the whole contact still sticks
        r_stick = math.sqrt(f.stick_mask.sum() / math.pi) * px
        assert r_stick == pytest.approx(r_star, abs=1.5 * px)
        checked += 1
    assert checked >= 10


def test_stick_region_shrinks_and_partial_precedes_gross():
    mu = 0.5
    model = GelSlimModel()
    s = Sphere(0.01)
    z = 0.01 - 0.5e-3
    frames = [model.render(s, pose(None, (0.0025 * k / 39, 0, z)), friction=mu) for k in range(40)]
    stick = np.array([f.stick_mask.sum() for f in frames])
    states = np.array([f.slip_state for f in frames])
    # Once sliding starts the stick area never grows (a pixel of tolerance for the moving rim).
    assert np.all(np.diff(stick[1:]) <= 15)
    assert stick[-1] < 0.05 * frames[-1].contact_mask.sum()
    # States never go back and partial slip comes before gross slip.
    assert np.all(np.diff(states) >= 0)
    first_partial = np.argmax(states == SlipState.PARTIAL)
    first_gross = np.argmax(states == SlipState.GROSS)
    assert states[0] == SlipState.STICK and 0 < first_partial < first_gross
    # Coulomb: shear force stays below mu N, and reaches it at gross slip.
    ratio = np.array(
        [np.linalg.norm(f.tangential_force_n) / (mu * f.normal_force_n) for f in frames]
    )
    assert ratio.max() <= 1.0 + 1e-5
    assert ratio[first_gross:].min() > 0.9
    assert ratio[:first_partial].max() < ratio[first_gross]


def test_releasing_the_object_relaxes_the_gel():
    model = GelSlimModel()
    s = Sphere(0.01)
    model.render(s, pose(None, (0, 0, 0.0095)))
    model.render(s, pose(None, (0.0003, 0, 0.0095)))
    f = model.render(s, pose(None, (0.0003, 0, 0.012)))
    np.testing.assert_array_equal(f.markers_px, f.markers_ref_px)
    f2 = model.render(s, pose(None, (0.0003, 0, 0.0095)))
    # Touching down again starts from rest: no shear memory survives the release.
    assert np.abs(f2.markers_px - f2.markers_ref_px).max() == 0.0
    assert f2.slip_state == SlipState.STICK


def test_friction_sets_the_slip_onset():
    lo = sphere_twist(math.radians(3.0), mu=0.3)
    hi = sphere_twist(math.radians(3.0), mu=1.0)
    assert all(a.stick_mask.sum() <= b.stick_mask.sum() for a, b in zip(lo, hi, strict=True))
    assert lo[-1].stick_mask.sum() < hi[-1].stick_mask.sum()


def _memory(n=400, seed=0):
    """A shear memory over ``n`` random gel pixels of a 40 x 40 patch, all in contact."""
    from tacdex.sim.shear import ShearMemory

    rng = np.random.default_rng(seed)
    x = np.linspace(-2e-3, 2e-3, 40, dtype=np.float32)
    mem = ShearMemory((40, 40), x, x, K_T, 1e-8)
    idx = rng.choice(1600, n, replace=False)
    return mem, idx


def _motion(tx, ty, theta=0.0):
    X = np.eye(4)
    X[:3, :3] = rot_z(theta)
    X[:2, 3] = tx, ty
    return X


def test_tangent_stiffness_is_one_while_the_contact_sticks():
    """A sticking contact's load rises by k_t x area x the motion: the ratio's closed form."""
    mem, idx = _memory()
    p = np.full(len(idx), 1e5, np.float32)
    zero = np.zeros((len(idx), 2), np.float32)
    first = mem.update(idx, p, 1.0, np.eye(4), zero)
    assert math.isnan(first.stiffness_ratio)  # no previous contact to compare with
    r = mem.update(idx, p, 1.0, _motion(1e-5, -2e-5), zero)
    assert not r.slip.any()
    assert r.stiffness_ratio == pytest.approx(1.0, abs=1e-5)  # exact for a translation
    for motion in (_motion(0.0, 0.0, 0.004), _motion(3e-6, 1e-5, -0.002)):
        r = mem.update(idx, p, 1.0, motion, zero)
        assert not r.slip.any()
        # The reference motion is taken at the rest positions: a twist of the displaced gel
        # is off by about |u| / |x| (here ~1 %).
        assert r.stiffness_ratio == pytest.approx(1.0, abs=2e-2)
    # No tangential motion, nothing to measure.
    assert math.isnan(mem.update(idx, p, 1.0, np.eye(4), zero).stiffness_ratio)


def test_tangent_stiffness_falls_with_partial_slip_and_vanishes_in_sliding():
    """Graded pressure: rim points slip first, the ratio falls monotonically, and once
    every point slides the load no longer changes (ratio 0, Coulomb's plateau)."""
    mem, idx = _memory(seed=1)
    grid = np.linspace(-2e-3, 2e-3, 40, dtype=np.float32)  # the patch's x and y (m)
    rows, cols = np.divmod(idx, 40)
    x, y = grid[cols], grid[rows]
    p = (1e4 * (1.0 - (x**2 + y**2) / 8.1e-6)).astype(np.float32)  # ~0 at the rim
    zero = np.zeros((len(idx), 2), np.float32)
    mem.update(idx, p, 0.5, np.eye(4), zero)
    ratios, slipping = [], []
    for _ in range(60):  # u_max = mu p / k_t <= 0.2 mm: sliding everywhere by the end
        r = mem.update(idx, p, 0.5, _motion(1e-5, 0.0), zero)
        ratios.append(r.stiffness_ratio)
        slipping.append(r.slip.mean())
    ratios = np.array(ratios)
    assert ratios[0] > 0.9
    assert np.all(np.diff(ratios) <= 1e-6)
    assert slipping[-1] == 1.0 and abs(ratios[-1]) < 1e-6
    # The load's plateau is mu x the normal load.
    assert r.force_n[0] == pytest.approx(0.5 * float(p.sum(dtype=np.float64)) * 1e-8, rel=1e-4)


def test_a_sliding_edge_is_gross_slip_while_its_leading_edge_still_sticks():
    """A box edge dragged across the gel: fresh gel keeps sticking at the leading edge, so
    part of the contact stays stuck, but the shear load stops rising: gross slip."""
    mu = 0.65
    box = Box((0.03, 0.02, 0.02))
    yaw = math.radians(20.0)
    R = rpy_matrix(math.radians(45.0), 0.0, yaw)
    z = box.lowest_offset(R) - 0.6e-3
    across = np.array([-math.sin(yaw), math.cos(yaw)])
    model = GelSlimModel()
    frames = []
    for k in range(60):
        X = np.eye(4)
        X[:3, :3] = R
        X[:3, 3] = (*(0.1e-3 * k * across), z)  # 0.1 mm per frame across the edge
        frames.append(model.render(box, X, friction=mu))
    f = frames[-1]
    load = np.array([np.linalg.norm(g.tangential_force_n) for g in frames])
    stuck = np.array([g.stick_mask.sum() / g.contact_mask.sum() for g in frames[-10:]])
    # The load has stopped rising (pixel rows entering and leaving make it ripple).
    assert abs(load[-10:].mean() - load[-20:-10].mean()) < 0.02 * load[-10:].mean()
    assert stuck.min() > 0.1  # yet a stuck zone remains at the leading edge
    assert load[-1] < mu * f.normal_force_n
    assert all(g.slip_state == SlipState.GROSS for g in frames[-10:])
    states = np.array([g.slip_state for g in frames])
    first_gross = int(np.argmax(states == SlipState.GROSS))
    assert SlipState.PARTIAL in states[:first_gross]  # partial slip came first
