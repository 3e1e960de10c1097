"""Contact-state QPs: matrices, closed-form equilibria, an independent LP solver, QP2 steps,
and the controller's reliability rules."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from tacdex.control.contact_controller import ContactStateController, wrap_line_angle
from tacdex.control.contact_qp import build_qp1, build_qp2, solve_qp1, solve_qp2
from tacdex.control.contact_state import ContactEstimate, PlannedContact
from tacdex.control.mechanics import (
    gravity_wrench,
    net_wrench,
    palm_angle_jacobian,
    sticking_margins,
    wrench_matrix,
)
from tacdex.control.qp_problem import QPSolverCache
from tacdex.control.setups import grasp_setup, pivot_setup, pull_setup
from tacdex.errors import InfeasibleError

G = 9.81


def test_qp1_matrices_hold_balance_and_fixed_normals() -> None:
    system = pull_setup().system
    prob = build_qp1(system, {0: 3.0})
    rows, cols = prob.rows["balance"], prob.variables["f"]
    np.testing.assert_array_equal(prob.A[rows, cols], wrench_matrix(system))
    np.testing.assert_array_equal(prob.lower[rows], -gravity_wrench(system))
    np.testing.assert_array_equal(prob.upper[rows], -gravity_wrench(system))
    fixed = prob.rows["fixed_normal"]
    np.testing.assert_array_equal(prob.A[fixed, cols], [[0, 1, 0, 1, 0, 0, 0, 0]])
    assert prob.lower[fixed].tolist() == [3.0] == prob.upper[fixed].tolist()
    assert prob.variables["alpha"].stop - prob.variables["alpha"].start == 2  # palms stick
    assert np.all(np.linalg.eigvalsh(prob.P) >= 0)


@pytest.mark.parametrize("normal", [1.0, 2.5, 6.0])
def test_qp1_grasp_shares_the_weight_equally(normal: float) -> None:
    setup = grasp_setup(mass_kg=0.1, mu_palm=0.5)
    sol = solve_qp1(setup.system, {0: normal, 1: normal})
    world_up = [sol.forces[i, 0] * c.tangent[1] for i, c in enumerate(setup.system.contacts)]
    np.testing.assert_allclose(world_up, 0.1 * G / 2, atol=1e-5)
    np.testing.assert_allclose(sol.forces[:, 1], normal, atol=1e-6)
    np.testing.assert_allclose(sol.margins, normal - 0.1 * G / 2 / 0.5, atol=1e-5)


def test_qp1_grasp_too_weak_is_infeasible() -> None:
    setup = grasp_setup(mass_kg=0.1, mu_palm=0.5)
    weak = 0.9 * 0.1 * G / (2 * 0.5)
    with pytest.raises(InfeasibleError) as info:
        solve_qp1(setup.system, {0: weak, 1: weak})
    assert info.value.problem.name == "qp1"
    assert "infeasible" in str(info.value.status)


def test_qp1_pull_threshold_matches_closed_form() -> None:
    mu_p, mu_t, m = 0.3, 0.2, 0.1
    setup = pull_setup(mass_kg=m, mu_palm=mu_p, mu_table=mu_t)
    n_star = mu_t * m * G / (mu_p - mu_t)  # palm friction just carries table friction
    sol = solve_qp1(setup.system, {0: 1.05 * n_star})
    drag = sol.forces[0, 0] + sol.forces[1, 0]  # palm tangent is -x: negative = pulling +x
    assert math.isclose(drag, -mu_t * (1.05 * n_star + m * G), rel_tol=1e-5)
    np.testing.assert_allclose(net_wrench(setup.system, sol.flat), 0.0, atol=1e-6)
    with pytest.raises(InfeasibleError):
        solve_qp1(setup.system, {0: 0.95 * n_star})


@pytest.mark.parametrize(
    "setup", [pull_setup(), pivot_setup(), grasp_setup()], ids=lambda s: s.name
)
def test_qp1_matches_an_independent_lp_solver(setup) -> None:
    prob = build_qp1(setup.system)  # free normals within the palm force limits
    sol = solve_qp1(setup.system)
    eq = prob.lower == prob.upper
    bounded_hi = ~eq & np.isfinite(prob.upper)
    bounded_lo = ~eq & np.isfinite(prob.lower)
    lp = linprog(
        prob.q,
        A_ub=np.vstack([prob.A[bounded_hi], -prob.A[bounded_lo]]),
        b_ub=np.concatenate([prob.upper[bounded_hi], -prob.lower[bounded_lo]]),
        A_eq=prob.A[eq],
        b_eq=prob.lower[eq],
        bounds=(None, None),
        method="highs",
    )
    assert lp.status == 0
    assert math.isclose(-sol.margins.sum(), lp.fun, rel_tol=1e-3, abs_tol=1e-3)
    stick = prob.meta["stick"]
    np.testing.assert_allclose(
        sol.margins, sticking_margins(setup.system, sol.flat)[stick], atol=1e-5
    )


def _equilibrium(setup, normal: float | None = None):
    """QP1 forces with every palm pressing ``normal`` (pivot: its own feasible pair)."""
    if setup.name == "pivot" and normal is None:
        return solve_qp1(setup.system, {0: 1.0, 1: 2.0})
    return solve_qp1(setup.system, dict.fromkeys(range(setup.system.n_palms), normal or 3.0))


def test_qp2_matrices_linearise_the_balance() -> None:
    setup = grasp_setup()
    eq = _equilibrium(setup, 3.0)
    prob = build_qp2(setup.system, eq.flat, setup.limits, [0.0, 0.0], [3.0, 3.0])
    rows = prob.rows["balance"]
    np.testing.assert_array_equal(prob.A[rows, prob.variables["df"]], wrench_matrix(setup.system))
    np.testing.assert_array_equal(
        prob.A[rows, prob.variables["da"]], palm_angle_jacobian(setup.system, eq.flat)
    )
    np.testing.assert_allclose(prob.upper[prob.rows["angle_step"]], setup.limits.angle_step_rad)
    np.testing.assert_allclose(prob.upper[prob.rows["normal_step"]], setup.limits.normal_step_n)


@pytest.mark.parametrize(
    "setup", [pull_setup(), pivot_setup(), grasp_setup()], ids=lambda s: s.name
)
def test_qp2_step_keeps_nonlinear_balance_to_second_order(setup) -> None:
    eq = _equilibrium(setup)
    p = setup.system.n_palms
    target = np.full(p, 10.0 * setup.limits.angle_step_rad)  # beyond the step limit
    inc = solve_qp2(setup.system, eq.flat, setup.limits, target, np.full(p, 4.0), 0.01)
    np.testing.assert_allclose(np.abs(inc.delta_angle_rad), setup.limits.angle_step_rad, rtol=1e-4)
    assert np.all(np.abs(inc.delta_normal_n) <= setup.limits.normal_step_n + 1e-6)
    df = inc.delta_forces.reshape(-1)
    linear = (
        wrench_matrix(setup.system) @ df
        + palm_angle_jacobian(setup.system, eq.flat) @ inc.delta_angle_rad
    )
    np.testing.assert_allclose(linear, -net_wrench(setup.system, eq.flat), atol=1e-6)
    after = setup.system.with_palm_angles(inc.delta_angle_rad)
    f1 = eq.flat + df
    residual = np.abs(net_wrench(after, f1)).max()
    # What is left is second order: da * |df| (frame rotation acting on the increment) and
    # da^2 * |f0| (curvature of the rotation), with lever arms below 1 m.
    da = np.abs(inc.delta_angle_rad).max()
    bound = 2.0 * (da * np.abs(df).sum() + da**2 * np.abs(eq.flat).sum())
    assert residual <= bound
    half = np.abs(
        net_wrench(setup.system.with_palm_angles(inc.delta_angle_rad / 2), eq.flat + df / 2)
    ).max()
    assert half < 0.3 * residual  # shrinking the step by 2 shrinks the remainder by ~4
    stick = [i for i, c in enumerate(setup.system.contacts) if c.mode == "stick"]
    assert np.all(sticking_margins(after, f1)[stick] >= 0.01 - bound)


def test_qp2_squeezes_towards_the_normal_target_within_the_step() -> None:
    setup = grasp_setup()
    eq = _equilibrium(setup, 3.0)
    small = solve_qp2(setup.system, eq.flat, setup.limits, [0.0, 0.0], [3.5, 3.5])
    np.testing.assert_allclose(small.delta_normal_n, 0.5, atol=0.02)
    big = solve_qp2(setup.system, eq.flat, setup.limits, [0.0, 0.0], [9.0, 9.0])
    np.testing.assert_allclose(big.delta_normal_n, setup.limits.normal_step_n, atol=1e-5)
    np.testing.assert_allclose(big.press_delta_m, setup.limits.normal_step_n / 300.0, atol=1e-7)


def test_qp2_margin_out_of_reach_is_infeasible() -> None:
    setup = grasp_setup()
    eq = _equilibrium(setup, 1.0)
    with pytest.raises(InfeasibleError):  # margin 5 N needs > 2 N of extra squeeze
        solve_qp2(setup.system, eq.flat, setup.limits, [0.0, 0.0], [1.0, 1.0], 5.0)


def _estimates(n: int, angle: float = 0.0, slip: int = 1, force: float = 3.0):
    return [ContactEstimate(angle, 0.0, slip, force) for _ in range(n)]


def test_controller_reangles_against_unplanned_rotation_and_squeezes_on_slip() -> None:
    ctl = ContactStateController(grasp_setup())
    plan = [PlannedContact(0.0, 0.0, 3.0)] * 2
    cmd = ctl.step(_estimates(2, angle=math.radians(2.0)), plan)
    assert cmd.status == "ok"
    assert np.all(cmd.delta_angle_rad < -math.radians(1.5))
    assert np.all(np.abs(cmd.delta_normal_n) < 0.1)
    slip = ctl.step(_estimates(2, slip=2), plan)
    assert slip.status == "ok" and np.all(slip.delta_normal_n > 1.5)
    assert ctl.counts["slip"] == 1 and ctl.counts["ok"] == 2


def test_controller_holds_on_lost_contact_and_falls_back_when_infeasible() -> None:
    ctl = ContactStateController(grasp_setup())
    plan = [PlannedContact(0.0, 0.0, 3.0)] * 2
    first = ctl.step(_estimates(2, angle=0.01), plan)
    lost = ctl.step([ContactEstimate.lost(), _estimates(1)[0]], plan)
    assert lost.status == "hold" and not np.any(lost.delta_normal_n)
    nan = ctl.step([ContactEstimate(math.nan, 0.0, 1, 3.0)] * 2, plan)
    assert nan.status == "hold"
    weak = ctl.step(_estimates(2, force=0.1), plan)  # cannot hold the box: QP1 infeasible
    assert weak.status == "fallback"
    np.testing.assert_array_equal(weak.delta_angle_rad, first.delta_angle_rad)
    assert ctl.counts == {"ok": 1, "hold": 2, "fallback": 1, "slip": 0}
    assert [e["event"] for e in ctl.events] == ["hold", "hold", "fallback"]


def test_wrap_line_angle_is_modulo_pi() -> None:
    for a in np.linspace(-3 * math.pi, 3 * math.pi, 37):
        w = wrap_line_angle(a)
        assert -math.pi / 2 <= w < math.pi / 2
        assert math.isclose(math.sin(2 * (w - a)), 0.0, abs_tol=1e-9)


def test_solver_cache_gives_the_same_solutions_as_fresh_solves() -> None:
    setup = grasp_setup()
    cache = QPSolverCache()
    rng = np.random.default_rng(4)
    for k in range(12):
        n = float(rng.uniform(1.5, 6.0)) if k != 5 else 0.2  # k = 5 is infeasible
        normals = {0: n, 1: n}
        if k == 5:
            with pytest.raises(InfeasibleError):
                solve_qp1(setup.system, normals, cache=cache)
            continue
        fresh, cached = (
            solve_qp1(setup.system, normals),
            solve_qp1(setup.system, normals, cache=cache),
        )
        np.testing.assert_allclose(cached.forces, fresh.forces, atol=1e-6)
        target = rng.uniform(-0.05, 0.05, 2)
        a = solve_qp2(setup.system, fresh.flat, setup.limits, target, [4.0, 4.0], 0.02)
        b = solve_qp2(setup.system, fresh.flat, setup.limits, target, [4.0, 4.0], 0.02, cache=cache)
        np.testing.assert_allclose(b.delta_angle_rad, a.delta_angle_rad, atol=1e-6)
        np.testing.assert_allclose(b.delta_normal_n, a.delta_normal_n, atol=1e-5)
    assert len(cache) == 2  # one solver per problem (qp1, qp2)


def test_controller_assumes_the_planned_force_when_none_is_estimated() -> None:
    setup = grasp_setup()
    plan = [PlannedContact(0.0, 0.0, 3.0)] * 2
    a = ContactStateController(setup).step([ContactEstimate(0.01, 0.0, 1, math.nan)] * 2, plan)
    b = ContactStateController(setup).step([ContactEstimate(0.01, 0.0, 1, 3.0)] * 2, plan)
    assert a.status == "ok"
    np.testing.assert_allclose(a.delta_angle_rad, b.delta_angle_rad, atol=1e-6)
    np.testing.assert_allclose(a.delta_normal_n, b.delta_normal_n, atol=1e-5)


def test_controller_closes_on_rendered_frames_through_perception() -> None:
    """Simulated GelSlim frames of a box edge pressed at yaw 0.06 rad (planned: 0) go through
    the OpenCV estimator; the controller re-angles both palms against the seen rotation and
    holds when a palm sees nothing (its reference image)."""
    sim = pytest.importorskip("tacdex.sim")
    from tacdex.perception.estimator import OpenCVEstimator

    yaw = 0.06
    press = sim.ScriptedPress(
        object="box",
        size_mm=(30.0, 20.0, 20.0),
        rpy_rad=(math.pi / 4, 0.0, yaw),
        press_m=0.5e-3,
        frames=2,
    )
    frame = sim.render_scripted(press, config=sim.gelslim3(), options=sim.ImageOptions(), seed=0)[
        -1
    ]
    seen = ContactEstimate.from_perception(OpenCVEstimator().estimate(frame), 3.0)
    truth = ContactEstimate.from_frame_truth(frame)
    assert seen.valid and abs(seen.angle_rad - truth.angle_rad) < math.radians(1.0)
    ctl = ContactStateController(grasp_setup())
    plan = [PlannedContact(0.0, seen.offset_m, 3.0)] * 2
    cmd = ctl.step([seen, seen], plan)
    assert cmd.status == "ok"
    np.testing.assert_allclose(cmd.delta_angle_rad, -seen.angle_rad, atol=2e-3)
    blank = OpenCVEstimator().estimate_images(frame.rgb_ref, frame.rgb_ref, frame.mm_per_px)
    lost = ContactEstimate.from_perception(blank, 3.0)
    assert not lost.valid
    assert ctl.step([seen, lost], plan).status == "hold"


def test_pivot_contact_model_has_an_equilibrium_all_along_the_rotation() -> None:
    """The two-palm pivot of the primitives (rear and top palm, sticking pivot edge) can
    hold the box at every tilt from flat to 90 deg within the 15 N palm limit."""
    from tacdex.control.mechanics import is_feasible

    for deg in range(0, 91, 15):
        setup = pivot_setup(tilt_rad=math.radians(deg), mu_table=0.5)
        sol = solve_qp1(setup.system)
        assert is_feasible(setup.system, sol.flat, tol=1e-5)
        assert np.all(sol.forces[:2, 1] <= setup.limits.normal_force_max_n + 1e-6)
        assert sol.margins.sum() > 1.0  # well inside the cones, not on their edge
