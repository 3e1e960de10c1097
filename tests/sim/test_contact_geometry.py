"""Indentation and contact geometry against closed forms and the commanded poses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.sim import Box, Cylinder, GelSlimModel, Sphere
from tacdex.sim.transforms import pose, rpy_matrix

MODEL = GelSlimModel()


def press(shape, R, depth_m, xy=(0.0, 0.0)):
    """Pose putting the shape's lowest point ``depth_m`` past the gel at lateral ``xy``."""
    return pose(R, (*xy, shape.lowest_offset(R) - depth_m))


@pytest.mark.parametrize(("radius_mm", "depth_mm"), [(5.0, 0.3), (10.0, 0.5), (20.0, 1.0)])
def test_sphere_depth_and_contact_radius(radius_mm, depth_mm):
    MODEL.reset()
    R, d = radius_mm * 1e-3, depth_mm * 1e-3
    f = MODEL.render(Sphere(R), press(Sphere(R), np.eye(3), d))
    px = MODEL.config.mm_per_px
    # Peak indentation is the press, to within the pixel grid's offset from the apex.
    assert f.depth_mm.max() == pytest.approx(depth_mm, abs=(px**2) / radius_mm + 1e-4)
    a = math.sqrt(f.contact_mask.sum() / math.pi) * px * 1e-3
    assert math.sqrt(R * d) <= a <= math.sqrt(2 * R * d)
    # Winkler gel: the force is k_n times the penetrated volume of the contact, which is the
    # spherical cap pi d^2 (R - d / 3) less the thin rim the gel's skirt keeps off the object.
    cap = math.pi * d**2 * (R - d / 3)
    ratio = f.normal_force_n / (MODEL.config.normal_stiffness_n_per_m3 * cap)
    assert 0.85 < ratio <= 1.0 + 1e-3


def test_no_contact_no_change():
    MODEL.reset()
    f = MODEL.render(Box((0.02, 0.02, 0.02)), pose(None, (0, 0, 0.0102)))
    assert not f.contact_mask.any() and not f.stick_mask.any()
    assert f.depth_mm.max() == 0.0
    np.testing.assert_array_equal(f.markers_px, f.markers_ref_px)
    np.testing.assert_array_equal(f.rgb, f.rgb_ref)
    assert f.slip_state == 0 and f.normal_force_n == 0.0
    assert np.all(np.isnan(f.contact_line))


@pytest.mark.parametrize("yaw_deg", [-60.0, 0.0, 30.0, 89.0])
@pytest.mark.parametrize("offset_mm", [(0.0, 0.0), (3.0, -2.0)])
def test_box_edge_line_is_the_commanded_edge(yaw_deg, offset_mm):
    MODEL.reset()
    box = Box((0.02, 0.03, 0.03))  # 20 mm edge along the box's x
    yaw = math.radians(yaw_deg)
    xy = np.array(offset_mm) * 1e-3
    f = MODEL.render(box, press(box, rpy_matrix(math.pi / 4, 0, yaw), 0.4e-3, xy))
    angle, offset, length = f.contact_line
    assert math.degrees(angle) == pytest.approx(yaw_deg, abs=1e-6)
    normal = np.array([-math.sin(yaw), math.cos(yaw)])
    assert offset == pytest.approx(normal @ xy, abs=1e-7)
    assert length == pytest.approx(0.02, abs=3 * MODEL.m_per_px)
    # The rendered contact region itself lies along that line: its principal axis and its
    # distance from the centre agree with the commanded edge.
    v, u = np.nonzero(f.contact_mask)
    x = (u - (MODEL.config.width_px - 1) / 2) * MODEL.m_per_px
    y = (v - (MODEL.config.height_px - 1) / 2) * MODEL.m_per_px
    pts = np.stack([x, y], 1)
    _, vec = np.linalg.eigh(np.cov(pts.T))
    axis = vec[:, 1]
    assert abs(abs(axis @ np.array([math.cos(yaw), math.sin(yaw)])) - 1) < 1e-4
    assert pts.mean(0) @ normal == pytest.approx(normal @ xy, abs=0.5 * MODEL.m_per_px)


def test_cylinder_side_line_and_width():
    MODEL.reset()
    cyl = Cylinder(radius_m=0.008, length_m=0.025)
    yaw, d = math.radians(-20.0), 0.3e-3
    f = MODEL.render(cyl, press(cyl, rpy_matrix(0, 0, yaw), d))
    assert math.degrees(f.contact_line[0]) == pytest.approx(-20.0, abs=1e-6)
    assert f.contact_line[2] == pytest.approx(0.025, abs=3 * MODEL.m_per_px)
    # Width of the contact strip: between the Hertz-like 2 sqrt(r d) and geometric 2 sqrt(2 r d).
    width = f.contact_mask.sum() * MODEL.m_per_px**2 / f.contact_line[2]
    assert 2 * math.sqrt(0.008 * d) <= width <= 2 * math.sqrt(2 * 0.008 * d)


def test_point_and_patch_contacts_are_not_lines():
    MODEL.reset()
    s = Sphere(0.01)
    assert np.all(np.isnan(MODEL.render(s, press(s, np.eye(3), 0.5e-3)).contact_line))
    MODEL.reset()
    b = Box((0.01, 0.012, 0.01))  # flat face down: a patch
    assert np.all(np.isnan(MODEL.render(b, press(b, np.eye(3), 0.3e-3)).contact_line))


def test_shading_follows_the_deformed_surface():
    """A flat face pressed in is flat: same colour as the free gel; only its rim is shaded."""
    model = GelSlimModel(MODEL.config.with_(marker_darkness=0.0))
    b = Box((0.01, 0.01, 0.01))
    f = model.render(b, press(b, np.eye(3), 0.3e-3))
    diff = np.abs(f.rgb.astype(int) - f.rgb_ref.astype(int)).sum(-1)
    gy, gx = np.gradient(f.depth_mm)
    sloped = np.hypot(gx, gy) > 1e-3
    flat_inside = f.contact_mask & ~sloped
    assert flat_inside.sum() > 1000
    assert diff[flat_inside].max() <= 1
    assert np.median(diff[sloped]) > 5
    untouched = f.depth_mm == 0
    free = untouched & np.roll(untouched, 1, 0) & np.roll(untouched, -1, 0)
    free &= np.roll(free, 1, 1) & np.roll(free, -1, 1)
    assert diff[free].max() == 0
