"""Pusher-slider model: limit surface, linearisations vs finite differences, motion cones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.control.pusher_slider.model import SEPARATED, PusherSliderModel, rot, wrap_angle
from tacdex.control.pusher_slider.params import (
    DOWN,
    STICK,
    UP,
    MPCConfig,
    PusherParams,
    SliderParams,
    rectangle_mean_distance,
)
from tacdex.errors import ConfigError, InputError


def _fd(f, x0: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    f0 = f(x0)
    J = np.zeros((f0.size, x0.size))
    for i in range(x0.size):
        d = np.zeros_like(x0)
        d[i] = eps
        J[:, i] = (f(x0 + d) - f(x0 - d)) / (2 * eps)
    return J


@pytest.fixture(params=["point", "line"])
def model(request) -> PusherSliderModel:
    return PusherSliderModel(SliderParams(), PusherParams(kind=request.param))


def test_limit_surface_constants() -> None:
    sl = SliderParams()
    assert sl.f_max == pytest.approx(0.35 * 1.05 * 9.81)
    # mean distance of a square of side a: a (sqrt2 + ln(1 + sqrt2)) / 6
    a = 0.09
    assert rectangle_mean_distance(a, a) == pytest.approx(
        a * (math.sqrt(2) + math.log(1 + math.sqrt(2))) / 6, rel=1e-12
    )
    # a rectangle against a fine midpoint grid
    L, W = 0.12, 0.05
    g = 400
    xs = (np.arange(g) + 0.5) / g * L - L / 2
    ys = (np.arange(g) + 0.5) / g * W - W / 2
    X, Y = np.meshgrid(xs, ys)
    assert rectangle_mean_distance(L, W) == pytest.approx(np.mean(np.hypot(X, Y)), rel=1e-5)
    assert sl.c == pytest.approx(sl.m_max / sl.f_max)
    np.testing.assert_allclose(np.diag(sl.limit_surface), [2 / sl.f_max**2] * 2 + [2 / sl.m_max**2])


@pytest.mark.parametrize("seed", range(4))
def test_world_linearisation_matches_finite_differences(model: PusherSliderModel, seed) -> None:
    rng = np.random.default_rng(seed)
    x = np.array([*rng.normal(size=2) * 0.1, rng.uniform(-3, 3), rng.uniform(-0.02, 0.02)])
    u = np.concatenate(
        [
            rng.uniform(0.1, 1.0, model.k),
            rng.uniform(-0.2, 0.2, model.k),
            rng.uniform(-0.05, 0.05, 1),
        ]
    )
    A, B = model.linearize(x, u)
    np.testing.assert_allclose(A, _fd(lambda xx: model.dynamics(xx, u), x), atol=1e-7)
    np.testing.assert_allclose(B, _fd(lambda uu: model.dynamics(x, uu), u), atol=1e-7)


@pytest.mark.parametrize("seed", range(4))
def test_error_linearisation_matches_finite_differences(model: PusherSliderModel, seed) -> None:
    rng = np.random.default_rng(100 + seed)
    x_nom = np.array([0.1, -0.2, rng.uniform(-3, 3), rng.uniform(-0.01, 0.01)])
    u_nom = np.concatenate([rng.uniform(0.2, 0.5, model.k), rng.uniform(-0.1, 0.1, model.k), [0.0]])
    vb = model.body_twist(x_nom[3], u_nom)
    A, B = model.linearize_error(x_nom, u_nom)
    z4, zu = np.zeros(4), np.zeros(model.nu)

    def fe(e):
        return model.error_dynamics(e, zu, x_nom, u_nom)

    def fu(du):
        return model.error_dynamics(z4, du, x_nom, u_nom)

    np.testing.assert_allclose(fe(z4), 0.0, atol=1e-12)  # consistent nominal
    np.testing.assert_allclose(A, _fd(fe, z4), atol=1e-7)
    np.testing.assert_allclose(B, _fd(fu, zu), atol=1e-7)
    # ... and away from the nominal (linearisation about a plan)
    e = rng.normal(size=4) * [0.01, 0.01, 0.3, 0.01]
    du = rng.normal(size=model.nu) * 0.1
    args = (x_nom[None], u_nom[None], vb[None, :2], np.array([vb[2]]), np.zeros(1))

    def g(ee, dd):
        return model.error_dynamics_batch(ee[None], dd[None], *args)[0]

    np.testing.assert_allclose(g(e, du), model.error_dynamics(e, du, x_nom, u_nom), atol=1e-12)
    Ab, Bb = model.linearize_error_at_batch(
        e[None], du[None], x_nom[None], u_nom[None], np.array([vb[2]])
    )
    np.testing.assert_allclose(Ab[0], _fd(lambda ee: g(ee, du), e), atol=1e-7)
    np.testing.assert_allclose(Bb[0], _fd(lambda dd: g(e, dd), du), atol=1e-7)


def test_error_state_roundtrip_and_world_consistency() -> None:
    m = PusherSliderModel()
    x_nom = np.array([0.3, -0.1, 2.5, 0.0])
    e = np.array([0.01, -0.02, 0.3, 0.004])
    x = m.state_from_error(e, x_nom)
    np.testing.assert_allclose(m.error_state(x, x_nom), e, atol=1e-12)
    # the error of a world displacement is that displacement in the nominal frame
    d = np.array([0.02, 0.01])
    e2 = m.error_state(np.array([*(x_nom[:2] + d), x_nom[2], 0.0]), x_nom)
    np.testing.assert_allclose(e2[:2], rot(x_nom[2]).T @ d)
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_discrete_model_tracks_nonlinear_rollout() -> None:
    m = PusherSliderModel()
    x = np.array([0.0, 0.0, 0.3, 0.01])
    u = np.array([0.4, 0.05, 0.0])
    _A, B = m.linearize(x, u)
    h = 0.03
    du = np.array([0.01, -0.01, 0.002])
    x_lin = x + h * (m.dynamics(x, u) + B @ du)
    x_nl = m.step(x, u + du, h, substeps=50)
    # first-order (Euler) step: error O(h^2), a few 1e-5 against a change of ~2e-2
    assert np.max(np.abs(x_lin - x_nl)) < 1e-4 < 0.01 * np.max(np.abs(x_nl - x))


@pytest.mark.parametrize("py", [-0.03, -0.01, 0.0, 0.012, 0.035])
@pytest.mark.parametrize("mu", [0.1, 0.3, 0.8])
def test_motion_cone_edges_match_closed_form(py: float, mu: float) -> None:
    m = PusherSliderModel(SliderParams(), PusherParams(mu_pusher=mu))
    gt, gb = m.motion_cone(py)
    top, bot = m.motion_cone_edges(py)
    # numeric edges: twist images J L J^T [1, +-mu] of the friction-cone edges
    assert top[1] / top[0] == pytest.approx(gt, rel=1e-12)
    assert bot[1] / bot[0] == pytest.approx(gb, rel=1e-12)
    assert gb < gt
    # closed form written out with the contact at x_c = -a/2 (Hogan & Rodriguez)
    c2, xc = m.c**2, -0.045
    assert gt == pytest.approx((mu * c2 - xc * py + mu * xc**2) / (c2 + py**2 - mu * xc * py))
    assert gb == pytest.approx((-mu * c2 - xc * py - mu * xc**2) / (c2 + py**2 + mu * xc * py))
    # DESIGN.md's form with r_x = +a/2 is the same formula for the mirrored offset -p_y
    rx = 0.045
    gt_design = (mu * c2 - rx * (-py) + mu * rx**2) / (c2 + py**2 - mu * rx * (-py))
    assert gt == pytest.approx(gt_design)


def test_velocity_resolution_reproduces_inputs() -> None:
    m = PusherSliderModel()
    x = np.array([0.0, 0.0, 0.4, 0.01])
    gt, gb = m.motion_cone(x[3])
    # inside the cone: sticking, and the force input that made it is recovered
    u = np.array([0.5, 0.05, 0.0])
    v = m.pusher_velocity_body(x, u)
    assert gb < v[1] / v[0] < gt
    st = m.resolve_velocity(x[3], v)
    assert st.mode == STICK
    np.testing.assert_allclose(st.u, u, atol=1e-12)
    # sliding up: force on the upper edge, positive sliding
    u_up = np.array([0.5, 0.15, 0.02])
    st = m.resolve_velocity(x[3], m.pusher_velocity_body(x, u_up))
    assert st.mode == UP
    np.testing.assert_allclose(st.u, u_up, atol=1e-12)
    u_dn = np.array([0.5, -0.15, -0.03])
    st = m.resolve_velocity(x[3], m.pusher_velocity_body(x, u_dn))
    assert st.mode == DOWN
    np.testing.assert_allclose(st.u, u_dn, atol=1e-12)
    assert m.mode_of_velocity(0.0, np.array([-0.01, 0.0])) == SEPARATED


def test_bad_parameters_give_clear_errors() -> None:
    with pytest.raises(ConfigError, match="mass_kg"):
        SliderParams(mass_kg=0.0)
    with pytest.raises(ConfigError, match="mass_kg"):
        SliderParams(mass_kg=-1.0)
    with pytest.raises(ConfigError, match="mu_ground"):
        SliderParams(mu_ground=0.0)
    with pytest.raises(ConfigError, match="mu_pusher"):
        PusherParams(mu_pusher=-0.3)
    with pytest.raises(ConfigError, match="horizon"):
        MPCConfig(horizon=0)
    with pytest.raises(ConfigError, match="horizon"):
        MPCConfig(horizon=-5)
    with pytest.raises(ConfigError, match="dt"):
        MPCConfig(dt=0.0)
    with pytest.raises(ConfigError, match="width_m"):
        SliderParams(width_m=float("nan"))
    err = None
    try:
        SliderParams(mass_kg=-2.0)
    except ConfigError as exc:
        err = exc
    assert err is not None and err.field == "mass_kg" and err.value == -2.0
    with pytest.raises(InputError):
        PusherSliderModel().dynamics(np.zeros(3), np.zeros(3))
