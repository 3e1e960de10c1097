"""Photometric indentation maps against the simulator's depth, and the Poisson integration
against closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.errors import ConfigError, InputError
from tacdex.perception.indentation import (
    N_TERMS,
    GradientModel,
    IndentationEstimator,
    fit_gradient_model,
    integrate_slopes,
    touches_border,
)
from tacdex.sim.config import ImageOptions, gelslim3
from tacdex.sim.scripted import ScriptedPress
from tacdex.sim.sensor_model import GelSlimModel


def _press(sc: ScriptedPress, seed: int = 77):
    model = GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=seed)
    return model.render(sc.shape, sc.poses()[-1], sc.friction)


@pytest.fixture(scope="module")
def estimator():
    return IndentationEstimator.calibrated(seed=0)  # simulated ball presses


@pytest.mark.parametrize(("sigma", "tol"), [(9.0, 0.005), (4.0, 0.015)])
def test_integration_of_a_bump_from_its_analytic_slopes(sigma, tol):
    # a Gaussian bump, zero on the border to 1e-4 of its peak, from its exact derivatives
    v, u = np.mgrid[0:80, 0:100].astype(float)
    a = 5.0
    z = a * np.exp(-((u - 50) ** 2 + (v - 40) ** 2) / (2 * sigma**2))
    du, dv = -(u - 50) / sigma**2 * z, -(v - 40) / sigma**2 * z
    got = integrate_slopes(du, dv)
    assert np.abs(got - z).max() < tol * a  # the sharper bump carries more discretisation
    np.testing.assert_array_equal(integrate_slopes(0 * du, 0 * dv), 0 * z)  # flat is flat
    with pytest.raises(InputError, match="slope maps"):
        integrate_slopes(du, dv[:-1])


def test_a_ridge_running_off_the_image_needs_the_free_boundary():
    # a ridge across the whole width (a long cylinder or box edge leaving the image): its
    # height is not zero on the left and right borders
    v, u = np.mgrid[0:80, 0:100].astype(float)
    a, sigma = 1.0, 6.0
    z = a * np.exp(-((v - 40) ** 2) / (2 * sigma**2)) + 0 * u
    du, dv = np.zeros_like(z), -(v - 40) / sigma**2 * z
    assert touches_border(du, dv)
    free = integrate_slopes(du, dv, "free")
    assert np.abs((free - np.median(free)) - (z - np.median(z))).max() < 0.02 * a
    assert np.abs(integrate_slopes(du, dv, "zero") - z).max() > 0.2 * a  # pinned ends sag
    bump = a * np.exp(-((u - 50) ** 2 + (v - 40) ** 2) / (2 * sigma**2))
    assert not touches_border(-(u - 50) / sigma**2 * bump, -(v - 40) / sigma**2 * bump)
    with pytest.raises(ConfigError, match="boundary"):
        integrate_slopes(du, dv, "periodic")


def test_depth_of_held_out_presses_matches_the_simulator(estimator):
    cases = {
        # shape: (press, least correlation with the true map, largest relative peak error)
        "sphere": (
            ScriptedPress("sphere", (11.0,), (0, 0, 0), offset_m=(0.002, 0.001), press_m=0.55e-3),
            0.99,
            0.15,
        ),
        "box edge": (
            ScriptedPress("box", (30.0, 20.0, 20.0), (math.pi / 4, 0.0, 0.5), press_m=0.5e-3),
            0.95,
            0.30,
        ),
        "cylinder": (
            ScriptedPress("cylinder", (10.0, 40.0), (0, 0, 0.3), press_m=0.6e-3),
            0.99,
            0.15,
        ),
    }
    for name, (sc, min_corr, peak_tol) in cases.items():
        f = _press(sc)
        depth = estimator.estimate(f.rgb, f.rgb_ref, f.mm_per_px)
        assert depth.shape == f.depth_mm.shape and depth.dtype == np.float32
        assert depth.min() >= 0.0
        corr = np.corrcoef(depth.ravel(), f.depth_mm.ravel())[0, 1]
        assert corr >= min_corr, name
        assert abs(depth.max() - f.depth_mm.max()) <= peak_tol * f.depth_mm.max(), name


def _lifted(seed: int = 3):
    sc = ScriptedPress("sphere", (11.0,), (0, 0, 0), press_m=0.5e-3)
    X = sc.poses()[-1].copy()
    X[2, 3] += 0.01  # 10 mm off the gel
    return GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=seed).render(sc.shape, X)


def test_no_contact_gives_a_flat_gel(estimator):
    f = _lifted()
    assert f.depth_mm.max() == 0.0
    assert estimator.estimate(f.rgb, f.rgb_ref, f.mm_per_px).max() < 0.03  # mm: the noise


def test_model_round_trip_and_bad_input(tmp_path, estimator):
    path = estimator.model.save(tmp_path / "gel.npz")
    back = GradientModel.load(path)
    np.testing.assert_array_equal(back.coef, estimator.model.coef)
    with pytest.raises(ConfigError, match="coef"):
        GradientModel(np.zeros((N_TERMS - 1, 2)))
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(InputError, match="gradient model"):
        GradientModel.load(tmp_path / "bad.npz")
    f = _press(ScriptedPress("sphere", (11.0,), (0, 0, 0), press_m=0.5e-3))
    with pytest.raises(InputError, match="reference"):
        estimator.estimate(f.rgb, f.rgb_ref[:-8], f.mm_per_px)
    with pytest.raises(InputError, match="mm_per_px"):
        estimator.estimate(f.rgb, f.rgb_ref, -1.0)
    with pytest.raises(InputError, match="indentation"):
        fit_gradient_model([_lifted()])  # nothing pressed: nothing to calibrate on
