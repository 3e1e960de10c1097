"""Build-then-solve: the hybrid MPC's QP for one mode schedule, as plain matrices.

Decision vector ``z = [du_0, ..., du_{N-1}, e_1, ..., e_N]`` (inputs first, then errors),
``n = N (nu + 4)`` variables; with a point pusher and N = 35 that is 245 variables.
Errors ``e`` are in the nominal slider frame (:meth:`PusherSliderModel.error_state`), and
``du = u - u*``. The QP is in OSQP form::

    minimise 0.5 z'P z + q'z   subject to   l <= A z <= u

with per step ``k`` (rows ``[k * rows_per_step, (k + 1) * rows_per_step)``):

- 4 dynamics rows ``e_{k+1} - Ad_k e_k - Bd_k du_k = c_k`` (for ``k = 0`` the known
  ``Ad_0 e_0`` moves to the right-hand side); ``Ad = I + h A``, ``Bd = h B``,
  ``c = h * residual``;
- per contact point: ``f_n`` in ``[0, f_n_max]``, ``f_t - mu f_n`` and ``-f_t - mu f_n``
  (``<= 0`` when sticking; one of them ``= 0`` when sliding up / down);
- ``dp_y`` (``= 0`` sticking, in ``[0, dpy_max]`` up, ``[-dpy_max, 0]`` down);
- ``p_y`` of ``e_{k+1}`` inside the face (less ``py_margin``).

A point pusher gives 9 rows per step (315 for N = 35). Only ``l``/``u`` depend on the
schedule, so one sparsity pattern serves every schedule and every step: the builder keeps
index maps that write a new linearisation straight into ``A.data``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig
from tacdex.errors import ConfigError, InputError

INF = 1e20


@dataclass
class QPProblem:
    """One MPC QP (OSQP form). ``P`` is upper-triangular CSC, ``A`` CSC."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    l: np.ndarray
    u: np.ndarray
    schedule: np.ndarray
    horizon: int
    nu: int
    nx: int = 4

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.P.shape[0]

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return self.A.shape[0]

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Split a solution into ``du (N, nu)`` and ``e (N, 4)`` (``e[k]`` is ``e_{k+1}``)."""
        N, nu = self.horizon, self.nu
        return z[: N * nu].reshape(N, nu), z[N * nu :].reshape(N, self.nx)

    def objective(self, z: np.ndarray) -> float:
        """``0.5 z'Pz + q'z`` (P stored upper-triangular)."""
        Pz = self.P @ z + self.P.T @ z - self.P.diagonal() * z
        return float(0.5 * z @ Pz + self.q @ z)

    def violation(self, z: np.ndarray) -> float:
        """Largest constraint violation of ``z``."""
        Az = self.A @ z
        return float(max(np.max(self.l - Az), np.max(Az - self.u), 0.0))


class QPBuilder:
    """Builds :class:`QPProblem` instances for one model, config and horizon.

    The constraint matrix has a fixed sparsity pattern; :meth:`a_data` returns its data
    array for a given linearisation, in CSC order, so solvers can be updated in place.
    """

    def __init__(self, model: PusherSliderModel, cfg: MPCConfig):
        self.model = model
        self.cfg = cfg
        self.N = N = cfg.horizon
        self.nu = nu = model.nu
        self.nx = nx = 4
        self.k = k = model.k
        self.n = N * (nu + nx)
        self.n_mode_rows = 3 * k + 2
        self.rps = nx + self.n_mode_rows
        self.m = N * self.rps
        self.h = cfg.dt
        self.mu = model.mu
        self.py_max = model.py_limit - cfg.py_margin
        if self.py_max <= 0:
            raise ConfigError("py_margin", cfg.py_margin, f"< {model.py_limit} (half the face)")
        # structural patterns of the error-dynamics Jacobians (union over random points)
        rng = np.random.default_rng(0)
        xs = rng.normal(size=(8, 4))
        us = rng.normal(size=(8, nu))
        Ab, Bb = model.linearize_error_at_batch(
            rng.normal(size=(8, 4)), rng.normal(size=(8, nu)), xs, us, rng.normal(size=8)
        )
        Ad = np.eye(4)[None] + Ab
        self.pat_A = np.argwhere(np.any(Ad != 0, axis=0))
        self.pat_B = np.argwhere(np.any(Bb != 0, axis=0))
        self._build_pattern()
        self._build_cost()

    # ------------------------------------------------------------------ indices
    def iu(self, k: int) -> int:
        """Index of ``du_k`` in ``z``."""
        return k * self.nu

    def ie(self, k: int) -> int:
        """Index of ``e_k`` (k = 1..N) in ``z``."""
        return self.N * self.nu + (k - 1) * self.nx

    def _build_pattern(self) -> None:
        N, k, mu = self.N, self.k, self.mu
        rows, cols, src = [], [], []
        consts: list[float] = []
        nA, nB = len(self.pat_A), len(self.pat_B)
        # value vector layout: [-Ad entries (N * nA), -Bd entries (N * nB), constants]
        off_B = N * nA
        off_c = off_B + N * nB

        def const(r: int, c: int, v: float) -> None:
            rows.append(r)
            cols.append(c)
            src.append(off_c + len(consts))
            consts.append(v)

        for s in range(N):
            r0 = s * self.rps
            for i in range(4):
                const(r0 + i, self.ie(s + 1) + i, 1.0)
            if s >= 1:
                for j, (i, c) in enumerate(self.pat_A):
                    rows.append(r0 + i)
                    cols.append(self.ie(s) + c)
                    src.append(s * nA + j)
            for j, (i, c) in enumerate(self.pat_B):
                rows.append(r0 + i)
                cols.append(self.iu(s) + c)
                src.append(off_B + s * nB + j)
            rm = r0 + 4
            for p in range(k):
                fn, ft = self.iu(s) + p, self.iu(s) + k + p
                const(rm + 3 * p, fn, 1.0)
                const(rm + 3 * p + 1, fn, -mu)
                const(rm + 3 * p + 1, ft, 1.0)
                const(rm + 3 * p + 2, fn, -mu)
                const(rm + 3 * p + 2, ft, -1.0)
            const(rm + 3 * k, self.iu(s) + 2 * k, 1.0)
            const(rm + 3 * k + 1, self.ie(s + 1) + 3, 1.0)
        rows_a = np.asarray(rows)
        cols_a = np.asarray(cols)
        src_a = np.asarray(src)
        order = np.lexsort((rows_a, cols_a))  # CSC order: by column, then row
        self._src = src_a[order]
        self._rows = rows_a[order]
        self._cols = cols_a[order]
        self._consts = np.asarray(consts)
        self._off_B = off_B
        self._off_c = off_c
        indptr = np.zeros(self.n + 1, dtype=np.int64)
        np.add.at(indptr, self._cols + 1, 1)
        self._indptr = np.cumsum(indptr)
        self.nnz = len(self._src)
        self._values = np.zeros(off_c + len(consts))
        self._values[off_c:] = self._consts

    def _build_cost(self) -> None:
        cfg, N = self.cfg, self.N
        k = self.k
        r = np.concatenate([[cfg.r_diag[0]] * k, [cfg.r_diag[1]] * k, [cfg.r_diag[2]]])
        q = np.asarray(cfg.q_diag)
        qn = np.asarray(cfg.qn_diag)
        diag = np.concatenate([np.tile(r, N), np.tile(q, N - 1), qn])
        self.p_diag = 2.0 * diag
        self.P = sp.csc_matrix(
            (self.p_diag.copy(), np.arange(self.n), np.arange(self.n + 1)), shape=(self.n, self.n)
        )
        self.q = np.zeros(self.n)

    # ----------------------------------------------------------- linearisation
    def discretize(
        self,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        omega_ref: np.ndarray | None,
        residual: np.ndarray | None = None,
        e_bar: np.ndarray | None = None,
        du_bar: np.ndarray | None = None,
        v_ref_body: np.ndarray | None = None,
        dpy_ref: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Discrete affine error model ``e+ = Ad e + Bd du + c`` along the window.

        Linearised about the nominal (``e_bar``/``du_bar`` None: ``c = h * residual``) or
        about a given trajectory ``(e_bar, du_bar)`` (e.g. the previous plan shifted), where
        ``c = h (g(e_bar, du_bar) - A e_bar - B du_bar)`` with ``g`` the exact error
        dynamics. Shapes ``(N,4,4), (N,4,nu), (N,4)``.
        """
        n = x_nom.shape[0]
        if e_bar is None:
            Ab, Bb = self.model.linearize_error_batch(x_nom, u_nom, omega_ref)
            c = np.zeros((n, 4)) if residual is None else self.h * np.asarray(residual)
        else:
            if omega_ref is None or v_ref_body is None or dpy_ref is None:
                raise InputError("linearising about a trajectory needs the reference velocities")
            Ab, Bb = self.model.linearize_error_at_batch(e_bar, du_bar, x_nom, u_nom, omega_ref)
            g = self.model.error_dynamics_batch(
                e_bar, du_bar, x_nom, u_nom, v_ref_body, omega_ref, dpy_ref
            )
            c = self.h * (
                g - np.einsum("kij,kj->ki", Ab, e_bar) - np.einsum("kij,kj->ki", Bb, du_bar)
            )
        Ad = self.h * Ab
        Ad[:, 0, 0] += 1.0
        Ad[:, 1, 1] += 1.0
        Ad[:, 2, 2] += 1.0
        Ad[:, 3, 3] += 1.0
        return Ad, self.h * Bb, c

    def a_data(self, Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
        """The constraint matrix's CSC data for a linearisation (fixed pattern)."""
        v = self._values
        v[: self._off_B] = -Ad[:, self.pat_A[:, 0], self.pat_A[:, 1]].reshape(-1)
        v[self._off_B : self._off_c] = -Bd[:, self.pat_B[:, 0], self.pat_B[:, 1]].reshape(-1)
        return v[self._src]

    def a_matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """CSC constraint matrix from :meth:`a_data` (explicit zeros kept)."""
        return sp.csc_matrix((data, self._rows.copy(), self._indptr.copy()), shape=(self.m, self.n))

    # ------------------------------------------------------------------ bounds
    def mode_bound_tables(
        self, u_nom: np.ndarray, py_nom_next: np.ndarray, py_now: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lower/upper bounds of the mode rows for each mode: ``(3, N, n_mode_rows)`` each.

        ``py_now`` (the measured ``p_y``) widens the face limits to include it, so a pusher
        already past the margin keeps a feasible (sticking) plan.
        """
        N, k, mu, cfg = self.N, self.k, self.mu, self.cfg
        fn = u_nom[:, :k]
        ft = u_nom[:, k : 2 * k]
        dpy = u_nom[:, 2 * k]
        lo = np.full((3, N, self.n_mode_rows), -INF)
        hi = np.full((3, N, self.n_mode_rows), INF)
        up_edge = -(ft - mu * fn)  # bound on (dft - mu dfn) for f_t - mu f_n = 0
        dn_edge = ft + mu * fn  # bound on (-dft - mu dfn) for -f_t - mu f_n = 0
        for p in range(k):
            lo[:, :, 3 * p] = -(1.0 - cfg.fn_min_frac) * fn[:, p]
            hi[:, :, 3 * p] = cfg.f_n_max - fn[:, p]
            hi[:, :, 3 * p + 1] = up_edge[:, p]
            hi[:, :, 3 * p + 2] = dn_edge[:, p]
            lo[UP, :, 3 * p + 1] = up_edge[:, p]
            lo[DOWN, :, 3 * p + 2] = dn_edge[:, p]
        r = 3 * k
        lo[STICK, :, r] = hi[STICK, :, r] = -dpy
        lo[UP, :, r], hi[UP, :, r] = -dpy, cfg.dpy_max - dpy
        lo[DOWN, :, r], hi[DOWN, :, r] = -cfg.dpy_max - dpy, -dpy
        pmin, pmax = -self.py_max, self.py_max
        if py_now is not None:
            pmin, pmax = min(pmin, py_now), max(pmax, py_now)
        lo[:, :, r + 1] = pmin - py_nom_next
        hi[:, :, r + 1] = pmax - py_nom_next
        return lo, hi

    def dynamics_rhs(self, Ad0: np.ndarray, e0: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Right-hand sides of the dynamics rows ``(N, 4)``."""
        rhs = np.array(c, dtype=float, copy=True)
        rhs[0] += Ad0 @ e0
        return rhs

    def bounds(
        self,
        rhs: np.ndarray,
        lo_tab: np.ndarray,
        hi_tab: np.ndarray,
        schedule: np.ndarray,
        out: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Assemble ``l, u`` for one schedule."""
        if out is None:
            lvec, uvec = np.empty(self.m), np.empty(self.m)
        else:
            lvec, uvec = out
        L = lvec.reshape(self.N, self.rps)
        U = uvec.reshape(self.N, self.rps)
        L[:, :4] = rhs
        U[:, :4] = rhs
        ar = np.arange(self.N)
        L[:, 4:] = lo_tab[schedule, ar]
        U[:, 4:] = hi_tab[schedule, ar]
        return lvec, uvec

    def check_schedule(self, schedule: np.ndarray | list[int]) -> np.ndarray:
        """Validate a schedule (length N, values in {0, 1, 2})."""
        s = np.asarray(schedule)
        if s.shape != (self.N,) or not np.all(np.isin(s, (STICK, UP, DOWN))):
            raise InputError(f"schedule must be {self.N} modes in {{0, 1, 2}}, got {schedule!r}")
        return s.astype(np.int64)

    # ------------------------------------------------------------------- build
    def build(
        self,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        e0: np.ndarray,
        schedule: np.ndarray | list[int],
        omega_ref: np.ndarray | None = None,
        residual: np.ndarray | None = None,
        linearization: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> QPProblem:
        """Build the QP for a nominal window and a schedule.

        Args:
            x_nom: nominal states ``(N + 1, 4)`` at steps ``0..N``.
            u_nom: nominal inputs ``(N, nu)`` at steps ``0..N-1``.
            e0: current error (nominal frame) ``(4,)``.
            schedule: ``N`` modes.
            omega_ref: the reference's turn rate ``(N,)`` (default: the nominal's).
            residual: ``f(x*, u*) -`` reference velocity ``(N, 4)`` (default 0).
            linearization: a precomputed ``(Ad, Bd, c)`` (from :meth:`discretize`) to use
                instead of linearising about the nominal.
        """
        x_nom = np.asarray(x_nom, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float)
        if x_nom.shape != (self.N + 1, 4) or u_nom.shape != (self.N, self.nu):
            raise InputError(
                f"nominal window must be x (N+1, 4) and u (N, nu) = ({self.N + 1}, 4), "
                f"({self.N}, {self.nu}); got {x_nom.shape}, {u_nom.shape}"
            )
        s = self.check_schedule(schedule)
        if linearization is None:
            Ad, Bd, c = self.discretize(x_nom[:-1], u_nom, omega_ref, residual)
        else:
            Ad, Bd, c = linearization
        A = self.a_matrix(self.a_data(Ad, Bd).copy())
        e0 = np.asarray(e0, dtype=float)
        lo, hi = self.mode_bound_tables(u_nom, x_nom[1:, 3], float(x_nom[0, 3] + e0[3]))
        rhs = self.dynamics_rhs(Ad[0], np.asarray(e0, dtype=float), c)
        lvec, uvec = self.bounds(rhs, lo, hi, s)
        return QPProblem(self.P.copy(), self.q.copy(), A, lvec, uvec, s, self.N, self.nu)
