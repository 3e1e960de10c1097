"""MPC-MIQP: mode binaries per step, solved exactly by branch and bound (or SCIP / Gurobi).

Build-then-solve: :func:`~tacdex.control.pusher_slider.miqp_problem.build_miqp` returns a
:class:`~tacdex.control.pusher_slider.miqp_problem.MIQPProblem` (plain sparse matrices,
testable without a solver: its rows are described there); this module solves it.

Solvers (``MPCConfig.miqp_solver``):

- ``"bnb"`` (default): :class:`~tacdex.control.pusher_slider.bnb.ModeBranchAndBound`,
  a branch and bound over the per-step modes whose node relaxations are the schedule QP
  with each step's mode rows relaxed to the union of its allowed modes (OSQP,
  warm-started, one factorisation per step). The FOM family's plans are the first
  incumbents and the previous step's schedule shifted by one is tried first; nodes are
  bounded by the Lagrange dual at OSQP's multipliers (valid for inexact solves) and the
  search stops at ``miqp_gap`` (relative) with status ``"optimal"``, or at
  ``miqp_bnb_node_limit`` / ``miqp_bnb_time_limit_s`` with ``"nodelimit"`` /
  ``"timelimit"`` and the proven gap. Its feasible set is the big-M model's (the same
  schedules), so SCIP validates it (tests).
- ``"scip"``: pyscipopt on the big-M model (separable quadratic cost as epigraph
  variables), seeded with the best FOM cost as objective limit; an LP-based branch and
  bound with outer approximation of the quadratic cost, tens of ms per node here.
- ``"gurobi"``: gurobipy when installed.

``mode_steps``: the branch and bound frees the first ``BNB_MODE_STEPS = 4`` steps by
default (SCIP / Gurobi: all ``N``, as before). The reason is the relaxation, not the
solver: the convex hull of one step's three modes is nearly the box "force anywhere in
the cone and any sliding speed up to ``dpy_max``" (a plan sliding at a tenth of
``dpy_max`` is within the hull with the force anywhere in the cone), so every free step
in the relaxation lets the pusher slide "for free", and the bound closes only once nearly
all free steps are fixed. With all 35 steps free, proving a 1 % gap takes a median of
~200 nodes on the straight line and more than 3000 on most 8-track states (seconds), so
no exact method with this relaxation fits a 30 ms period; with 4 free steps it takes
13-23 nodes (median) and ~26-35 at p95, ~10-20 ms. Free modes early matter most in a
receding horizon (only the first input is applied, and the next step re-plans with the
schedule shifted); the FOM family itself varies only the first step.
"""

from __future__ import annotations

import time

import numpy as np

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC
from tacdex.control.pusher_slider.bnb import Incumbent, ModeBranchAndBound
from tacdex.control.pusher_slider.fom import FOMController, b_unpack, osqp_settings
from tacdex.control.pusher_slider.miqp_backends import (
    GurobiBackend,
    ScipBackend,
    gurobi_available,
)
from tacdex.control.pusher_slider.miqp_problem import MIQPProblem, build_miqp
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import STICK, MPCConfig
from tacdex.control.pusher_slider.trajectories import Reference
from tacdex.errors import ConfigError, InfeasibleError, SolverError

#: Free mode steps of the branch and bound when ``MPCConfig.miqp_mode_steps`` is None.
BNB_MODE_STEPS = 4


def default_mode_steps(cfg: MPCConfig, solver: str) -> int:
    """Steps with a free mode: ``cfg.miqp_mode_steps``, else the solver's default."""
    if cfg.miqp_mode_steps is not None:
        return int(cfg.miqp_mode_steps)
    return min(BNB_MODE_STEPS, cfg.horizon) if solver == "bnb" else cfg.horizon


