"""MIQP: big-M matrices (no solver), and FOM/MIQP agreement where sticking is optimal."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from osqp_helpers import solve_accurately

from tacdex.control.pusher_slider.bnb import ModeBranchAndBound
from tacdex.control.pusher_slider.fom import FOMController, osqp_settings
from tacdex.control.pusher_slider.miqp import BNB_MODE_STEPS, MIQPController
from tacdex.control.pusher_slider.miqp_problem import build_miqp
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig, PusherParams
from tacdex.control.pusher_slider.trajectories import make_reference
from tacdex.errors import ConfigError

N = 10


@pytest.fixture(scope="module")
def setup():
    m = PusherSliderModel()
    cfg = MPCConfig(horizon=N, miqp_time_limit_s=30.0)
    ref = make_reference("line", m, horizon=N, duration_s=1.0)
    return m, cfg, ref


def _qp_solution(builder, x_nom, u_nom, e0, sched, lin):
    qp = builder.build(x_nom, u_nom, e0, sched, linearization=lin)
    r = solve_accurately(qp)
    assert r.info.status == "solved"
    return qp, r.x


def test_miqp_matrices_encode_the_mode_schedules(setup) -> None:
    m, cfg, ref = setup
    ctrl = MIQPController(m, cfg, ref, seed_with_fom=False)
    b = ctrl.builder
    e0 = np.array([0.002, 0.01, 0.2, 0.0])
    x_nom, u_nom, om, c = ctrl.window(0)
    lin = b.discretize(x_nom[:-1], u_nom, om)
    lin = (lin[0], lin[1], c)
    prob = build_miqp(b, x_nom, u_nom, e0, lin)
    assert prob.A.shape[1] == b.n + 3 * N
    assert prob.integer.sum() == 3 * N
    for sched in ([STICK] * N, [UP] + [STICK] * (N - 1), [DOWN] * 2 + [STICK] * (N - 2)):
        qp, z = _qp_solution(b, x_nom, u_nom, e0, sched, lin)
        w = prob.with_schedule(z, np.array(sched))
        # the QP optimum of a schedule is feasible for the MIQP with that schedule's binaries
        assert prob.violation(w) < 1e-6
        assert prob.objective(w) == pytest.approx(qp.objective(z), rel=1e-9)
        assert np.array_equal(prob.schedule_of(w), sched)
    # a sticking plan is not feasible with the 'up' binary (f_t is not on the cone edge)
    _, z_stick = _qp_solution(b, x_nom, u_nom, e0, [STICK] * N, lin)
    w_bad = prob.with_schedule(z_stick, np.array([UP] + [STICK] * (N - 1)))
    du0 = z_stick[:3] + u_nom[0]
    if abs(du0[1] - m.mu * du0[0]) > 1e-4:
        assert prob.violation(w_bad) > 1e-5
    # fewer mode steps: later steps are forced to stick
    short = build_miqp(b, x_nom, u_nom, e0, lin, mode_steps=3)
    assert short.integer.sum() == 9
    with pytest.raises(ConfigError):
        build_miqp(b, x_nom, u_nom, e0, lin, mode_steps=0)


@pytest.mark.parametrize("backend", ["bnb", "scip"])
def test_fom_and_miqp_agree_where_sticking_is_optimal(setup, backend: str) -> None:
    m, cfg, ref = setup
    # slightly ahead of the nominal on a straight line: the best plan just slows down
    x = m.state_from_error(np.array([0.002, 0.0, 0.0, 0.0]), ref.x[0])
    fom = FOMController(m, cfg, ref)
    fs = fom.step(0, x)
    miqp = MIQPController(m, cfg, ref, backend=backend, mode_steps=N, seed_with_fom=False)
    ms = miqp.step(0, x)
    assert ms.info["miqp_status"] in ("optimal", "gaplimit")
    assert np.all(fs.schedule == STICK)
    assert np.all(ms.schedule == STICK)
    np.testing.assert_allclose(ms.u, fs.u, atol=5e-3)
    assert ms.cost == pytest.approx(fs.cost, rel=2e-2, abs=1e-6)


def test_gurobi_backend_agrees_with_scip_when_installed() -> None:
    pytest.importorskip("gurobipy")
    m = PusherSliderModel()
    cfg = MPCConfig(horizon=8, miqp_time_limit_s=30.0)  # within the pip licence's limits
    ref = make_reference("line", m, horizon=8, duration_s=1.0)
    x = m.state_from_error(np.array([0.002, 0.0, 0.0, 0.0]), ref.x[0])
    g = MIQPController(m, cfg, ref, backend="gurobi", seed_with_fom=False).step(0, x)
    s = MIQPController(m, cfg, ref, backend="scip", seed_with_fom=False).step(0, x)
    assert np.array_equal(g.schedule, s.schedule)
    assert g.cost == pytest.approx(s.cost, rel=2e-2)


# ---------------------------------------------------------------- branch and bound


def _random_window(model, n, traj, rng):
    cfg = MPCConfig(horizon=n, miqp_gap=1e-4, miqp_bnb_node_limit=-1, miqp_bnb_time_limit_s=30.0)
    ref = make_reference(traj, model, horizon=n, duration_s=3.0)
    k = int(rng.integers(0, ref.n_run))
    e = rng.normal(size=4) * [0.01, 0.01, 0.2, 0.01]
    return cfg, ref, k, model.state_from_error(e, ref.x[k])


def _stepped_fom(rng):
    """A FOM controller on a 6-step 8-track window, stepped once at a random state: its
    config, itself, the step and state, and that step's linear window."""
    model = PusherSliderModel()
    cfg, ref, k, x = _random_window(model, 6, "eight", rng)
    fom = FOMController(model, cfg, ref)
    fom.step(k, x)
    return cfg, fom, k, x, fom.last_window


