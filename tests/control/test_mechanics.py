"""Planar box mechanics: frames, wrench balance, cones, analytic Jacobians vs finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.control.mechanics import (
    Contact,
    PlanarSystem,
    angle_from_normal,
    contact_offset_jacobian,
    friction_cone_rows,
    gravity_wrench,
    is_feasible,
    net_wrench,
    palm_angle_jacobian,
    palm_normal_forces,
    sticking_margins,
    wrench_matrix,
)
from tacdex.control.setups import grasp_setup, make_setup, pivot_setup, pull_setup
from tacdex.errors import ConfigError

SETUPS = [pull_setup(), pivot_setup(), grasp_setup()]


@pytest.mark.parametrize("angle", [-2.0, -0.3, 0.0, 1.1, 3.0])
def test_contact_frame_is_right_handed_and_inverts(angle: float) -> None:
    c = Contact("c", (0.0, 0.0), angle, 0.5, "table")
    t, n = c.tangent, c.normal
    assert abs(t @ n) < 1e-12 and abs(np.linalg.norm(t) - 1) < 1e-12
    assert abs(t[0] * n[1] - t[1] * n[0] - 1.0) < 1e-12  # n is t turned by +90 deg
    assert math.isclose(math.cos(angle_from_normal(n) - angle), 1.0, abs_tol=1e-12)


@pytest.mark.parametrize("setup", SETUPS, ids=lambda s: s.name)
def test_wrench_matrix_matches_3d_cross_products(setup) -> None:
    system = setup.system
    rng = np.random.default_rng(0)
    f = rng.normal(size=2 * system.n_contacts)
    force = np.zeros(2)
    torque = 0.0
    for i, c in enumerate(system.contacts):
        fw = f[2 * i] * c.tangent + f[2 * i + 1] * c.normal
        r = np.asarray(c.point_m) - np.asarray(system.com_m)
        force += fw
        # x-z plane embedded in 3-D: our torque is minus the y component of r x f.
        torque += -np.cross([r[0], 0.0, r[1]], [fw[0], 0.0, fw[1]])[1]
    expected = np.array([force[0], force[1], torque]) + gravity_wrench(system)
    np.testing.assert_allclose(net_wrench(system, f), expected, atol=1e-12)


def test_box_resting_on_table_balances_with_half_weight_per_corner() -> None:
    m, g = 0.3, 9.81
    contacts = (
        Contact("l", (-0.05, -0.02), 0.0, 0.3, "table"),
        Contact("r", (0.05, -0.02), 0.0, 0.3, "table"),
    )
    system = PlanarSystem(contacts, m)
    f = np.array([0.0, m * g / 2, 0.0, m * g / 2])
    np.testing.assert_allclose(net_wrench(system, f), 0.0, atol=1e-12)
    assert is_feasible(system, f)
    np.testing.assert_allclose(sticking_margins(system, f), m * g / 2)
    assert not is_feasible(system, np.array([0.0, m * g, 0.0, 0.0]))  # unbalanced torque


@pytest.mark.parametrize("setup", SETUPS, ids=lambda s: s.name)
def test_palm_angle_jacobian_matches_finite_differences(setup) -> None:
    system = setup.system
    rng = np.random.default_rng(1)
    f = rng.normal(size=2 * system.n_contacts)
    jac = palm_angle_jacobian(system, f)
    h = 1e-6
    for j in range(system.n_palms):
        e = np.zeros(system.n_palms)
        e[j] = h
        fd = (
            net_wrench(system.with_palm_angles(e), f) - net_wrench(system.with_palm_angles(-e), f)
        ) / (2 * h)
        np.testing.assert_allclose(jac[:, j], fd, atol=1e-7)


@pytest.mark.parametrize("setup", SETUPS, ids=lambda s: s.name)
def test_force_and_offset_jacobians_match_finite_differences(setup) -> None:
    system = setup.system
    rng = np.random.default_rng(2)
    f = rng.normal(size=2 * system.n_contacts)
    h = 1e-6
    g = wrench_matrix(system)
    for i in range(2 * system.n_contacts):
        e = np.zeros_like(f)
        e[i] = h
        fd = (net_wrench(system, f + e) - net_wrench(system, f - e)) / (2 * h)
        np.testing.assert_allclose(g[:, i], fd, atol=1e-7)
    jac = contact_offset_jacobian(system, f)
    for i in range(system.n_contacts):
        e = np.zeros(system.n_contacts)
        e[i] = h
        fd = (net_wrench(system.with_offsets(e), f) - net_wrench(system.with_offsets(-e), f)) / (
            2 * h
        )
        np.testing.assert_allclose(jac[:, i], fd, atol=1e-7)


def test_friction_rows_agree_with_coulomb_law() -> None:
    system = pull_setup().system  # palms stick, table contacts slide along +x
    c_mat, bounds = friction_cone_rows(system)
    rng = np.random.default_rng(3)
    for _ in range(200):
        f = rng.normal(scale=2.0, size=2 * system.n_contacts)
        for i, c in enumerate(system.contacts):
            if c.mode == "slide_pos":
                f[2 * i] = -c.mu * f[2 * i + 1]  # kinetic friction opposes +t sliding
        v = c_mat @ f
        inside = bool(np.all(v >= bounds[:, 0] - 1e-12) and np.all(v <= bounds[:, 1] + 1e-12))
        truth = all(
            f[2 * i + 1] >= 0 and (c.mode != "stick" or abs(f[2 * i]) <= c.mu * f[2 * i + 1])
            for i, c in enumerate(system.contacts)
        )
        assert inside == truth


def test_pivot_geometry_keeps_the_edge_on_the_table() -> None:
    w, h, tilt = 0.09, 0.052, math.radians(30)
    system = pivot_setup(w, h, tilt_rad=tilt).system
    com = np.asarray(system.com_m)
    assert math.isclose(np.linalg.norm(com), math.hypot(w, h) / 2, rel_tol=1e-12)
    # tipping over +x: the COM of the tilted box lies at angle (atan(h/w) + tilt) from -x
    phi = math.atan2(com[1], -com[0])
    assert math.isclose(phi, math.atan2(h, w) + tilt, rel_tol=1e-12)
    rear = system.contacts[0].normal
    np.testing.assert_allclose(rear, [math.cos(tilt), -math.sin(tilt)], atol=1e-12)


def test_palm_normal_forces_sum_palm_contacts() -> None:
    system = pull_setup().system
    f = np.arange(8, dtype=float)
    assert palm_normal_forces(system, f).tolist() == [1.0 + 3.0]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mu": 0.0}, "mu"),
        ({"mu": math.nan}, "mu"),
        ({"kind": "wall"}, "kind"),
        ({"mode": "roll"}, "mode"),
        ({"palm": 0, "kind": "table"}, "palm"),
    ],
)
def test_contact_rejects_bad_fields(kwargs, field) -> None:
    args = {"name": "c", "point_m": (0.0, 0.0), "angle_rad": 0.0, "mu": 0.5, "kind": "table"}
    args.update(kwargs)
    with pytest.raises(ConfigError) as info:
        Contact(**args)
    assert info.value.field == field


def test_system_and_setup_validation() -> None:
    c = Contact("c", (0.0, 0.0), 0.0, 0.5, "palm", 1)
    with pytest.raises(ConfigError):
        PlanarSystem((c,), 0.1)  # palm 1 without palm 0
    with pytest.raises(ConfigError):
        PlanarSystem((Contact("c", (0.0, 0.0), 0.0, 0.5, "table"),), -1.0)
    with pytest.raises(ConfigError):
        make_setup("juggle")
    with pytest.raises(ConfigError):
        pivot_setup(tilt_rad=2.0)


def _pybullet_leaning_box(phi_rad: float, mu: float):
    """A box leaning on a wall, settled in pybullet; returns (mass, com, contacts) where each
    contact is (position xz, inward normal xz, force-on-box xz, other body)."""
    pb = pytest.importorskip("pybullet")
    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=cid)
        pb.setTimeStep(1 / 240, physicsClientId=cid)

        def body(mass, half, pos, quat=(0, 0, 0, 1)):
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            b = pb.createMultiBody(
                mass, shape, basePosition=pos, baseOrientation=quat, physicsClientId=cid
            )
            pb.changeDynamics(b, -1, lateralFriction=mu, physicsClientId=cid)
            return b

        table = body(0, [1, 1, 0.05], [0, 0, -0.05])
        wall = body(0, [0.05, 0.2, 0.2], [-0.05, 0, 0.2])
        w, d, h, m = 0.03, 0.06, 0.12, 0.2
        xc = w / 2 * math.cos(phi_rad) + h / 2 * math.sin(phi_rad) + 1e-4
        zc = w / 2 * math.sin(phi_rad) + h / 2 * math.cos(phi_rad) + 1e-4
        box = body(
            m, [w / 2, d / 2, h / 2], [xc, 0, zc], pb.getQuaternionFromEuler([0, -phi_rad, 0])
        )
        start = np.array(pb.getBasePositionAndOrientation(box, physicsClientId=cid)[0])
        for _ in range(480):
            pb.stepSimulation(physicsClientId=cid)
        com = np.array(pb.getBasePositionAndOrientation(box, physicsClientId=cid)[0])
        assert np.linalg.norm(com - start) < 1e-3  # it stays put: a static pose
        contacts = []
        for other in (table, wall):
            for c in pb.getContactPoints(bodyA=box, bodyB=other, physicsClientId=cid):
                n = np.array(c[7])  # on the other body, pointing at the box: inward normal
                # pybullet's friction on body A acts against its lateral directions
                f = c[9] * n - c[10] * np.array(c[11]) - c[12] * np.array(c[13])
                contacts.append((np.array(c[6])[[0, 2]], n[[0, 2]], f[[0, 2]], other == wall))
        return m, com[[0, 2]], contacts
    finally:
        pb.disconnect(cid)


@pytest.mark.parametrize("phi_deg", [20.0, 25.0])
def test_pybullet_static_contact_forces_balance_in_the_planar_model(phi_deg: float) -> None:
    """pybullet's resolved contact forces on a box leaning on a wall, mapped into our contact
    frames, must satisfy our wrench balance and friction cones; QP1 with the wall force as the
    measured palm force must find an equilibrium at least as far inside the cones."""
    mu = 0.6
    m, com, raw = _pybullet_leaning_box(math.radians(phi_deg), mu)
    assert {is_wall for *_, is_wall in raw} == {False, True}
    contacts, f = [], []
    for k, (p, n, force, is_wall) in enumerate(raw):
        kind, palm = ("palm", 0) if is_wall else ("table", -1)
        c = Contact(
            f"c{k}", (float(p[0]), float(p[1])), angle_from_normal(n), mu * mu, kind, palm
        )  # pybullet multiplies the two bodies' friction coefficients
        contacts.append(c)
        f += [float(force @ c.tangent), float(force @ c.normal)]
    system = PlanarSystem(tuple(contacts), m, com_m=(float(com[0]), float(com[1])))
    f = np.array(f)
    np.testing.assert_allclose(net_wrench(system, f), 0.0, atol=1e-4 * m * 9.81)
    assert is_feasible(system, f, tol=1e-4)
    wall_force = palm_normal_forces(system, f)[0]
    assert wall_force > 0.01  # the wall really carries load

    from tacdex.control.contact_qp import solve_qp1

    sol = solve_qp1(system, {0: wall_force})
    assert is_feasible(system, sol.flat, tol=1e-5)
    assert sol.margins.sum() >= sticking_margins(system, f).sum() - 1e-4
