"""Stick / slip mechanics of the gel surface against closed forms and conservation laws."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.sim import Box, GelSlimModel, SlipState, Sphere
from tacdex.sim.transforms import pose, rot_z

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
