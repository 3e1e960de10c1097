"""SCIP (pyscipopt) and Gurobi (gurobipy) backends for the big-M :class:`MIQPProblem`.

Used by :class:`~tacdex.control.pusher_slider.miqp.MIQPController` with
``MPCConfig.miqp_solver = "scip"`` / ``"gurobi"`` (the default is the branch and bound of
:mod:`~tacdex.control.pusher_slider.bnb`). SCIP gets the separable quadratic cost as one
epigraph variable per weighted term (``t_i >= p_i z_i^2 / 2``), columns scaled to O(1);
the model is built once and each step only changes the right-hand sides that moved (and
coefficients when the linearisation changed).
"""

from __future__ import annotations

import importlib.util
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from tacdex.control.pusher_slider.params import MPCConfig
from tacdex.control.pusher_slider.qp import INF
from tacdex.errors import SolverError

if TYPE_CHECKING:
    from tacdex.control.pusher_slider.miqp_problem import MIQPProblem


def gurobi_available() -> bool:
    """Whether gurobipy can be imported."""
    return importlib.util.find_spec("gurobipy") is not None


class ScipBackend:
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
        """(status, solution or None, objective, info), stopping at ``objlimit`` if given."""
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


class GurobiBackend:
    """gurobipy (matrix API) backend; rebuilt every solve (small models)."""

    def __init__(self, cfg: MPCConfig):
        import gurobipy as gp

        self.gp = gp
        self.cfg = cfg

    def update(self, prob: MIQPProblem) -> int:
        """Hold the step's problem (the model is rebuilt on solve); 0 coefficients changed."""
        self.prob = prob
        return 0

    def solve(self, objlimit: float | None) -> tuple[str, np.ndarray | None, float, dict]:
        """(status, solution or None, objective, info), stopping at ``objlimit`` if given."""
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
