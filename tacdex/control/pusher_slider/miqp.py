"""MPC-MIQP: mode binaries per step, solved exactly by branch and bound (or SCIP / Gurobi).

Build-then-solve: :func:`build_miqp` returns a :class:`MIQPProblem` (plain sparse
matrices, testable without a solver) over ``w = [z, delta]``: the QP variables ``z`` of
:mod:`~tacdex.control.pusher_slider.qp` and one-hot mode binaries ``delta[k] = (stick,
up, down)`` for each of the first ``mode_steps`` steps (later steps stick). Per step and
contact point the mode rows are

- ``f_t - mu f_n <= 0`` and ``f_t - mu f_n >= -M (1 - delta_up)``,
- ``-f_t - mu f_n <= 0`` and ``-f_t - mu f_n >= -M (1 - delta_down)``,
- ``dp_y <= dpy_max delta_up`` and ``-dp_y <= dpy_max delta_down``,
- ``sum(delta[k]) = 1``,

with the tight ``M = 2 mu f_n_max`` (``-f_t - mu f_n >= -2 mu f_n`` inside the cone).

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
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC
from tacdex.control.pusher_slider.bnb import Incumbent, ModeBranchAndBound
from tacdex.control.pusher_slider.fom import FOMController, b_unpack, osqp_settings
from tacdex.control.pusher_slider.miqp_backends import (
    GurobiBackend,
    ScipBackend,
    gurobi_available,
)
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig
from tacdex.control.pusher_slider.qp import INF, QPBuilder
from tacdex.control.pusher_slider.trajectories import Reference
from tacdex.errors import ConfigError, InfeasibleError, SolverError


@dataclass
class MIQPProblem:
    """The MIQP ``min 0.5 w'Pw  s.t.  l <= A w <= u,  lb <= w <= ub,  w[integer] in Z``."""

    P: sp.csc_matrix
    A: sp.csr_matrix
    l: np.ndarray
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    integer: np.ndarray
    n_z: int
    horizon: int
    mode_steps: int

    def delta_index(self, k: int, mode: int) -> int:
        """Index in ``w`` of the binary of ``mode`` at step ``k``."""
        return self.n_z + 3 * k + mode

    def with_schedule(self, z: np.ndarray, schedule: np.ndarray) -> np.ndarray:
        """``w`` from a QP solution ``z`` and a schedule (binaries one-hot)."""
        w = np.zeros(self.n_z + 3 * self.mode_steps)
        w[: self.n_z] = z
        for k in range(self.mode_steps):
            w[self.delta_index(k, int(schedule[k]))] = 1.0
        return w

    def schedule_of(self, w: np.ndarray) -> np.ndarray:
        """Mode schedule encoded in ``w`` (steps past ``mode_steps`` stick)."""
        s = np.full(self.horizon, STICK, dtype=np.int64)
        d = w[self.n_z :].reshape(self.mode_steps, 3)
        s[: self.mode_steps] = np.argmax(d, axis=1)
        return s

    def violation(self, w: np.ndarray) -> float:
        """Largest violation of rows, bounds and integrality."""
        Aw = self.A @ w
        v = max(np.max(self.l - Aw), np.max(Aw - self.u), np.max(self.lb - w), np.max(w - self.ub))
        wi = w[self.integer]
        return float(max(v, np.max(np.abs(wi - np.round(wi))) if wi.size else 0.0, 0.0))

    def objective(self, w: np.ndarray) -> float:
        """``0.5 w'Pw``."""
        return float(0.5 * w @ (self.P @ w))


def build_miqp(
    builder: QPBuilder,
    x_nom: np.ndarray,
    u_nom: np.ndarray,
    e0: np.ndarray,
    linearization: tuple[np.ndarray, np.ndarray, np.ndarray],
    mode_steps: int | None = None,
    big_m: float | None = None,
) -> MIQPProblem:
    """Build the big-M MIQP for one window (see the module docstring for the rows)."""
    b, cfg, N, k = builder, builder.cfg, builder.N, builder.k
    Ms = N if mode_steps is None else int(mode_steps)
    if not 1 <= Ms <= N:
        raise ConfigError("mode_steps", mode_steps, f"an integer in [1, {N}]")
    Mbig = 2.0 * b.mu * cfg.f_n_max if big_m is None else float(big_m)
    Ad, Bd, c = linearization
    Aq = b.a_matrix(b.a_data(Ad, Bd)).tocsr()
    lo, hi = b.mode_bound_tables(u_nom, x_nom[1:, 3], float(x_nom[0, 3] + e0[3]))
    rhs = b.dynamics_rhs(Ad[0], np.asarray(e0, dtype=float), c)
    n_z = b.n
    n = n_z + 3 * Ms
    rows, cols, vals, L, U = [], [], [], [], []

    def add_row(entries: list[tuple[int, float]], lo_: float, hi_: float) -> None:
        r = len(L)
        for col, v in entries:
            rows.append(r)
            cols.append(col)
            vals.append(v)
        L.append(lo_)
        U.append(hi_)

    def qrow(r: int) -> list[tuple[int, float]]:
        s, e = Aq.indptr[r], Aq.indptr[r + 1]
        return list(zip(Aq.indices[s:e].tolist(), Aq.data[s:e].tolist(), strict=True))

    dpy_nom = u_nom[:, 2 * k]
    for s in range(N):
        r0 = s * b.rps
        for i in range(4):
            add_row(qrow(r0 + i), rhs[s, i], rhs[s, i])
        rm = r0 + 4
        has_bin = s < Ms
        for p in range(k):
            add_row(qrow(rm + 3 * p), lo[STICK, s, 3 * p], hi[STICK, s, 3 * p])
            up_row, dn_row = qrow(rm + 3 * p + 1), qrow(rm + 3 * p + 2)
            add_row(up_row, -INF, hi[STICK, s, 3 * p + 1])
            add_row(dn_row, -INF, hi[STICK, s, 3 * p + 2])
            if has_bin:
                add_row([*up_row, (n_z + 3 * s + UP, -Mbig)], lo[UP, s, 3 * p + 1] - Mbig, INF)
                add_row([*dn_row, (n_z + 3 * s + DOWN, -Mbig)], lo[DOWN, s, 3 * p + 2] - Mbig, INF)
        jd = b.iu(s) + 2 * k
        if has_bin:
            add_row([(jd, 1.0), (n_z + 3 * s + UP, -cfg.dpy_max)], -INF, -dpy_nom[s])
            add_row([(jd, -1.0), (n_z + 3 * s + DOWN, -cfg.dpy_max)], -INF, dpy_nom[s])
            add_row([(n_z + 3 * s + m_, 1.0) for m_ in range(3)], 1.0, 1.0)
        else:
            add_row([(jd, 1.0)], lo[STICK, s, 3 * k], hi[STICK, s, 3 * k])
        add_row(qrow(rm + 3 * k + 1), lo[STICK, s, 3 * k + 1], hi[STICK, s, 3 * k + 1])
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(L), n))
    P = sp.block_diag([sp.diags(b.p_diag), sp.csc_matrix((3 * Ms, 3 * Ms))], format="csc")
    lb = np.concatenate([np.full(n_z, -INF), np.zeros(3 * Ms)])
    ub = np.concatenate([np.full(n_z, INF), np.ones(3 * Ms)])
    integer = np.zeros(n, dtype=bool)
    integer[n_z:] = True
    return MIQPProblem(P, A, np.asarray(L), np.asarray(U), lb, ub, integer, n_z, N, Ms)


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
