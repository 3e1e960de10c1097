"""Plants: the model plant's hybrid resolution and the model against pybullet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import STICK
from tacdex.control.pusher_slider.plants import ModelPlant, PybulletPlant


def test_model_plant_follows_force_form_model_when_sticking() -> None:
    m = PusherSliderModel()
    plant = ModelPlant(m, substeps=20)
    x0 = np.array([0.0, 0.0, 0.2, 0.01])
    plant.reset(x0)
    u = np.array([0.4, 0.04, 0.0])
    v_w = m.pusher_velocity_world(x0, u)
    # the plant holds the pusher velocity (world) and the model the force: equal to O(h^2)
    plant.apply(v_w, 0.003)
    assert plant.last_mode == STICK
    x_model = m.step(x0, u, 0.003, substeps=20)
    np.testing.assert_allclose(plant.state(), x_model, atol=5e-6)


def test_model_plant_separates_when_pulling_away() -> None:
    m = PusherSliderModel()
    plant = ModelPlant(m)
    plant.reset(np.zeros(4))
    plant.apply(np.array([-0.05, 0.0]), 0.1)
    np.testing.assert_allclose(plant.state()[:3], 0.0)
    assert np.linalg.norm(plant.pusher_position() - np.array([m.px - 0.005, 0.0])) < 1e-9


@pytest.mark.parametrize("v_t", [0.0, 0.01])
def test_sticking_prediction_agrees_with_pybullet_short_push(v_t: float) -> None:
    """A 0.5 s open-loop push at p_y = 0 (inside the motion cone): model vs pybullet."""
    m = PusherSliderModel()
    v = np.array([0.05, v_t])
    assert m.mode_of_velocity(0.0, v) == STICK
    mp = ModelPlant(m, substeps=10)
    with PybulletPlant() as pb:
        x0 = np.zeros(4)
        mp.reset(x0)
        pb.reset(x0)
        for _ in range(17):
            mp.apply(v, 0.03)
            pb.apply(v, 0.03)
        xm, xp = mp.state(), pb.state()
        assert pb.gap() < 1e-3  # still in contact
        forces = pb.contact_forces()
    assert forces and all(fn > 0 for fn, _ in forces)
    # same displacement within 2 mm and heading within 4 degrees; p_y kept (sticking)
    assert np.linalg.norm(xm[:2] - xp[:2]) < 2e-3
    assert abs(xm[2] - xp[2]) < math.radians(4.0)
    assert abs(xp[3] - x0[3]) < 2e-3
    assert xp[0] > 0.02  # it moved


def test_pybullet_plant_closes_its_client() -> None:
    import pybullet as p

    plant = PybulletPlant()
    cid = plant.cid
    assert p.isConnected(physicsClientId=cid)
    plant.close()
    assert not p.isConnected(physicsClientId=cid)
    plant.close()  # idempotent
