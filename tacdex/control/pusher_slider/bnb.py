"""Branch and bound over the MPC's mode schedule, with OSQP relaxations at the nodes.

The hybrid MPC's mixed-integer problem is ``min over schedules s of QP(s)``: one mode
(stick / up / down) per step, and for each schedule the convex QP of
:mod:`~tacdex.control.pusher_slider.qp`. :class:`ModeBranchAndBound` solves it exactly (to
a stated gap) without binaries in the QP: a node allows a *set* of modes at each step
(a bit mask; the root allows all three at each of the first ``mode_steps`` steps and
sticking after them), and its relaxation is the same QP with each mode row bounded by the
union of the allowed modes' intervals (``min`` of their lower, ``max`` of their upper
bounds). That set contains every allowed schedule's feasible set, so the node's optimum is
a lower bound for all of them; a node whose steps all allow one mode is exactly one
schedule's QP. Only ``l``/``u`` change from node to node, so OSQP keeps one factorisation
(fixed ``rho``) and each node is warm-started from its parent's solution.

Bounds are valid despite OSQP's inexact solutions: a node's bound is the Lagrange dual
function at OSQP's (projected) multipliers ``y``, ``g(y) <= QP optimum`` for any ``y``
(single-variable rows enter as boxes, so the unweighted ``p_y`` errors do not make it
``-inf``), not the primal objective. Pruning uses ``bound * (1 + gap) >= incumbent``, so
on termination the incumbent is within ``gap`` (relative, SCIP's definition) of the
optimum, up to OSQP's tolerance on the incumbent's own objective.

Steps can be tied into *groups* that share one mode (``groups``; by default one group
per free step), so the same search also serves blocked schedules.

Each node is solved in chunks of OSQP iterations with its dual bound evaluated between
chunks, so most nodes that get pruned stop after one chunk. When a node's solution fits
one allowed mode per step (within ``tol``) that schedule is solved as a leaf: a new
incumbent if cheaper, and the node is closed if the leaf is within the gap of its bound.
Otherwise it is branched on: each free group gets a *violation* (the distance, in units of
the rows' ranges, to the nearest allowed single mode), and the earliest group whose
violation is at least half the largest is split into one child per allowed mode, the
nearest first. Node selection is best-first on the bound with a dive into the nearest
child. A node or time limit stops the search and the incumbent is returned with status
``"nodelimit"`` / ``"timelimit"`` and the proven gap (from the open nodes' bounds).
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from tacdex.control.pusher_slider.base import a_changed
from tacdex.control.pusher_slider.params import DOWN, STICK, UP
from tacdex.control.pusher_slider.qp import INF, QPBuilder
from tacdex.errors import ConfigError

#: Bit of each mode in a step's mask (``STICK``, ``UP``, ``DOWN`` order).
MODE_BITS = np.array([1, 2, 4], dtype=np.int64)
ALL_MODES = 7
_ONE_MODE = {1: STICK, 2: UP, 4: DOWN}
_SEVERAL = np.array([False, False, False, True, False, True, True, True])  # >= 2 modes
_S = osqp.SolverStatus
_SOLVED = {int(_S.OSQP_SOLVED)}  # "solved inaccurate" (a chunk's end) goes on iterating
_INFEASIBLE = {int(_S.OSQP_PRIMAL_INFEASIBLE), int(_S.OSQP_PRIMAL_INFEASIBLE_INACCURATE)}


@dataclass
class Incumbent:
    """A known schedule with its QP solution (primal ``x``, dual ``y``) and objective."""

    schedule: np.ndarray
    x: np.ndarray
    y: np.ndarray | None
    obj: float
    source: str


@dataclass
class BnBResult:
    """Outcome of one branch-and-bound solve.

    Attributes:
        status: ``"optimal"`` (incumbent within ``gap`` of the optimum), ``"nodelimit"``,
            ``"timelimit"`` (search stopped; ``gap`` is what was proven) or
            ``"infeasible"`` (no schedule is feasible and there was no incumbent).
        incumbent: the best schedule found (``None`` only when infeasible).
        bound: proven lower bound on the optimum.
        gap: ``(incumbent - bound) / min(|incumbent|, |bound|)`` (0 when closed).
        nodes: relaxations solved (including the leaf re-solves).
        iterations: OSQP iterations over all nodes.
        improved: whether the search found a schedule better than the given incumbents.
    """

    status: str
    incumbent: Incumbent | None
    bound: float
    gap: float
    nodes: int
    iterations: int
    improved: bool
    stats: dict = field(default_factory=dict)


def relative_gap(upper: float, lower: float) -> float:
    """SCIP's gap ``(upper - lower) / min(|upper|, |lower|)``; 0 when closed, inf if unbounded."""
    if not np.isfinite(upper) or not np.isfinite(lower):
        return float("inf")
    if upper <= lower:
        return 0.0
    den = min(abs(upper), abs(lower))
    return float("inf") if den <= 0.0 else float((upper - lower) / den)


