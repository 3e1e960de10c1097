"""A small, solver-independent QP container and its OSQP solve.

``minimise 1/2 x' P x + q' x  subject to  l <= A x <= u``. Builders fill named variable and
row blocks so tests can check the matrices without a solver; :func:`solve_qp` runs OSQP,
raises :class:`tacdex.errors.InfeasibleError` for (primal or dual) infeasible problems and
:class:`tacdex.errors.SolverError` for any other failure, and verifies the returned point.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from tacdex.errors import InfeasibleError, SolverError


@dataclass
class QPProblem:
    """One QP in OSQP form with named blocks.

    Attributes:
        name: problem label (``"qp1"``, ``"qp2"``).
        P: n x n symmetric PSD cost matrix (dense).
        q: n linear cost.
        A: m x n constraint matrix (dense).
        lower, upper: m bounds (``-inf`` / ``inf`` allowed).
        variables: name -> slice of x.
        rows: name -> slice of the constraint rows.
        meta: anything the builder wants to keep (the system, the targets).
    """

    name: str
    P: np.ndarray
    q: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    variables: dict[str, slice]
    rows: dict[str, slice]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_variables(self) -> int:
        """Number of decision variables."""
        return int(self.q.shape[0])

    @property
    def n_rows(self) -> int:
        """Number of constraint rows."""
        return int(self.A.shape[0])

    def violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of ``x`` (0 when feasible)."""
        v = self.A @ x
        return float(
            max(0.0, np.max(self.lower - v, initial=0.0), np.max(v - self.upper, initial=0.0))
        )

    def objective(self, x: np.ndarray) -> float:
        """Cost ``1/2 x' P x + q' x``."""
        return float(0.5 * x @ self.P @ x + self.q @ x)


@dataclass(frozen=True)
class QPResult:
    """Solution of a :class:`QPProblem`.

    Attributes:
        x: the solution vector.
        status: solver status string.
        objective: cost at ``x``.
        solve_time_s: wall time of setup + solve (s).
        iterations: solver iterations.
    """

    x: np.ndarray
    status: str
    objective: float
    solve_time_s: float
    iterations: int

    def block(self, problem: QPProblem, name: str) -> np.ndarray:
        """The part of ``x`` named ``name`` in ``problem``."""
        return self.x[problem.variables[name]]


_INFEASIBLE = {
    "primal infeasible",
    "dual infeasible",
    "primal infeasible inaccurate",
    "dual infeasible inaccurate",
}
_OSQP_INF = 1e30


def _dense_pattern_csc(mat: np.ndarray, upper: bool) -> sp.csc_matrix:
    """CSC matrix that stores *every* entry (or every upper-triangle entry), zeros included,
    so the sparsity pattern depends on the shape only and OSQP can be updated in place."""
    m, n = mat.shape
    if upper:
        cols, rows = np.tril_indices(n)  # column-major order of the upper triangle
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        return sp.csc_matrix((mat[rows, cols], rows, indptr), shape=(m, n))
    rows = np.tile(np.arange(m), n)
    indptr = np.arange(0, m * n + 1, m)
    return sp.csc_matrix((mat.T.reshape(-1), rows, indptr), shape=(m, n))


class QPSolverCache:
    """Keeps one OSQP instance per problem name and shape; later solves of a problem with the
    same shape only update its numbers (and warm-start from the previous solution), which
    saves the solver's setup cost in a control loop."""

    def __init__(self) -> None:
        self._solvers: dict[tuple[str, tuple[int, int], tuple[int, int]], Any] = {}

    def __len__(self) -> int:
        return len(self._solvers)

    def clear(self) -> None:
        """Forget every cached solver."""
        self._solvers.clear()

    def get(self, problem: QPProblem, settings: dict[str, Any]) -> Any:
        """An OSQP solver loaded with ``problem`` (set up afresh or updated)."""
        import osqp

        key = (problem.name, problem.P.shape, problem.A.shape)
        lower = np.maximum(problem.lower, -_OSQP_INF)
        upper = np.minimum(problem.upper, _OSQP_INF)
        solver = self._solvers.get(key)
        if solver is None:
            p_csc = _dense_pattern_csc(problem.P, upper=True)
            a_csc = _dense_pattern_csc(problem.A, upper=False)
            solver = osqp.OSQP()
            solver.setup(p_csc, problem.q.astype(float), a_csc, lower, upper, **settings)
            self._solvers[key] = solver
        else:
            # the data arrays of the dense-pattern CSC matrices, without building them:
            # P's upper triangle column by column, A column by column
            n = problem.P.shape[0]
            cols, rows = np.tril_indices(n)
            solver.update(
                q=problem.q.astype(float),
                l=lower,
                u=upper,
                Px=np.ascontiguousarray(problem.P[rows, cols], dtype=float),
                Ax=np.ascontiguousarray(problem.A.T, dtype=float).reshape(-1),
            )
        return solver


def solve_qp(
    problem: QPProblem,
    *,
    eps: float = 1e-7,
    max_iter: int = 20000,
    feasibility_tol: float = 1e-5,
    cache: QPSolverCache | None = None,
) -> QPResult:
    """Solve ``problem`` with OSQP (polished, ``eps`` absolute and relative tolerance).

    With a ``cache``, a problem of a shape solved before reuses that solver (update + warm
    start) instead of a fresh setup; the result is the same to solver tolerance.

    Raises:
        InfeasibleError: the solver proves the problem infeasible.
        SolverError: any other non-solved status, or a returned point violating the
            constraints by more than ``feasibility_tol``.
    """
    import osqp

    start = time.perf_counter()
    settings = {
        "verbose": False,
        "eps_abs": eps,
        "eps_rel": eps,
        "max_iter": max_iter,
        "polishing": True,
    }
    if cache is not None:
        solver = cache.get(problem, settings)
    else:
        solver = osqp.OSQP()
        solver.setup(
            sp.csc_matrix(np.triu(problem.P)),
            problem.q.astype(float),
            sp.csc_matrix(problem.A),
            np.maximum(problem.lower, -_OSQP_INF),
            np.minimum(problem.upper, _OSQP_INF),
            **settings,
        )
    res = solver.solve(raise_error=False)
    elapsed = time.perf_counter() - start
    status = str(res.info.status)
    if status in _INFEASIBLE:
        raise InfeasibleError(f"{problem.name} is infeasible", problem=problem, status=status)
    if status not in ("solved", "solved inaccurate") or res.x is None:
        raise SolverError(f"{problem.name} was not solved", problem=problem, status=status)
    x = np.asarray(res.x, dtype=float)
    if not np.all(np.isfinite(x)):
        raise SolverError(
            f"{problem.name} returned a non-finite point", problem=problem, status=status
        )
    viol = problem.violation(x)
    if viol > feasibility_tol:
        # OSQP may stop "solved inaccurate" on nearly infeasible problems.
        raise InfeasibleError(
            f"{problem.name}: solution violates constraints by {viol:.3g}",
            problem=problem,
            status=status,
        )
    objective = problem.objective(x)
    if not math.isfinite(objective):
        raise SolverError(f"{problem.name}: non-finite objective", problem=problem, status=status)
    return QPResult(x, status, objective, elapsed, int(res.info.iter))
