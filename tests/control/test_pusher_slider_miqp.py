"""MIQP: big-M matrices (no solver), and FOM/MIQP agreement where sticking is optimal."""

from __future__ import annotations

import numpy as np
import osqp
import pytest

from tacdex.control.pusher_slider.fom import FOMController
from tacdex.control.pusher_slider.miqp import MIQPController, build_miqp
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig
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
    s = osqp.OSQP()
    s.setup(
        qp.P,
        qp.q,
        qp.A,
        qp.l,
        qp.u,
        verbose=False,
        eps_abs=1e-10,
        eps_rel=1e-10,
        max_iter=200000,
        polishing=True,
    )
    r = s.solve(raise_error=False)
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


def test_fom_and_miqp_agree_where_sticking_is_optimal(setup) -> None:
    m, cfg, ref = setup
    # slightly ahead of the nominal on a straight line: the best plan just slows down
    x = m.state_from_error(np.array([0.002, 0.0, 0.0, 0.0]), ref.x[0])
    fom = FOMController(m, cfg, ref)
    fs = fom.step(0, x)
    miqp = MIQPController(m, cfg, ref, seed_with_fom=False)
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
