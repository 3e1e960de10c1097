"""Build-then-solve QP matrices, the FOM controller, typed solver errors and the safe loop."""

from __future__ import annotations

import numpy as np
import pytest
from osqp_helpers import solve_accurately

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC
from tacdex.control.pusher_slider.fom import FOMController, default_family, learn_family
from tacdex.control.pusher_slider.loop import run_closed_loop
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import (
    DOWN,
    STICK,
    UP,
    MPCConfig,
    PusherParams,
    SliderParams,
)
from tacdex.control.pusher_slider.plants import ModelPlant
from tacdex.control.pusher_slider.qp import QPBuilder
from tacdex.control.pusher_slider.trajectories import make_reference
from tacdex.errors import InfeasibleError, SolverError


@pytest.fixture(scope="module")
def setup():
    m = PusherSliderModel()
    cfg = MPCConfig()
    ref = make_reference("eight", m, duration_s=3.0)
    return m, cfg, ref, QPBuilder(m, cfg)


def test_qp_sizes_and_structure(setup) -> None:
    _m, cfg, ref, b = setup
    N = cfg.horizon
    qp = b.build(ref.x[: N + 1], ref.u[:N], np.zeros(4), default_family(N)[0])
    assert (qp.n, qp.m) == (245, 315)  # the "245 variables, 315 constraints"
    assert np.all(qp.P.diagonal() >= 0) and qp.P.nnz == qp.n
    assert qp.A.shape == (315, 245)
    # stick: dp_y row is an equality at 0; up: the f_t - mu f_n row is an equality
    rps = b.rps
    r_dpy, r_up, r_dn = 4 + 3, 4 + 1, 4 + 2
    assert qp.l[r_dpy] == qp.u[r_dpy] == 0.0
    up = b.build(ref.x[: N + 1], ref.u[:N], np.zeros(4), [UP] + [STICK] * (N - 1))
    assert up.l[r_up] == up.u[r_up]
    assert up.l[r_dpy] == 0.0 and up.u[r_dpy] == cfg.dpy_max
    dn = b.build(ref.x[: N + 1], ref.u[:N], np.zeros(4), [DOWN] + [STICK] * (N - 1))
    assert dn.l[r_dn] == dn.u[r_dn]
    # later steps stick in both
    assert up.l[rps + r_dpy] == up.u[rps + r_dpy] == 0.0
    # only the bounds differ between schedules
    assert (up.A != qp.A).nnz == 0


def test_in_place_data_matches_rebuilt_matrix(setup) -> None:
    _m, cfg, ref, b = setup
    N = cfg.horizon
    k = 40
    Ad, Bd, _ = b.discretize(ref.x[k : k + N], ref.u[k : k + N], ref.omega_ref[k : k + N])
    data = b.a_data(Ad, Bd)
    A = b.a_matrix(data)
    qp = b.build(
        ref.x[k : k + N + 1],
        ref.u[k : k + N],
        np.zeros(4),
        [0] * N,
        omega_ref=ref.omega_ref[k : k + N],
    )
    np.testing.assert_allclose(A.toarray(), qp.A.toarray())
    # the dynamics rows encode e_{k+1} = Ad e_k + Bd du_k
    rng = np.random.default_rng(0)
    e0 = rng.normal(size=4) * 1e-3
    du = rng.normal(size=(N, 3)) * 0.05
    e = [e0]
    for j in range(N):
        e.append(Ad[j] @ e[-1] + Bd[j] @ du[j])
    z = np.concatenate([du.ravel(), np.concatenate(e[1:])])
    qp0 = b.build(
        ref.x[k : k + N + 1], ref.u[k : k + N], e0, [0] * N, omega_ref=ref.omega_ref[k : k + N]
    )
    dyn = np.concatenate([np.arange(j * b.rps, j * b.rps + 4) for j in range(N)])
    np.testing.assert_allclose((qp0.A @ z)[dyn], qp0.l[dyn], atol=1e-12)


def test_qp_solution_obeys_the_linear_model(setup) -> None:
    m, cfg, ref, b = setup
    N = cfg.horizon
    e0 = np.array([0.003, -0.004, 0.05, 0.002])
    qp = b.build(ref.x[: N + 1], ref.u[:N], e0, [0] * N)
    r = solve_accurately(qp, eps=1e-9)
    assert r.info.status == "solved"
    assert qp.violation(r.x) < 1e-6
    assert qp.objective(r.x) == pytest.approx(r.info.obj_val, rel=1e-6)
    du, _e = qp.unpack(r.x)
    u = ref.u[:N] + du
    mu = m.mu
    assert np.all(u[:, 0] >= (1 - cfg.fn_min_frac) * 0 - 1e-6)
    assert np.all(np.abs(u[:, 1]) <= mu * u[:, 0] + 1e-6)  # inside the friction cone
    np.testing.assert_allclose(du[:, 2], 0.0, atol=1e-7)  # sticking: no sliding


