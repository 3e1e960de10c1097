"""The MPC-MIQP problem: the schedule QP with mode binaries per step, built without a solver.

:func:`build_miqp` returns a :class:`MIQPProblem` (plain sparse
matrices, testable without a solver) over ``w = [z, delta]``: the QP variables ``z`` of
:mod:`~tacdex.control.pusher_slider.qp` and one-hot mode binaries ``delta[k] = (stick,
up, down)`` for each of the first ``mode_steps`` steps (later steps stick). Per step and
contact point the mode rows are

- ``f_t - mu f_n <= 0`` and ``f_t - mu f_n >= -M (1 - delta_up)``,
- ``-f_t - mu f_n <= 0`` and ``-f_t - mu f_n >= -M (1 - delta_down)``,
- ``dp_y <= dpy_max delta_up`` and ``-dp_y <= dpy_max delta_down``,
- ``sum(delta[k]) = 1``,

with the tight ``M = 2 mu f_n_max`` (``-f_t - mu f_n >= -2 mu f_n`` inside the cone).
:mod:`~tacdex.control.pusher_slider.miqp` solves it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tacdex.control.pusher_slider.params import DOWN, STICK, UP
from tacdex.control.pusher_slider.qp import INF, QPBuilder
from tacdex.errors import ConfigError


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
