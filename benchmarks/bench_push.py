"""Pusher-slider hybrid MPC benchmark: tracking errors and controller step times.

Prints one JSON object:

- ``osqp_single_qp``: OSQP solving one warm-started QP of the MPC's size (245 variables,
  315 constraints) in this very run, as the yardstick for the controllers' step times;
- ``runs``: closed loops on the pybullet plant (h = 0.03 s, N = 35): the straight line at
  0.05 m/s from x0 = [0, 0.05 m, 30 deg, 0] and the 8-track at 0.05 m/s, for FOM, LMS and
  MIQP, with their tracking errors and step-time medians / p95 (wall and thread CPU time);
  MIQP runs also give the per-step solver statuses and the branch and bound's node counts;
- ``goals``: each of the issue's goals with the measured figure and whether it is met.

Usage: ``python benchmarks/bench_push.py [--quick] [--controllers fom,lms,miqp]
[--miqp-solver bnb|scip|gurobi]``. The MIQP uses ``MPCConfig.miqp_solver`` (the branch and
bound by default); ``--quick`` shortens the MIQP 8-track run to 8 s when the solver is SCIP
or Gurobi (a full lap takes ~20 min with SCIP).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np


def osqp_single_qp(repeats: int = 400) -> dict:
    """Warm-started OSQP solves of one MPC QP (small changes of the initial error)."""
    from tacdex.control.pusher_slider.fom import ScheduleQP, osqp_settings
    from tacdex.control.pusher_slider.model import PusherSliderModel
    from tacdex.control.pusher_slider.params import MPCConfig
    from tacdex.control.pusher_slider.qp import QPBuilder
    from tacdex.control.pusher_slider.trajectories import make_reference

    m = PusherSliderModel()
    cfg = MPCConfig()
    ref = make_reference("eight", m)
    b = QPBuilder(m, cfg)
    N = cfg.horizon
    k = 100
    x_nom, u_nom, om = ref.x[k : k + N + 1], ref.u[k : k + N], ref.omega_ref[k : k + N]
    Ad, Bd, c = b.discretize(x_nom[:-1], u_nom, om)
    Ax = b.a_data(Ad, Bd)
    lo, hi = b.mode_bound_tables(u_nom, x_nom[1:, 3], 0.0)
    qp = ScheduleQP(b, osqp_settings(cfg))
    rng = np.random.default_rng(0)
    e = np.array([0.002, 0.002, 0.02, 0.001])
    wall, cpu, iters = [], [], []
    sched = np.zeros(N, dtype=np.int64)
    for i in range(repeats + 20):
        e = 0.9 * e + rng.normal(size=4) * [2e-4, 2e-4, 2e-3, 1e-4]
        rhs = b.dynamics_rhs(Ad[0], e, c)
        lvec, uvec = b.bounds(rhs, lo, hi, sched)
        t0, c0 = time.perf_counter(), time.thread_time()
        ok = qp.solve(Ax, False, lvec, uvec)
        t1, c1 = time.perf_counter(), time.thread_time()
        if i >= 20 and ok:
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
            iters.append(qp.iters)
    return {
        "n_variables": b.n,
        "n_constraints": b.m,
        "solves": len(wall),
        "ms_median": float(np.median(wall) * 1e3),
        "ms_p95": float(np.percentile(wall, 95) * 1e3),
        "cpu_ms_median": float(np.median(cpu) * 1e3),
        "iterations_median": float(np.median(iters)),
    }


def run_miqp(task) -> dict:
    """A closed MIQP loop (as ``run_task``) that also records each step's solver figures.

    Adds ``bnb_nodes_median`` / ``_p95`` / ``_max`` (relaxations solved per step) and
    ``gap_p95`` (the proven relative gap; 0 where closed) to the metrics.
    """
    from tacdex.control.pusher_slider.loop import run_closed_loop
    from tacdex.control.pusher_slider.runner import (
        make_controller,
        make_model,
        make_plant,
        make_task_reference,
    )

    model = make_model(task)
    ref = make_task_reference(task, model)
    ctrl = make_controller(task, model, ref)
    nodes: list[float] = []
    gaps: list[float] = []

    def on_step(k, x, step):
        if step is not None:
            nodes.append(float(step.info.get("nodes", np.nan)))
            gaps.append(float(step.info.get("gap", np.nan)))

    plant = make_plant(task)
    try:
        x0 = ref.x0 if task.x0 is None else np.asarray(task.x0, dtype=float)
        run = run_closed_loop(ctrl, plant, model, ref, x0, on_step=on_step)
    finally:
        plant.close()
    met = {"controller": "miqp", "trajectory": task.trajectory, **run.metrics()}
    met["miqp_solver"] = ctrl.backend_name
    met["miqp_mode_steps"] = ctrl.mode_steps
    n = np.asarray(nodes)
    g = np.asarray(gaps)
    if n.size and np.all(np.isfinite(n)):
        met.update(
            bnb_nodes_median=float(np.median(n)),
            bnb_nodes_p95=float(np.percentile(n, 95)),
            bnb_nodes_max=float(n.max()),
        )
    if g.size and np.all(np.isfinite(g)):
        met["gap_p95"] = float(np.percentile(g, 95))
    return met


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--controllers", default="fom,lms,miqp")
    ap.add_argument("--plant", default="pybullet", choices=("pybullet", "model"))
    ap.add_argument("--miqp-solver", default=None, choices=("bnb", "scip", "gurobi"))
    args = ap.parse_args(argv)
    from tacdex.control.pusher_slider.params import MPCConfig
    from tacdex.control.pusher_slider.runner import Task, run_task

    ctrls = args.controllers.split(",")
    out: dict = {
        "machine": {
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average_start": list(os.getloadavg()),
        },
        "osqp_single_qp": osqp_single_qp(),
        "runs": {},
    }
    cfg = MPCConfig() if args.miqp_solver is None else MPCConfig(miqp_solver=args.miqp_solver)
    solver = cfg.miqp_solver
    for ctrl in ctrls:
        for traj in ("line", "eight"):
            short = args.quick and ctrl == "miqp" and traj == "eight" and solver != "bnb"
            task = Task(
                ctrl,
                traj,
                plant=args.plant,
                cfg=cfg,
                duration_s=8.0 if short else None,
                miqp_backend=solver,
            )
            t0 = time.perf_counter()
            met = run_miqp(task) if ctrl == "miqp" else run_task(task)[1]
            met["wall_s"] = time.perf_counter() - t0
            out["runs"][f"{ctrl}_{traj}"] = met
            print(
                f"{ctrl} {traj}: rms {met['rms_err_mm']:.2f} mm, "
                f"median {met['solve_ms_median']:.2f} ms",
                file=sys.stderr,
            )
    base = out["osqp_single_qp"]["ms_median"]
    for met in out["runs"].values():
        met["median_over_single_qp"] = met["solve_ms_median"] / base
    r = out["runs"]
    goals = []

    def goal(name, key, value, limit, op):
        if value is None:
            return
        ok = value <= limit if op == "<=" else value < limit
        goals.append({"goal": name, "measured": value, "limit": limit, "met": bool(ok), "run": key})

    for c in ("fom", "miqp"):
        if f"{c}_line" in r:
            goal(
                f"{c} line lateral error at 3 s <= 2 mm",
                f"{c}_line",
                r[f"{c}_line"]["lateral_err_at_3s_mm"],
                2.0,
                "<=",
            )
    for c in ("fom", "lms", "miqp"):
        key = f"{c}_eight"
        if key in r:
            goal(f"{c} 8-track rms <= 3 mm", key, r[key]["rms_err_mm"], 3.0, "<=")
    if "fom_eight" in r:
        goal(
            "fom median step <= 1.5 ms (8-track)",
            "fom_eight",
            r["fom_eight"]["solve_ms_median"],
            1.5,
            "<=",
        )
    if "lms_eight" in r:
        goal(
            "lms median step <= 0.7 ms (8-track)",
            "lms_eight",
            r["lms_eight"]["solve_ms_median"],
            0.7,
            "<=",
        )
    for traj in ("line", "eight"):
        if f"miqp_{traj}" in r:
            goal(
                f"miqp p95 step < 30 ms ({traj})",
                f"miqp_{traj}",
                r[f"miqp_{traj}"]["solve_ms_p95"],
                30.0,
                "<",
            )
    out["goals"] = goals
    out["machine"]["load_average_end"] = list(os.getloadavg())
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
