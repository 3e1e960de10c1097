"""MPC-FOM: one QP per mode schedule of a small family, solved with OSQP; cheapest kept.

The default family is ``[stick]*N``, ``[up, stick*(N-1)]``, ``[down, stick*(N-1)]``
(:func:`default_family`); :func:`learn_family` picks a better one from MIQP solutions.
Each schedule owns an OSQP instance set up once; every step writes the new linearisation
into ``A``'s data in place (only when it changed, which avoids a refactorisation on
constant-curvature stretches), updates the bounds, warm-starts from the previous solution
shifted by one step and solves.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import osqp

from tacdex.control.pusher_slider.base import (
    ControlStep,
    HybridMPC,
    LinearWindow,
    a_changed,
    shift_plan,
    shift_rows,
)
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig
from tacdex.control.pusher_slider.qp import QPBuilder
from tacdex.control.pusher_slider.trajectories import Reference
from tacdex.errors import ConfigError, InfeasibleError, SolverError

_S = osqp.SolverStatus
_SOLVED = {int(_S.OSQP_SOLVED), int(_S.OSQP_SOLVED_INACCURATE)}
_INFEASIBLE = {int(_S.OSQP_PRIMAL_INFEASIBLE), int(_S.OSQP_PRIMAL_INFEASIBLE_INACCURATE)}


def default_family(horizon: int) -> np.ndarray:
    """``[stick]*N``, ``[up, stick*(N-1)]``, ``[down, stick*(N-1)]`` as a ``(3, N)`` array."""
    fam = np.full((3, horizon), STICK, dtype=np.int64)
    fam[1, 0] = UP
    fam[2, 0] = DOWN
    return fam


def learn_family(
    schedules: np.ndarray, size: int = 5, base: np.ndarray | None = None
) -> np.ndarray:
    """A family of ``size`` schedules from MIQP-optimal ones.

    Keeps the ``base`` family (default: :func:`default_family`) and adds the MIQP
    schedules that occur most often among those not already in it.
    """
    schedules = np.asarray(schedules, dtype=np.int64)
    if schedules.ndim != 2:
        raise ConfigError("schedules", schedules.shape, "a (n, N) array of modes")
    N = schedules.shape[1]
    base = default_family(N) if base is None else np.asarray(base, dtype=np.int64)
    if size < base.shape[0]:
        raise ConfigError("size", size, f">= the base family's {base.shape[0]} schedules")
    have = {tuple(s) for s in base}
    counts = Counter(tuple(s) for s in schedules if tuple(s) not in have)
    extra = [np.asarray(s) for s, _ in counts.most_common(size - base.shape[0])]
    return np.vstack([base, *extra]) if extra else base.copy()


def osqp_settings(cfg: MPCConfig) -> dict:
    """OSQP settings used by every MPC QP."""
    return dict(
        verbose=False,
        eps_abs=cfg.eps_abs,
        eps_rel=cfg.eps_rel,
        max_iter=cfg.max_iter,
        polishing=False,
        warm_starting=True,
        check_termination=5,
        rho=cfg.osqp_rho,
        adaptive_rho=False,
    )


class ScheduleQP:
    """One OSQP instance for the MPC QP, reused across steps and schedules."""

    def __init__(self, builder: QPBuilder, settings: dict):
        self.b = builder
        self.settings = settings
        self.solver: osqp.OSQP | None = None
        self._ext = None
        self.x: np.ndarray | None = None
        self.y: np.ndarray | None = None
        self.status = "not solved"
        self.status_val = 0
        self.obj = np.inf
        self.iters = 0

    def reset(self) -> None:
        """Forget the warm start (OSQP's internal one too: the solver is set up afresh)."""
        self.x = None
        self.y = None
        self.solver = None
        self._ext = None

    def solve(self, Ax: np.ndarray, ax_changed: bool, lvec: np.ndarray, uvec: np.ndarray) -> bool:
        """Update and solve; returns True when OSQP reports solved (possibly inaccurate)."""
        b = self.b
        bad = np.flatnonzero(lvec > uvec)
        if bad.size:  # contradictory bounds: infeasible before any iteration
            self.status = f"primal infeasible (bounds l > u in rows {bad[:5].tolist()})"
            self.status_val = int(_S.OSQP_PRIMAL_INFEASIBLE)
            self.iters = 0
            self.obj = np.inf
            return False
        if self.solver is None:
            self.solver = osqp.OSQP()
            self.solver.setup(b.P, b.q, b.a_matrix(Ax.copy()), lvec, uvec, **self.settings)
            ext = getattr(self.solver, "_solver", None)
            # osqp >= 1.0 wraps a compiled solver; calling it directly skips the wrapper's
            # per-call bookkeeping (~40 us a solve). Fall back to the public API otherwise.
            self._ext = (
                ext
                if all(
                    hasattr(ext, a)
                    for a in ("solve", "info", "solution", "update_data_vec", "update_data_mat")
                )
                else None
            )
        elif self._ext is not None:
            self._ext.update_data_vec(q=None, l=lvec, u=uvec)
            if ax_changed:
                self._ext.update_data_mat(P_x=None, P_i=None, A_x=Ax, A_i=None)
        elif ax_changed:
            self.solver.update(Ax=Ax, l=lvec, u=uvec)
        else:
            self.solver.update(l=lvec, u=uvec)
        if self.x is not None:
            self.solver.warm_start(
                x=shift_plan(self.x, b.N, b.nu), y=shift_rows(self.y, b.N, b.rps)
            )
        if self._ext is not None:
            self._ext.solve()
            info = self._ext.info
            x, y = self._ext.solution.x, self._ext.solution.y
        else:
            r = self.solver.solve(raise_error=False)
            info, x, y = r.info, r.x, r.y
        self.status = str(info.status)
        self.status_val = int(info.status_val)
        self.iters = int(info.iter)
        if self.status_val in _SOLVED and x is not None and np.all(np.isfinite(x)):
            self.x = np.array(x)
            self.y = np.array(y)
            self.obj = float(info.obj_val)
            return True
        self.obj = np.inf
        return False


class FOMController(HybridMPC):
    """MPC over a family of mode schedules (one OSQP QP each), keeping the cheapest plan."""

    name = "fom"

    def __init__(
        self,
        model: PusherSliderModel,
        cfg: MPCConfig,
        reference: Reference,
        family: np.ndarray | None = None,
    ):
        super().__init__(model, cfg, reference)
        fam = default_family(self.N) if family is None else np.asarray(family, dtype=np.int64)
        if fam.ndim != 2 or fam.shape[1] != self.N or fam.shape[0] < 1:
            raise ConfigError("family", fam.shape, f"(n_schedules, {self.N})")
        for s in fam:
            self.builder.check_schedule(s)
        self.family = fam
        settings = osqp_settings(cfg)
        self.qps = [ScheduleQP(self.builder, settings) for _ in fam]
        m = self.builder.m
        self._lu = [(np.empty(m), np.empty(m)) for _ in fam]
        self._Ax: np.ndarray | None = None
        #: ``(Ax, rhs, lo_tab, hi_tab)`` of the last step (reused by the MIQP controller)
        self.last_window: LinearWindow | None = None

    def reset(self) -> None:
        """Forget the previous plan and every mode family's warm start."""
        super().reset()
        for qp in self.qps:
            qp.reset()

    def step(self, k: int, x: np.ndarray) -> ControlStep:
        """Solve one QP per mode family at step ``k`` from state ``x``; apply the cheapest."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        b = self.builder
        w = self.last_window = self.linear_window(k, x)
        changed = a_changed(w.Ax, self._Ax)
        if changed:
            self._Ax = w.Ax
        best, best_obj = -1, np.inf
        for i, sched in enumerate(self.family):
            lvec, uvec = b.bounds(w.rhs, w.lo, w.hi, sched, out=self._lu[i])
            qp = self.qps[i]
            if qp.solve(w.Ax, changed, lvec, uvec) and qp.obj < best_obj:
                best, best_obj = i, qp.obj
        statuses = [qp.status for qp in self.qps]
        if best < 0:
            problem = b.build(
                w.x_nom, w.u_nom, w.e0, self.family[0], linearization=(w.Ad, w.Bd, w.c)
            )
            err = (
                InfeasibleError
                if all(q.status_val in _INFEASIBLE for q in self.qps)
                else SolverError
            )
            raise err(f"FOM: no schedule solved at step {k}", problem=problem, status=statuses)
        du, e = b_unpack(b, self.qps[best].x)
        self.remember_plan(k, du, e)
        plan_u = w.u_nom + du
        dt = time.perf_counter() - t0
        dc = time.thread_time() - c0
        return ControlStep(
            u=plan_u[0].copy(),
            schedule=self.family[best].copy(),
            plan_u=plan_u,
            plan_e=e,
            cost=best_obj,
            solve_time_s=dt,
            solve_cpu_s=dc,
            info={
                "statuses": statuses,
                "objectives": [qp.obj for qp in self.qps],
                "iterations": [qp.iters for qp in self.qps],
                "chosen": best,
                "a_updated": changed,
            },
        )


def b_unpack(b: QPBuilder, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a QP solution into ``du (N, nu)`` and ``e (N, 4)``."""
    N, nu = b.N, b.nu
    return z[: N * nu].reshape(N, nu), z[N * nu :].reshape(N, 4)
