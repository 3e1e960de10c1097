"""Benchmark the placement planner and the contact-state QPs; prints one JSON object.

Planner: every (start face, goal face) pair with random planar poses, default primitives and
without grasps; baseline: the brute-force enumeration of all sequences of up to 3
reorientations (:func:`tacdex.control.planner.exhaustive_plan_cost`) on the same queries.
QPs: QP1 + QP2 per setup (pull, pivot, grasp), OSQP setup + solve per call; baseline:
scipy's HiGHS LP on QP1's linear part (the same constraints) in the same run; and one
contact-state controller step (QP1 + QP2 with the solver cache: update + warm start).

Usage: python benchmarks/bench_planner.py [--queries N] [--qp-reps N] [--seed S]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np


def _stats(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e3
    return {
        "median_ms": round(float(np.median(a)), 4),
        "p95_ms": round(float(np.percentile(a, 95)), 4),
        "max_ms": round(float(a.max()), 4),
    }


def bench_planner(n_queries: int, rng: np.random.Generator) -> dict[str, object]:
    from tacdex.control.placements import Box, PlanarPose
    from tacdex.control.planner import PlannerConfig, exhaustive_plan_cost, plan

    box = Box()
    out: dict[str, object] = {}
    for label, config in (
        ("all", PlannerConfig()),
        ("no_grasp", PlannerConfig(primitives=("pivot", "pull", "push"))),
    ):
        times, base, agree = [], [], 0
        for i in range(n_queries):
            sf, gf = i % 6, (i // 6) % 6
            start = PlanarPose(*rng.uniform(-0.2, 0.2, 2), rng.uniform(-math.pi, math.pi), sf)
            goal = PlanarPose(*rng.uniform(-0.2, 0.2, 2), rng.uniform(-math.pi, math.pi), gf)
            t0 = time.perf_counter()
            p = plan(box, start, goal, config)
            times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            c = exhaustive_plan_cost(box, start, goal, 3, config)
            base.append(time.perf_counter() - t0)
            agree += int(math.isclose(c, p.cost, rel_tol=1e-9))
        out[label] = {
            "plan": _stats(times),
            "bruteforce_depth3": _stats(base),
            "speedup_vs_bruteforce_median": round(float(np.median(base) / np.median(times)), 2),
            "cost_agrees_with_bruteforce": f"{agree}/{n_queries}",
            "under_50ms_fraction": round(float(np.mean(np.asarray(times) < 0.05)), 4),
        }
    return out


def bench_qps(reps: int) -> dict[str, object]:
    from scipy.optimize import linprog

    from tacdex.control.contact_controller import ContactStateController
    from tacdex.control.contact_qp import build_qp1, solve_qp1, solve_qp2
    from tacdex.control.contact_state import ContactEstimate, PlannedContact
    from tacdex.control.setups import grasp_setup, pivot_setup, pull_setup

    out: dict[str, object] = {}
    for setup, normals in (
        (pull_setup(), {0: 3.0}),
        (pivot_setup(), {0: 1.0, 1: 2.0}),
        (grasp_setup(), {0: 3.0, 1: 3.0}),
    ):
        p = setup.system.n_palms
        t1, t2, tlp = [], [], []
        for _ in range(reps):
            t0 = time.perf_counter()
            eq = solve_qp1(setup.system, normals)
            t1.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            solve_qp2(setup.system, eq.flat, setup.limits, np.full(p, 0.01), np.full(p, 4.0), 0.02)
            t2.append(time.perf_counter() - t0)
            prob = build_qp1(setup.system, normals)
            eqm = prob.lower == prob.upper
            hi, lo = ~eqm & np.isfinite(prob.upper), ~eqm & np.isfinite(prob.lower)
            t0 = time.perf_counter()
            linprog(
                prob.q,
                A_ub=np.vstack([prob.A[hi], -prob.A[lo]]),
                b_ub=np.concatenate([prob.upper[hi], -prob.lower[lo]]),
                A_eq=prob.A[eqm],
                b_eq=prob.lower[eqm],
                bounds=(None, None),
                method="highs",
            )
            tlp.append(time.perf_counter() - t0)
        ctl = ContactStateController(setup)
        plan = [PlannedContact(0.0, 0.0, normals[j]) for j in range(p)]
        est = [ContactEstimate(0.01, 0.0, 1, normals[j]) for j in range(p)]
        tc = []
        for _ in range(reps):
            t0 = time.perf_counter()
            ctl.step(est, plan)
            tc.append(time.perf_counter() - t0)
        out[setup.name] = {
            "controller_step_cached": _stats(tc),
            "controller_ok_fraction": round(ctl.counts["ok"] / reps, 4),
            "qp1": _stats(t1),
            "qp2": _stats(t2),
            "qp1_plus_qp2_median_ms": round(1e3 * float(np.median(np.add(t1, t2))), 4),
            "highs_lp_qp1_baseline": _stats(tlp),
            "qp1_vs_highs_ratio_median": round(float(np.median(t1) / np.median(tlp)), 3),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=108, help="planner queries per config")
    parser.add_argument("--qp-reps", type=int, default=200, help="QP solves per setup")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    result = {
        "benchmark": "planner_and_contact_qps",
        "seed": args.seed,
        "planner": bench_planner(args.queries, rng),
        "qp": bench_qps(args.qp_reps),
        "planner_goal_ms": 50.0,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