def test_fom_family_and_step(setup) -> None:
    m, cfg, ref, _ = setup
    fom = FOMController(m, cfg, ref)
    x = m.state_from_error(np.array([0.0, 0.002, 0.02, 0.0]), ref.x[0])
    st = fom.step(0, x)
    assert isinstance(st, ControlStep)
    assert st.schedule.shape == (cfg.horizon,)
    assert len(st.info["objectives"]) == 3
    assert st.cost == pytest.approx(min(st.info["objectives"]))
    assert np.all(np.isfinite(st.plan_u))
    st2 = fom.step(1, x)  # warm-started, matrices updated in place
    assert st2.solve_time_s > 0
    fam = learn_family(np.array([[1] * 35, [1] * 35, [2] + [0] * 34]), size=4)
    assert fam.shape == (4, 35) and np.array_equal(fam[3], [1] * 35)


def test_infeasible_solve_raises_typed_error_with_status() -> None:
    m = PusherSliderModel()
    # a pusher that must press at least half the nominal force but at most 1 mN: infeasible
    cfg = MPCConfig(horizon=8, f_n_max=1e-3)
    ref = make_reference("line", m, horizon=8, duration_s=1.0)
    fom = FOMController(m, cfg, ref)
    with pytest.raises(SolverError) as info:
        fom.step(0, ref.x[0])
    assert isinstance(info.value, InfeasibleError)
    assert info.value.status and all("infeasible" in s for s in info.value.status)
    assert info.value.problem is not None and info.value.problem.n == 8 * 7


class _Flaky(HybridMPC):
    """FOM that fails on chosen steps (to exercise the loop's fallback)."""

    name = "flaky"

    def __init__(self, model, cfg, ref, fail):
        super().__init__(model, cfg, ref)
        self.inner = FOMController(model, cfg, ref)
        self.fail = fail

    def reset(self):
        self.inner.reset()

    def step(self, k, x):
        if k in self.fail:
            raise InfeasibleError("forced", status="primal infeasible")
        return self.inner.step(k, x)


def test_loop_falls_back_to_shifted_plan_then_stops() -> None:
    m = PusherSliderModel()
    cfg = MPCConfig(horizon=5)
    ref = make_reference("line", m, horizon=5, duration_s=0.6)
    fail = set(range(3, 12))
    ctrl = _Flaky(m, cfg, ref, fail)
    run = run_closed_loop(ctrl, ModelPlant(m), m, ref, ref.x[0])
    assert run.events["solver_error"] == len(fail)
    # steps 3..6 replay the plan made at step 2 (N = 5: ages 1..4), then the pusher stops
    assert run.events["fallback_shifted_plan"] == 4
    assert run.events["fallback_stop"] == len(fail) - 4
    assert np.all(run.inputs[7:12] == 0.0)
    kinds = [e["kind"] for e in run.event_log][:5]
    assert kinds == ["fallback_shifted_plan"] * 4 + ["fallback_stop"]
    assert run.modes[12] >= 0 and np.all(run.pusher_vel[7:12] == 0.0)
    met = run.metrics()
    assert met["events"]["fallback_stop"] == 5


def test_fom_tracks_on_model_plant_short() -> None:
    m = PusherSliderModel()
    cfg = MPCConfig(horizon=20)
    ref = make_reference("eight", m, horizon=20, duration_s=2.0)
    run = run_closed_loop(FOMController(m, cfg, ref), ModelPlant(m), m, ref)
    met = run.metrics()
    assert met["rms_err_mm"] < 1.0
    assert sum(met["mode_counts"].values()) == run.inputs.shape[0]


def test_line_pusher_qp_builds_and_solves() -> None:
    m = PusherSliderModel(SliderParams(), PusherParams(kind="line"))
    cfg = MPCConfig(horizon=10)
    ref = make_reference("circle", m, horizon=10, duration_s=1.0)
    b = QPBuilder(m, cfg)
    qp = b.build(ref.x[:11], ref.u[:10], np.array([0.002, 0.002, 0.02, 0.0]), [0] * 10)
    assert qp.n == 10 * (5 + 4) and qp.m == 10 * (4 + 3 * 2 + 2)
    r = solve_accurately(qp, eps=1e-9)
    assert r.info.status == "solved" and qp.violation(r.x) < 1e-6
