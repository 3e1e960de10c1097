"""MPC-MIQP: mode binaries per step with big-M constraints, solved with SCIP (or Gurobi).

Build-then-solve: :func:`build_miqp` returns a :class:`MIQPProblem` (plain sparse
matrices, testable without a solver) over ``w = [z, delta]``: the QP variables ``z`` of
:mod:`~tacdex.control.pusher_slider.qp` and one-hot mode binaries ``delta[k] = (stick,
up, down)`` for each of the first ``mode_steps`` steps (all ``N`` by default; later steps
stick). Per step and contact point the mode rows are

- ``f_t - mu f_n <= 0`` and ``f_t - mu f_n >= -M (1 - delta_up)``,
- ``-f_t - mu f_n <= 0`` and ``-f_t - mu f_n >= -M (1 - delta_down)``,
- ``dp_y <= dpy_max delta_up`` and ``-dp_y <= dpy_max delta_down``,
- ``sum(delta[k]) = 1``,

with the tight ``M = 2 mu f_n_max`` (``-f_t - mu f_n >= -2 mu f_n`` inside the cone).

SCIP solves it through pyscipopt with the separable quadratic cost as one epigraph
variable per weighted term (``t_i >= p_i z_i^2 / 2``), columns scaled to O(1). The model is
built once; each step only changes the right-hand sides that moved (and coefficients when
the linearisation changed). The best plan of the FOM family is solved first (OSQP, a few
hundred microseconds) and handed to SCIP as an objective limit: SCIP then only searches for
strictly better schedules, and when it finds none (or runs out of its time limit) the seeded
plan is the answer. SCIP is an LP-based branch and bound with outer approximation of the
quadratic cost, which is slow on this problem (tens of ms per node here); the time limit
and gap are in :class:`~tacdex.control.pusher_slider.params.MPCConfig` and every step's
SCIP status is reported.
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC
from tacdex.control.pusher_slider.fom import FOMController, b_unpack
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


def gurobi_available() -> bool:
    """Whether gurobipy can be imported."""
    return importlib.util.find_spec("gurobipy") is not None


class _ScipBackend:
    """A persistent pyscipopt model of an :class:`MIQPProblem` structure."""

    def __init__(self, prob: MIQPProblem, scale: np.ndarray, cfg: MPCConfig):
        import pyscipopt as ps

        self.ps = ps
        self.scale = scale
        m = ps.Model()
        m.hideOutput()
        m.setParam("limits/gap", cfg.miqp_gap)
        m.setParam("limits/time", cfg.miqp_time_limit_s)
        if cfg.miqp_node_limit >= 0:
            m.setParam("limits/nodes", cfg.miqp_node_limit)
        m.setParam("heuristics/subnlp/freq", -1)
        m.setParam("branching/pscost/priority", 100000)
        m.setParam("randomization/randomseedshift", 0)
        self.m = m
        n = prob.A.shape[1]
        self.vars = []
        for j in range(n):
            if prob.integer[j]:
                self.vars.append(m.addVar(vtype="B", name=f"d{j}"))
            else:
                lb = None if prob.lb[j] <= -INF else prob.lb[j] / scale[j]
                ub = None if prob.ub[j] >= INF else prob.ub[j] / scale[j]
                self.vars.append(m.addVar(lb=lb, ub=ub, name=f"z{j}"))
        A = prob.A.tocsr()
        self.cons = []
        self.coef = A.multiply(sp.csr_matrix(scale[None, :])).tocsr()
        for r in range(A.shape[0]):
            s, e = self.coef.indptr[r], self.coef.indptr[r + 1]
            expr = ps.quicksum(
                float(v) * self.vars[j]
                for j, v in zip(self.coef.indices[s:e], self.coef.data[s:e], strict=True)
            )
            lo = None if prob.l[r] <= -INF else float(prob.l[r])
            hi = None if prob.u[r] >= INF else float(prob.u[r])
            self.cons.append(
                m.addCons(
                    ps.Expr() + expr if lo is None and hi is None else _ranged(expr, lo, hi),
                    name=f"r{r}",
                )
            )
        self.l = prob.l.copy()
        self.u = prob.u.copy()
        pd = prob.P.diagonal() * scale**2
        self.pd = pd
        ts = []
        for j in np.flatnonzero(pd > 0):
            t = m.addVar(lb=0.0, ub=None, name=f"t{j}")
            m.addCons(t >= 0.5 * float(pd[j]) * self.vars[j] * self.vars[j])
            ts.append(t)
        m.setObjective(ps.quicksum(ts))
        self.solved_once = False

    def update(self, prob: MIQPProblem) -> int:
        """Move changed row bounds and coefficients into the model; returns changes made."""
        m = self.m
        if self.solved_once:
            m.freeTransform()
        changes = 0
        for r in np.flatnonzero((prob.l != self.l) | (prob.u != self.u)):
            lo, hi = prob.l[r], prob.u[r]
            m.chgLhs(self.cons[r], None if lo <= -INF else float(lo))
            m.chgRhs(self.cons[r], None if hi >= INF else float(hi))
            changes += 1
        self.l[:] = prob.l
        self.u[:] = prob.u
        new = prob.A.tocsr().multiply(sp.csr_matrix(self.scale[None, :])).tocsr()
        if new.nnz == self.coef.nnz and np.array_equal(new.indices, self.coef.indices):
            diff = np.flatnonzero(np.abs(new.data - self.coef.data) > 1e-12)
            if diff.size:
                row_of = np.repeat(np.arange(new.shape[0]), np.diff(new.indptr))
                for i in diff:
                    m.chgCoefLinear(
                        self.cons[row_of[i]], self.vars[new.indices[i]], float(new.data[i])
                    )
                changes += diff.size
        else:  # pattern changed (a coefficient became exactly zero): rewrite the rows
            for r in range(new.shape[0]):
                s, e = new.indptr[r], new.indptr[r + 1]
                for j, v in zip(new.indices[s:e], new.data[s:e], strict=True):
                    m.chgCoefLinear(self.cons[r], self.vars[j], float(v))
                changes += e - s
        self.coef = new
        return changes

    def solve(self, objlimit: float | None) -> tuple[str, np.ndarray | None, float, dict]:
        m = self.m
        if objlimit is not None and np.isfinite(objlimit):
            m.setObjlimit(float(objlimit))
        else:
            m.setObjlimit(1e20)
        m.optimize()
        self.solved_once = True
        status = m.getStatus()
        info = {"nodes": int(m.getNNodes()), "scip_time_s": float(m.getSolvingTime())}
        if m.getNSols() > 0 and status != "infeasible":
            sol = m.getBestSol()
            w = np.array([m.getSolVal(sol, v) for v in self.vars]) * self.scale
            obj = float(m.getSolObjVal(sol))
            info["gap"] = float(m.getGap())
            return status, w, obj, info
        return status, None, np.inf, info


def _ranged(expr, lo: float | None, hi: float | None):
    if lo is not None and hi is not None:
        if lo == hi:
            return expr == lo
        return (lo <= expr) <= hi
    if lo is not None:
        return expr >= lo
    return expr <= hi


class _GurobiBackend:
    """gurobipy (matrix API) backend; rebuilt every solve (small models)."""

    def __init__(self, cfg: MPCConfig):
        import gurobipy as gp

        self.gp = gp
        self.cfg = cfg

    def update(self, prob: MIQPProblem) -> int:
        self.prob = prob
        return 0

    def solve(self, objlimit: float | None) -> tuple[str, np.ndarray | None, float, dict]:
        gp = self.gp
        prob = self.prob
        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 0)
        env.start()
        model = gp.Model(env=env)
        model.Params.TimeLimit = self.cfg.miqp_time_limit_s
        model.Params.MIPGap = self.cfg.miqp_gap
        if self.cfg.miqp_node_limit >= 0:
            model.Params.NodeLimit = self.cfg.miqp_node_limit
        vtype = np.where(prob.integer, gp.GRB.BINARY, gp.GRB.CONTINUOUS)
        lb = np.where(prob.lb <= -INF, -gp.GRB.INFINITY, prob.lb)
        ub = np.where(prob.ub >= INF, gp.GRB.INFINITY, prob.ub)
        w = model.addMVar(prob.A.shape[1], lb=lb, ub=ub, vtype=vtype)
        A = prob.A.tocsr()
        eq = prob.l == prob.u
        le = (prob.u < INF) & ~eq
        ge = (prob.l > -INF) & ~eq
        for mask, sense, rhs in ((eq, "=", prob.u), (le, "<", prob.u), (ge, ">", prob.l)):
            if np.any(mask):
                model.addMConstr(A[mask], w, sense, rhs[mask])
        model.setObjective(0.5 * (w @ prob.P @ w))
        if objlimit is not None and np.isfinite(objlimit):
            model.Params.Cutoff = float(objlimit)
        try:
            model.optimize()
        except gp.GurobiError as exc:  # e.g. the pip licence's size limits
            raise SolverError(
                "gurobi could not solve the MIQP", problem=prob, status=str(exc)
            ) from exc
        status = {
            2: "optimal",
            3: "infeasible",
            6: "infeasible",
            8: "nodelimit",
            9: "timelimit",
            13: "suboptimal",
        }.get(model.Status, str(model.Status))
        gap = float(model.MIPGap) if model.SolCount else 1.0
        info = {"nodes": int(model.NodeCount), "gap": gap}
        if model.SolCount:
            return status, np.asarray(w.X), float(model.ObjVal), info
        return status, None, np.inf, info


class MIQPController(HybridMPC):
    """Hybrid MPC with mode binaries per step (big-M), solved with SCIP or Gurobi.

    Args:
        backend: ``"scip"`` (default) or ``"gurobi"`` (needs gurobipy installed).
        mode_steps: binaries for the first ``mode_steps`` steps (default all ``N``).
        seed_with_fom: solve the FOM family first and pass its best cost to the MIQP
            solver as an objective limit (the MIQP result is then never worse than FOM).
    """

    name = "miqp"

    def __init__(
        self,
        model: PusherSliderModel,
        cfg: MPCConfig,
        reference: Reference,
        *,
        backend: str = "scip",
        mode_steps: int | None = None,
        seed_with_fom: bool = True,
    ):
        super().__init__(model, cfg, reference)
        if backend not in ("scip", "gurobi"):
            raise ConfigError("backend", backend, "'scip' or 'gurobi'")
        if backend == "gurobi" and not gurobi_available():
            raise ConfigError("backend", backend, "gurobipy installed (pip install gurobipy)")
        self.backend_name = backend
        self.mode_steps = self.N if mode_steps is None else int(mode_steps)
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

    def reset(self) -> None:
        super().reset()
        if self.seed is not None:
            self.seed.reset()

    def build(self, k: int, x: np.ndarray) -> MIQPProblem:
        """The MIQP of step ``k`` at measured state ``x`` (no solve)."""
        x_nom, u_nom, om, c = self.window(k)
        e0 = self.error(k, x)
        lin = self.linearize(k, e0, x_nom, u_nom, om, c)
        return build_miqp(self.builder, x_nom, u_nom, e0, lin, self.mode_steps, self.cfg.big_m)

    def step(self, k: int, x: np.ndarray) -> ControlStep:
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
                _ScipBackend(prob, self.scale, self.cfg)
                if self.backend_name == "scip"
                else _GurobiBackend(self.cfg)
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