class MIQPController(HybridMPC):
    """Hybrid MPC with mode binaries per step: branch and bound (OSQP), SCIP or Gurobi.

    Args:
        backend: ``"bnb"``, ``"scip"`` or ``"gurobi"`` (needs gurobipy); ``None`` (default)
            takes ``cfg.miqp_solver``.
        mode_steps: free modes for the first ``mode_steps`` steps, later steps stick
            (default :func:`default_mode_steps`).
        seed_with_fom: solve the FOM family first; its plans are the branch and bound's
            first incumbents, and SCIP / Gurobi get its best cost as an objective limit
            (the MIQP result is then never worse than FOM).
    """

    name = "miqp"

    def __init__(
        self,
        model: PusherSliderModel,
        cfg: MPCConfig,
        reference: Reference,
        *,
        backend: str | None = None,
        mode_steps: int | None = None,
        seed_with_fom: bool = True,
    ):
        super().__init__(model, cfg, reference)
        backend = cfg.miqp_solver if backend is None else backend
        if backend not in ("bnb", "scip", "gurobi"):
            raise ConfigError("backend", backend, "'bnb', 'scip' or 'gurobi'")
        if backend == "gurobi" and not gurobi_available():
            raise ConfigError("backend", backend, "gurobipy installed (pip install gurobipy)")
        self.backend_name = backend
        self.mode_steps = default_mode_steps(cfg, backend) if mode_steps is None else mode_steps
        if isinstance(self.mode_steps, bool) or not isinstance(self.mode_steps, int | np.integer):
            raise ConfigError("mode_steps", mode_steps, f"an integer in [1, {self.N}]")
        self.mode_steps = int(self.mode_steps)
        if not 1 <= self.mode_steps <= self.N:
            raise ConfigError("mode_steps", mode_steps, f"an integer in [1, {self.N}]")
        self.seed = FOMController(model, cfg, reference) if seed_with_fom else None
        self._backend = None
        b = self.builder
        su = np.concatenate([[1.0] * model.k, [0.3] * model.k, [0.03]])
        se = np.array([0.01, 0.01, 0.1, 0.01])
        self.scale = np.concatenate(
            [np.tile(su, self.N), np.tile(se, self.N), np.ones(3 * self.mode_steps)]
        )
        self._n_z = b.n
        self.last_problem: MIQPProblem | None = None
        self._bnb: ModeBranchAndBound | None = None
        self._groups = np.where(np.arange(self.N) < self.mode_steps, np.arange(self.N), -1)
        self._last: tuple[int, np.ndarray] | None = None  # previous step's schedule
        if backend == "bnb":
            settings = osqp_settings(cfg)
            settings["rho"] = cfg.miqp_bnb_rho
            settings["check_termination"] = 10  # nodes run in chunks of 30 iterations
            self._bnb = ModeBranchAndBound(b, settings)

    def reset(self) -> None:
        """Forget the previous plan, the seed controller's and the search's warm starts."""
        super().reset()
        if self.seed is not None:
            self.seed.reset()
        if self._bnb is not None:
            self._bnb.reset()
        self._last = None

    def build(self, k: int, x: np.ndarray) -> MIQPProblem:
        """The MIQP of step ``k`` at measured state ``x`` (no solve)."""
        x_nom, u_nom, om, c = self.window(k)
        e0 = self.error(k, x)
        lin = self.linearize(k, e0, x_nom, u_nom, om, c)
        return build_miqp(self.builder, x_nom, u_nom, e0, lin, self.mode_steps, self.cfg.big_m)

    def step(self, k: int, x: np.ndarray) -> ControlStep:
        """Solve the hybrid MPC's mixed-integer QP at step ``k`` from state ``x``."""
        if self.backend_name == "bnb":
            return self._step_bnb(k, x)
        return self._step_external(k, x)

    def _step_bnb(self, k: int, x: np.ndarray) -> ControlStep:
        t0 = time.perf_counter()
        c0 = time.thread_time()
        b, cfg = self.builder, self.cfg
        incumbents: list[Incumbent] = []
        window = None
        if self.seed is not None:
            self.seed.last_window = None
            try:
                self.seed.step(k, x)
            except SolverError:
                pass
            window = self.seed.last_window
            for i, qp in enumerate(self.seed.qps):
                sched = self.seed.family[i]
                if np.isfinite(qp.obj) and np.all(sched[self.mode_steps :] == STICK):
                    incumbents.append(Incumbent(sched.copy(), qp.x, qp.y, qp.obj, "fom_seed"))
        if window is None:
            window = self.linear_window(k, x)
        Ax, rhs, lo, hi = window.Ax, window.rhs, window.lo, window.hi
        candidates = []
        if self._last is not None and self._last[0] == k - 1:
            cand = np.append(self._last[1][1:], STICK)
            cand[self.mode_steps :] = STICK
            if not any(np.array_equal(cand, inc.schedule) for inc in incumbents):
                candidates.append(cand)
        res = self._bnb.solve(
            Ax,
            rhs,
            lo,
            hi,
            incumbents,
            groups=self._groups,
            candidates=candidates,
            gap=cfg.miqp_gap,
            node_limit=cfg.miqp_bnb_node_limit,
            time_limit_s=cfg.miqp_bnb_time_limit_s,
        )
        inc = res.incumbent
        if inc is None:
            err = InfeasibleError if res.status == "infeasible" else SolverError
            raise err(f"MIQP (branch and bound): no schedule at step {k}", status=res.status)
        du, e = b_unpack(b, inc.x)
        self.remember_plan(k, du, e)
        if self.seed is not None:  # the seed linearises about the applied plan too
            self.seed.remember_plan(k, du, e)
        self._last = (k, inc.schedule.copy())
        plan_u = window.u_nom + du
        info = {
            "miqp_status": res.status,
            "source": "fom_seed" if inc.source == "fom_seed" else "bnb",
            "gap": res.gap,
            "bound": res.bound,
            "nodes": res.nodes,
            "iterations": res.iterations,
        }
        return ControlStep(
            u=plan_u[0].copy(),
            schedule=inc.schedule.copy(),
            plan_u=plan_u,
            plan_e=e,
            cost=inc.obj,
            solve_time_s=time.perf_counter() - t0,
            solve_cpu_s=time.thread_time() - c0,
            info=info,
        )

    def _step_external(self, k: int, x: np.ndarray) -> ControlStep:
        t0 = time.perf_counter()
        c0 = time.thread_time()
        x_nom, u_nom, om, c = self.window(k)
        e0 = self.error(k, x)
        seed_step = None
        objlimit = None
        if self.seed is not None:
            try:
                seed_step = self.seed.step(k, x)
                objlimit = seed_step.cost
            except SolverError:
                seed_step = None
        lin = self.linearize(k, e0, x_nom, u_nom, om, c)
        prob = build_miqp(self.builder, x_nom, u_nom, e0, lin, self.mode_steps, self.cfg.big_m)
        self.last_problem = prob
        if self._backend is None:
            self._backend = (
                ScipBackend(prob, self.scale, self.cfg)
                if self.backend_name == "scip"
                else GurobiBackend(self.cfg)
            )
        if self.backend_name == "gurobi" or self._backend.solved_once:
            self._backend.update(prob)
        status, w, obj, info = self._backend.solve(objlimit)
        info["miqp_status"] = status
        use_seed = w is None or (seed_step is not None and obj >= seed_step.cost)
        if use_seed:
            if seed_step is None:
                err = InfeasibleError if status == "infeasible" else SolverError
                raise err(f"MIQP: no solution at step {k}", problem=prob, status=status)
            du, e = b_unpack(self.builder, self._seed_z())
            schedule = seed_step.schedule
            cost = seed_step.cost
            info["source"] = "fom_seed"
        else:
            z = w[: self._n_z]
            du, e = b_unpack(self.builder, z)
            schedule = prob.schedule_of(w)
            cost = obj
            info["source"] = self.backend_name
        self.remember_plan(k, du, e)
        plan_u = u_nom + du
        return ControlStep(
            u=plan_u[0].copy(),
            schedule=schedule,
            plan_u=plan_u,
            plan_e=e,
            cost=cost,
            solve_time_s=time.perf_counter() - t0,
            solve_cpu_s=time.thread_time() - c0,
            info=info,
        )

    def _seed_z(self) -> np.ndarray:
        seed = self.seed
        assert seed is not None
        best = int(np.argmin([q.obj for q in seed.qps]))
        return seed.qps[best].x