def _brute_force(ctrl, k, x):
    """Cheapest schedule QP over all 3^N schedules, each solved to 1e-10."""
    b = ctrl.builder
    x_nom, u_nom, om, c = ctrl.window(k)
    e0 = ctrl.error(k, x)
    lin = ctrl.linearize(k, e0, x_nom, u_nom, om, c)
    best = (np.inf, None)
    for sched in itertools.product((STICK, UP, DOWN), repeat=ctrl.N):
        r = solve_accurately(b.build(x_nom, u_nom, e0, list(sched), linearization=lin))
        if r.info.status == "solved" and r.info.obj_val < best[0]:
            best = (r.info.obj_val, np.array(sched))
    return best


@pytest.mark.parametrize(("pusher", "n"), [("point", 4), ("line", 3)])
def test_bnb_finds_the_brute_force_optimum(pusher: str, n: int) -> None:
    rng = np.random.default_rng(7)
    model = PusherSliderModel(pusher=PusherParams(kind=pusher))
    for traj in ("line", "eight"):
        for _ in range(2):
            cfg, ref, k, x = _random_window(model, n, traj, rng)
            ctrl = MIQPController(model, cfg, ref, backend="bnb", mode_steps=n)
            step = ctrl.step(k, x)
            opt, _ = _brute_force(ctrl, k, x)
            assert step.info["miqp_status"] == "optimal"
            # the incumbent is within the gap (+ OSQP's 1e-4 tolerance) of the optimum
            assert step.cost == pytest.approx(opt, rel=1e-3)
            # the proven bound is a true lower bound (weak duality at OSQP's multipliers)
            assert step.info["bound"] <= opt * (1 + 1e-9)


def test_bnb_agrees_with_scip() -> None:
    pytest.importorskip("pyscipopt")
    rng = np.random.default_rng(11)
    model = PusherSliderModel()
    for n, ms in ((5, 5), (8, 3)):
        for traj in ("line", "eight"):
            cfg, ref, k, x = _random_window(model, n, traj, rng)
            cfg = cfg.with_(miqp_time_limit_s=30.0)
            s = MIQPController(model, cfg, ref, backend="scip", mode_steps=ms, seed_with_fom=False)
            ss = s.step(k, x)
            bs = MIQPController(model, cfg, ref, backend="bnb", mode_steps=ms).step(k, x)
            assert ss.info["miqp_status"] in ("optimal", "gaplimit")
            assert bs.info["miqp_status"] == "optimal"
            assert bs.cost == pytest.approx(ss.cost, rel=1e-3)
            assert np.all(bs.schedule[ms:] == STICK)


def test_dual_bound_is_valid_for_any_multipliers() -> None:
    rng = np.random.default_rng(5)
    cfg, fom, k, x, w = _stepped_fom(rng)
    Ax, rhs, lo, hi = w.Ax, w.rhs, w.lo, w.hi
    b = fom.builder
    bnb = ModeBranchAndBound(b, osqp_settings(cfg))
    assert bnb.rigorous  # every unweighted variable (the p_y errors) has a box row
    bnb.solve(Ax, rhs, lo, hi, [])  # sets the matrix up
    sched = np.array([UP, STICK, DOWN, STICK, STICK, STICK])
    lvec, uvec = b.bounds(rhs, lo, hi, sched)
    qp = b.build(*fom.window(k)[:2], fom.error(k, x), sched)
    qp.l, qp.u = lvec, uvec  # the window's own bounds (measured p_y), as the B&B uses
    r = solve_accurately(qp)
    assert r.info.status == "solved"
    opt = r.info.obj_val
    # tight at the optimal multipliers, a lower bound at any others
    assert bnb.dual_bound(np.array(r.y), lvec, uvec) == pytest.approx(opt, rel=1e-6)
    for scale in (1e-3, 1.0, 1e2):
        y = rng.normal(size=b.m) * scale
        assert bnb.dual_bound(y, lvec, uvec) <= opt + 1e-12


