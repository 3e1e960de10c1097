"""PalmWorld: a box squeezed between two palms is static and its forces balance its weight."""

from __future__ import annotations

import numpy as np
import pytest

from tacdex.control.primitives.trajectory import frame_from_z
from tacdex.errors import ConfigError
from tacdex.sim.palm import Palm, SimPalm
from tacdex.sim.palm_world import GRAVITY_M_S2, PalmWorld, PalmWorldConfig


def _side_palm(j: int, size, press_m: float, lift_m: float) -> np.ndarray:
    s = -1.0 if j == 0 else 1.0
    X = np.eye(4)
    X[:3, :3] = frame_from_z(np.array([-s, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    X[:3, 3] = [s * (size[0] / 2 - press_m), 0.0, size[2] / 2 + lift_m]
    return X


@pytest.fixture(scope="module")
def squeezed():
    cfg = PalmWorldConfig(image_noise=False)
    world = PalmWorld(cfg)
    palms = [SimPalm(world, j) for j in range(2)]
    size = cfg.box_size_m
    for j in range(2):
        world.teleport_palm(j, _side_palm(j, size, -0.004, 0.0))
    world.step(48)
    for k in range(360):
        press = 0.0006 * min(1.0, k / 60)
        lift = 0.02 * min(1.0, max(0.0, (k - 90) / 120))
        for j, p in enumerate(palms):
            p.command(_side_palm(j, size, press, lift))
        world.step(1)
    yield world, palms
    world.close()


def test_held_box_is_static_and_forces_balance(squeezed):
    world, palms = squeezed
    import pybullet as pb

    z0 = world.box_pose()[2, 3]
    world.step(120)
    assert abs(world.box_pose()[2, 3] - z0) < 2e-4  # no slip over 0.5 s
    v, w = world.box_velocity()
    assert np.linalg.norm(v) < 2e-3 and np.linalg.norm(w) < 0.05
    assert world.table_force() == 0.0  # lifted off the table
    weight = world.config.box_mass_kg * GRAVITY_M_S2
    vertical = 0.0
    for p in palms:
        for c in pb.getContactPoints(
            p.world.palms[p.index].body, world.box, physicsClientId=world.client
        ):
            # friction on B (the box) along the lateral directions, world frame
            vertical += c[10] * c[11][2] + c[12] * c[13][2]
    assert abs(abs(vertical) - weight) < 0.05 * weight
    # normal forces of the two palms are equal and opposite (horizontal balance)
    f0, f1 = world.contact_force(0), world.contact_force(1)
    assert f0 > 1.0 and abs(f0 - f1) < 0.05 * f0


def test_palm_protocol_and_frames(squeezed):
    world, palms = squeezed
    assert all(isinstance(p, Palm) for p in palms)
    X = palms[0].pose()
    assert X.shape == (4, 4) and np.allclose(X[:3, :3] @ X[:3, :3].T, np.eye(3), atol=1e-6)
    frame = palms[0].read()
    assert frame.rgb.shape[:2] == world.config.sensor.shape
    assert frame.contact_mask.any()
    # the sensor's total force is pybullet's contact force
    assert abs(frame.normal_force_n - world.contact_force(0)) < 1e-6 * max(
        1.0, frame.normal_force_n
    )


def test_config_validation_and_randomisation():
    with pytest.raises(ConfigError):
        PalmWorldConfig(mu_object_gel=-1.0)
    with pytest.raises(ConfigError):
        PalmWorldConfig(sensor_hz=500.0)
    base = PalmWorldConfig()
    a = base.randomised(np.random.default_rng(3))
    b = base.randomised(np.random.default_rng(3))
    assert a == b
    ratio = np.array(a.box_size_m) / np.array(base.box_size_m)
    assert np.allclose(ratio, ratio[0]) and 0.8 <= ratio[0] <= 1.2
    assert 0.7 * base.mu_object_gel <= a.mu_object_gel <= 1.3 * base.mu_object_gel