class ModeBranchAndBound:
    """Exact search over mode schedules for one :class:`QPBuilder` (see the module doc).

    Args:
        builder: the MPC's QP builder (sparsity, cost, bounds per mode).
        settings: OSQP settings for the node QPs (fixed ``rho``: no refactorisation);
            ``max_iter`` is the most iterations per node.
        tol: a step is consistent with a mode when its mode rows are within ``tol`` (in
            units of each row's range: ``f_n_max``, ``2 mu f_n_max`` and ``dpy_max``).
        chunk_iter: OSQP runs this many iterations at a time; between chunks the node's
            dual bound is evaluated and the node dropped as soon as it prunes.
    """

    def __init__(
        self,
        builder: QPBuilder,
        settings: dict,
        tol: float = 1e-3,
        chunk_iter: int = 30,
    ):
        if not tol > 0:
            raise ConfigError("tol", tol, "a tolerance > 0")
        if not (isinstance(chunk_iter, int) and chunk_iter >= 5):
            raise ConfigError("chunk_iter", chunk_iter, "an integer >= 5")
        self.b = b = builder
        self.settings = dict(settings)
        self.max_iter = int(self.settings.get("max_iter", 4000))
        self.settings["max_iter"] = min(chunk_iter, self.max_iter)
        self.tol = float(tol)
        self.N, self.rps, self.nmr = b.N, b.rps, b.n_mode_rows
        self.solver: osqp.OSQP | None = None
        self._ext = None
        self._A = b.a_matrix(np.zeros(b.nnz))
        self._AT: sp.csr_matrix | None = None
        self._Ax: np.ndarray | None = None
        self._dist = np.zeros((3, 0))
        # single-variable rows act as boxes on their column in the dual bound
        counts = np.bincount(b._rows, minlength=b.m)
        single = np.flatnonzero(counts == 1)
        pos = np.flatnonzero(np.isin(b._rows, single))
        self._box_rows = b._rows[pos]
        self._box_cols = b._cols[pos]
        self._box_pos = pos
        if np.unique(self._box_cols).size != self._box_cols.size:
            # keep the first box row of each column (any subset of rows gives a valid bound)
            _, first = np.unique(self._box_cols, return_index=True)
            keep = np.sort(first)
            self._box_rows, self._box_cols, self._box_pos = (
                self._box_rows[keep],
                self._box_cols[keep],
                pos[keep],
            )
        self._zl = np.full(b.n, -np.inf)
        self._zu = np.full(b.n, np.inf)
        self._row_is_box = np.zeros(b.m, dtype=bool)
        self._row_is_box[self._box_rows] = True
        self._nonbox = (~self._row_is_box).astype(float)
        self._box_c = np.ones(self._box_rows.size)
        self._box_unit = True
        self._pd = b.p_diag.copy()
        self._pos = np.flatnonzero(self._pd > 0)
        self._flat = np.flatnonzero(self._pd <= 0)
        self._pd_inv = 1.0 / self._pd[self._pos]
        self._q = b.q.copy()
        #: whether the dual bound is finite: every unweighted variable has a box. With a
        #: zero weight on a variable that no single row bounds (e.g. ``q_diag`` theta = 0)
        #: the node bound falls back to ``(1 - fallback_rtol)`` x OSQP's objective, which
        #: is not a proof (OSQP's objective can be off by more on badly scaled problems).
        boxed = np.zeros(b.n, dtype=bool)
        boxed[self._box_cols] = True
        self.rigorous = bool(np.all(boxed[self._flat]))
        self.fallback_rtol = 1e-3
        k, mu, cfg = b.k, b.mu, b.cfg
        scale = np.empty(self.nmr)
        for p in range(k):
            scale[3 * p] = cfg.f_n_max
            scale[3 * p + 1 : 3 * p + 3] = 2.0 * mu * cfg.f_n_max
        scale[3 * k] = cfg.dpy_max
        scale[3 * k + 1] = max(b.py_max, 1e-3)
        self._row_scale = scale

    def reset(self) -> None:
        """Drop the OSQP instance (the next solve sets it up afresh)."""
        self.solver = None
        self._ext = None
        self._Ax = None

    # ------------------------------------------------------------ OSQP node solve
    def _setup(self, Ax: np.ndarray, lvec: np.ndarray, uvec: np.ndarray) -> None:
        b = self.b
        self.solver = osqp.OSQP()
        self.solver.setup(b.P, b.q, b.a_matrix(Ax.copy()), lvec, uvec, **self.settings)
        ext = getattr(self.solver, "_solver", None)
        needed = ("solve", "info", "solution", "update_data_vec", "warm_start")
        self._ext = ext if all(hasattr(ext, a) for a in needed) else None

    def _solve_node(
        self, lvec: np.ndarray, uvec: np.ndarray, x0: np.ndarray | None, y0: np.ndarray | None
    ) -> tuple[int, np.ndarray, np.ndarray, float, int]:
        """One relaxation: ``(status_val, x, y, primal objective, iterations)``."""
        s = self.solver
        if self._ext is not None:
            self._ext.update_data_vec(q=None, l=lvec, u=uvec)
        else:
            s.update(l=lvec, u=uvec)
        if x0 is not None:
            s.warm_start(x=x0, y=y0)
        if self._ext is not None:
            self._ext.solve()
            info, sol = self._ext.info, self._ext.solution
            x, y = sol.x, sol.y
        else:
            r = s.solve(raise_error=False)
            info, x, y = r.info, r.x, r.y
        return int(info.status_val), np.array(x), np.array(y), float(info.obj_val), int(info.iter)

    def dual_bound(self, y: np.ndarray, lvec: np.ndarray, uvec: np.ndarray) -> float:
        """Lagrange dual function of the node QP at ``y`` (a valid lower bound, any ``y``).

        ``g(y) = min_{z in box} 0.5 z'Pz + (q + A'y)'z - sum_i support_[l_i, u_i](y_i)``
        over the rows that are not single-variable boxes (those bound ``z`` directly);
        ``y`` is projected so that it has no component against an infinite bound. Costs a
        sparse product and a few vector operations (~30 us here).
        """
        y = y * self._nonbox
        yp = np.maximum(y, 0.0)
        yn = np.minimum(y, 0.0)
        yp[uvec >= INF] = 0.0
        yn[lvec <= -INF] = 0.0
        support = float(yp @ uvec + yn @ lvec)
        r = self._q + self._AT @ (yp + yn)
        # boxes lo <= c z_j <= hi from the single-variable rows (one per column at most)
        lo_r = lvec[self._box_rows]
        hi_r = uvec[self._box_rows]
        if not self._box_unit:
            c = self._box_c
            lo_r, hi_r = lo_r / c, hi_r / c
            neg = c < 0
            lo_r[neg], hi_r[neg] = hi_r[neg], lo_r[neg]
            lim = INF / np.abs(c)
        else:
            lim = INF
        zl, zu = self._zl, self._zu
        zl[self._box_cols] = np.where(lo_r <= -lim, -np.inf, lo_r)
        zu[self._box_cols] = np.where(hi_r >= lim, np.inf, hi_r)
        pos = self._pos
        zs = np.zeros_like(r)
        zs[pos] = np.clip(-r[pos] * self._pd_inv, zl[pos], zu[pos])
        if self._flat.size:
            rf = r[self._flat]
            zf = np.where(rf > 0, zl[self._flat], np.where(rf < 0, zu[self._flat], 0.0))
            if not np.all(np.isfinite(zf)):
                return -np.inf
            zs[self._flat] = zf
        val = float(0.5 * np.dot(self._pd * zs, zs) + np.dot(r, zs)) - support
        return val if np.isfinite(val) else -np.inf

    # --------------------------------------------------------------- the search
    def _node(
        self,
        lvec: np.ndarray,
        uvec: np.ndarray,
        x0: np.ndarray | None,
        y0: np.ndarray | None,
        prune_at: float,
    ) -> tuple[int, np.ndarray, np.ndarray, float, float, int]:
        """Solve a node in chunks of iterations, stopping early once its dual bound prunes it.

        Returns ``(status_val, x, y, primal objective, dual bound, iterations)``.
        """
        iters = 0
        lb = -np.inf
        while True:
            st, x, y, obj, it = self._solve_node(lvec, uvec, x0, y0)
            iters += it
            if st in _INFEASIBLE:
                return st, x, y, obj, np.inf, iters
            if self.rigorous:
                lb = max(lb, self.dual_bound(y, lvec, uvec))
            elif st in _SOLVED:
                lb = obj - self.fallback_rtol * abs(obj)
            if st in _SOLVED or lb >= prune_at or iters >= self.max_iter:
                return st, x, y, obj, lb, iters
            x0 = y0 = None  # OSQP continues from its own iterate

    def solve(
        self,
        Ax: np.ndarray,
        rhs: np.ndarray,
        lo_tab: np.ndarray,
        hi_tab: np.ndarray,
        incumbents: list[Incumbent],
        *,
        groups: np.ndarray | None = None,
        candidates: list[np.ndarray] | None = None,
        gap: float = 1e-2,
        node_limit: int = -1,
        time_limit_s: float = np.inf,
    ) -> BnBResult:
        """Search the schedules of one MPC window.

        Args:
            Ax: the constraint matrix's data (:meth:`QPBuilder.a_data`).
            rhs: dynamics right-hand sides ``(N, 4)``.
            lo_tab, hi_tab: mode-row bounds per mode ``(3, N, n_mode_rows)``.
            incumbents: known schedules and their QP solutions (e.g. the FOM family's);
                the best is the initial upper bound and its solution the root's warm start.
            groups: ``(N,)`` mode group of each step (steps of a group share one mode;
                ``-1``: the step sticks); default one group per step.
            candidates: schedules to try as incumbents before the search (e.g. the
                previous step's optimum shifted by one step).
            gap: relative optimality gap at which the search stops.
            node_limit: most relaxations to solve (-1: no limit).
            time_limit_s: wall-clock limit for the search, s.
        """
        t_start = time.perf_counter()
        b, N = self.b, self.N
        grp = np.arange(N) if groups is None else np.asarray(groups, dtype=np.int64)
        if grp.shape != (N,) or grp.max() < 0:
            raise ConfigError("groups", groups, f"{N} group indices (-1: stick), one at least")
        n_g = int(grp.max()) + 1
        gi = np.where(grp < 0, n_g, grp)  # sticking steps read a pseudo-group
        sizes = np.bincount(grp[grp >= 0], minlength=n_g)
        # one step per group (the default): its step, for direct indexing
        self._single_step = np.argsort(gi)[:n_g] if np.all(sizes == 1) else None
        # hull bounds of every mode set (mask 1..7), (8, N, nmr)
        LO = np.full((8, N, self.nmr), INF)
        HI = np.full((8, N, self.nmr), -INF)
        for mask in range(1, 8):
            for m in (STICK, UP, DOWN):
                if mask & MODE_BITS[m]:
                    LO[mask] = np.minimum(LO[mask], lo_tab[m])
                    HI[mask] = np.maximum(HI[mask], hi_tab[m])
        ar = np.arange(N)
        lvec = np.empty(b.m)
        uvec = np.empty(b.m)
        L2 = lvec.reshape(N, self.rps)
        U2 = uvec.reshape(N, self.rps)
        L2[:, :4] = rhs
        U2[:, :4] = rhs
        stick_bit = MODE_BITS[STICK]

        def bounds(gmask: np.ndarray) -> None:
            sm = np.append(gmask, stick_bit)[gi]
            L2[:, 4:] = LO[sm, ar]
            U2[:, 4:] = HI[sm, ar]

        def schedule_of(gmask: np.ndarray) -> np.ndarray:
            sm = np.append(gmask, stick_bit)[gi]
            return np.array([_ONE_MODE[int(v)] for v in sm], dtype=np.int64)

        root = np.full(n_g, ALL_MODES, dtype=np.int64)
        self._load_matrix(Ax, lambda: bounds(root), lvec, uvec)
        best = min(incumbents, key=lambda c: c.obj) if incumbents else None
        ub = best.obj if best is not None else np.inf
        improved = False
        nodes = iters = 0
        x0, y0 = (best.x, best.y) if best is not None else (None, None)
        # a leaf re-solving the incumbent's own schedule does not replace it (OSQP noise)
        best_sched = best.schedule if best is not None else None
        for sched in candidates or []:
            sched = np.asarray(sched, dtype=np.int64)
            if best is not None and np.array_equal(sched, best.schedule):
                continue
            L2[:, 4:] = lo_tab[sched, ar]
            U2[:, 4:] = hi_tab[sched, ar]
            if np.any(lvec > uvec):
                continue
            st, x, y, obj, _, it = self._node(lvec, uvec, x0, y0, np.inf)
            nodes += 1
            iters += it
            if st in _SOLVED and obj < ub:
                ub, improved = obj, True
                best = Incumbent(sched, x, y, obj, "candidate")
                best_sched = sched
        heap: list = []
        counter = 0
        stop = None
        lb_root = -np.inf
        pruned_lb = np.inf  # smallest bound among the nodes closed so far
        pending = (root, -np.inf, x0, y0)  # the dive's next node, else the heap's best
        while True:
            if pending is None:
                if not heap:
                    break
                lbp, _, gmask, x0, y0 = heapq.heappop(heap)
                if lbp * (1.0 + gap) >= ub:
                    pruned_lb = min(pruned_lb, lbp)
                    continue
                pending = (gmask, lbp, x0, y0)
            if node_limit >= 0 and nodes >= node_limit:
                stop = "nodelimit"
            elif time.perf_counter() - t_start > time_limit_s:
                stop = "timelimit"
            if stop is not None:
                break
            gmask, lb_parent, x0, y0 = pending
            pending = None
            bounds(gmask)
            if np.any(lvec > uvec):
                continue
            prune_at = ub / (1.0 + gap)
            st, x, y, obj, lb, it = self._node(lvec, uvec, x0, y0, prune_at)
            nodes += 1
            iters += it
            if st in _INFEASIBLE:
                continue
            lb = max(lb, lb_parent)
            if nodes == 1 or lb_root == -np.inf:
                lb_root = lb
            if lb >= prune_at:
                pruned_lb = min(pruned_lb, lb)
                continue
            free = np.flatnonzero(_SEVERAL[gmask])
            viol, nearest = self._violations(x, gmask, gi, free, lo_tab, hi_tab)
            if free.size == 0 or (st in _SOLVED and np.all(viol <= self.tol)):
                # the solution fits one allowed mode per group: solve that schedule
                leaf = gmask.copy()
                leaf[free] = MODE_BITS[nearest]
                if free.size:
                    bounds(leaf)
                    st, x, y, obj, _, it = self._node(lvec, uvec, x, y, np.inf)
                    nodes += 1
                    iters += it
                sched = schedule_of(leaf)
                if st in _SOLVED and obj < ub and not np.array_equal(sched, best_sched):
                    ub, improved = obj, True
                    best = Incumbent(sched, x, y, obj, "bnb")
                    best_sched = sched
                # closed when the schedule is within the gap of the node's bound (a
                # leaf is its own bound); otherwise branch on its largest violation
                if free.size == 0 or (st in _SOLVED and obj <= lb * (1.0 + gap)):
                    pruned_lb = min(pruned_lb, lb)
                    continue
                if viol.max() <= 0.0:
                    pruned_lb = min(pruned_lb, lb)
                    continue
                j = int(np.argmax(viol))
            else:
                # the earliest group whose violation is close to the largest
                j = int(np.flatnonzero(viol >= 0.5 * viol.max())[0])
            g = int(free[j])
            order = self._child_order(int(gmask[g]), self._dist[:, j])
            for r_, m in enumerate(order):
                child = gmask.copy()
                child[g] = MODE_BITS[m]
                if r_ == 0:
                    pending = (child, lb, x, y)
                else:
                    counter += 1
                    heapq.heappush(heap, (lb, counter, child, x, y))
        open_lbs = [h[0] for h in heap]
        if pending is not None:
            open_lbs.append(pending[1])
        bound = min([pruned_lb, *open_lbs])
        if best is not None:
            bound = min(bound, ub)
            status = "optimal" if stop is None else stop
        else:
            status = "infeasible" if stop is None else stop
        return BnBResult(
            status=status,
            incumbent=best,
            bound=float(bound),
            gap=relative_gap(ub, bound) if best is not None else float("inf"),
            nodes=nodes,
            iterations=iters,
            improved=improved,
            stats={"root_bound": float(lb_root), "time_s": time.perf_counter() - t_start},
        )

    def _load_matrix(self, Ax: np.ndarray, root_bounds, lvec: np.ndarray, uvec: np.ndarray) -> None:
        """Set OSQP up on first use; afterwards move a changed ``A`` into it (refactorises)."""
        changed = a_changed(Ax, self._Ax)
        if self.solver is None:
            root_bounds()
            self._setup(Ax, lvec, uvec)
        elif changed:
            if self._ext is not None and hasattr(self._ext, "update_data_mat"):
                self._ext.update_data_mat(P_x=None, P_i=None, A_x=Ax, A_i=None)
            else:
                self.solver.update(Ax=Ax)
        if changed:
            self._Ax = Ax.copy()
            self._A.data[:] = Ax
            self._AT = self._A.T.tocsr()
            self._box_c = self._A.data[self._box_pos].copy()
            self._box_unit = bool(np.all(self._box_c == 1.0))

    def _violations(
        self,
        x: np.ndarray,
        gmask: np.ndarray,
        gi: np.ndarray,
        free: np.ndarray,
        lo_tab: np.ndarray,
        hi_tab: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per free group: distance to the nearest allowed single mode, and that mode.

        The distance of a step to a mode is its mode rows' largest bound violation in units
        of the rows' ranges; a group's is the largest over its steps. Keeps the per-mode
        distances ``(3, n_free)`` in ``self._dist`` for ordering the children.
        """
        if free.size == 0:
            self._dist = np.zeros((3, 0))
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        V = (self._A @ x).reshape(self.N, self.rps)[:, 4:]
        d = np.maximum(np.maximum(lo_tab - V[None], V[None] - hi_tab), 0.0) / self._row_scale
        ds = d.max(axis=2)  # (3, N)
        dist = np.zeros((3, free.size))
        if self._single_step is not None:
            dist[:] = ds[:, self._single_step[free]]
        else:
            for j, g in enumerate(free):
                dist[:, j] = ds[:, gi == g].max(axis=1)
        allowed = (gmask[free][None, :] & MODE_BITS[:, None]) > 0
        dist = np.where(allowed, dist, np.inf)
        self._dist = dist
        nearest = np.argmin(dist, axis=0)
        return dist[nearest, np.arange(free.size)], nearest

    @staticmethod
    def _child_order(mask: int, dist: np.ndarray) -> list[int]:
        modes = [m for m in (STICK, UP, DOWN) if mask & MODE_BITS[m]]
        return sorted(modes, key=lambda m: dist[m])