def test_bnb_limits_return_the_incumbent_with_its_status() -> None:
    model = PusherSliderModel()
    rng = np.random.default_rng(2)
    cfg, ref, k, x = _random_window(model, 12, "eight", rng)
    fs = FOMController(model, cfg, ref).step(k, x)
    ctrl = MIQPController(model, cfg.with_(miqp_bnb_node_limit=1), ref, mode_steps=6)
    st = ctrl.step(k, x)
    assert st.info["miqp_status"] == "nodelimit"
    assert st.info["nodes"] == 1
    assert st.cost <= fs.cost * (1 + 1e-12)
    assert st.info["bound"] <= st.cost
    assert st.info["gap"] == pytest.approx((st.cost - st.info["bound"]) / st.info["bound"])
    # without the limit the search closes the gap
    full = MIQPController(model, cfg, ref, mode_steps=6).step(k, x)
    assert full.info["miqp_status"] == "optimal"
    assert full.info["gap"] <= cfg.miqp_gap
    assert full.cost <= st.cost * (1 + 1e-9)


def test_miqp_config_fields_are_validated() -> None:
    for bad in (
        dict(miqp_solver="cplex"),
        dict(miqp_mode_steps=0),
        dict(miqp_mode_steps=36),
        dict(miqp_mode_steps=2.5),
        dict(miqp_bnb_node_limit=0),
        dict(miqp_bnb_time_limit_s=0.0),
        dict(miqp_bnb_rho=-1.0),
    ):
        with pytest.raises(ConfigError):
            MPCConfig(**bad)
    m = PusherSliderModel()
    ref = make_reference("line", m, horizon=35, duration_s=2.0)
    assert MIQPController(m, MPCConfig(), ref).backend_name == "bnb"
    assert MIQPController(m, MPCConfig(), ref).mode_steps == BNB_MODE_STEPS
    assert MIQPController(m, MPCConfig(miqp_solver="scip"), ref).mode_steps == 35
    assert MIQPController(m, MPCConfig(miqp_mode_steps=7), ref, backend="scip").mode_steps == 7
    with pytest.raises(ConfigError):
        MIQPController(m, MPCConfig(), ref, backend="nope")


def test_bnb_groups_search_blocked_schedules() -> None:
    """Steps tied into groups share a mode: the optimum over those 3^groups schedules."""
    rng = np.random.default_rng(4)
    cfg, fom, k, x, w = _stepped_fom(rng)
    Ax, rhs, lo, hi = w.Ax, w.rhs, w.lo, w.hi
    b = fom.builder
    groups = np.array([0, 1, 1, 2, 2, -1])
    res = ModeBranchAndBound(b, osqp_settings(cfg)).solve(
        Ax, rhs, lo, hi, [], groups=groups, gap=1e-5
    )
    x_nom, u_nom, _, _ = fom.window(k)
    best = np.inf
    for g in itertools.product((STICK, UP, DOWN), repeat=3):
        sched = np.append(np.array(g)[groups[:-1]], STICK)
        qp = b.build(x_nom, u_nom, fom.error(k, x), sched)
        qp.l, qp.u = b.bounds(rhs, lo, hi, sched)
        r = solve_accurately(qp)
        if r.info.status == "solved":
            best = min(best, r.info.obj_val)
    assert res.status == "optimal"
    assert res.incumbent.obj == pytest.approx(best, rel=1e-3)
    s = res.incumbent.schedule
    assert s[1] == s[2] and s[3] == s[4] and s[5] == STICK


def test_bnb_without_a_finite_dual_bound_falls_back_to_the_objective() -> None:
    """A zero weight on theta leaves an unbounded dual direction: the search still works."""
    rng = np.random.default_rng(9)
    model = PusherSliderModel()
    cfg, ref, k, x = _random_window(model, 3, "eight", rng)
    cfg = cfg.with_(q_diag=(300.0, 300.0, 0.0, 0.0), qn_diag=(6000.0, 6000.0, 0.0, 0.0))
    ctrl = MIQPController(model, cfg, ref, backend="bnb", mode_steps=3)
    assert not ctrl._bnb.rigorous
    step = ctrl.step(k, x)
    opt, _ = _brute_force(ctrl, k, x)
    assert step.info["miqp_status"] == "optimal"
    assert step.cost == pytest.approx(opt, rel=2e-3)
