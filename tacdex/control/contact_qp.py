"""The two contact-state QPs of tactile dexterity, solved with OSQP.

QP1 (equilibrium forces with maximal sticking margin), over ``x = (f, alpha)``::

    max  sum_i alpha_i  (- a small ridge on x for uniqueness)
    s.t. G f + w_g = 0                          (quasi-static wrench balance)
         friction laws on every contact         (cones / sliding equalities, 0 <= n <= n_max)
         alpha_i <= n_i - |t_i| / mu_i          (sticking margin of every sticking contact)
         sum of palm j's normals = N_j          (measured normal force, where given)

QP2 (palm corrections), over ``x = (df, da, alpha)`` about the QP1 forces ``f0``::

    min  w_a |da - da*|^2 + w_n |N + dN - N*|^2 - w_m sum alpha + ridge
    s.t. G df + (dG/da f0) da = -(G f0 + w_g)   (linearised wrench balance)
         friction laws and margins on f0 + df, alpha >= margin_min
         |dN_j| <= normal step, 0 <= N_j + dN_j <= N_max, |da_j| <= angle step

``da*`` and ``N*`` come from the estimated vs planned contact state (see
:mod:`tacdex.control.contact_controller`). Build functions return a :class:`QPProblem`
whose matrices can be checked without a solver.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from tacdex.control.mechanics import (
    PlanarSystem,
    friction_cone_rows,
    gravity_wrench,
    palm_angle_jacobian,
    wrench_matrix,
)
from tacdex.control.qp_problem import QPProblem, QPResult, QPSolverCache, solve_qp
from tacdex.control.setups import StepLimits
from tacdex.errors import ConfigError, InputError

RIDGE: float = 1e-2


@dataclass(frozen=True)
class QP2Weights:
    """Cost weights of QP2 (dimensionless scales of rad^-2, N^-2, N^-1)."""

    angle: float = 1e4
    normal: float = 10.0
    margin: float = 0.1

    def __post_init__(self) -> None:
        for name in ("angle", "normal", "margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(name, v, "a finite weight >= 0")


def _stick_indices(system: PlanarSystem) -> list[int]:
    return [i for i, c in enumerate(system.contacts) if c.slide_sign == 0]


def _palm_selector(system: PlanarSystem) -> np.ndarray:
    """p x 2k matrix summing each palm's normal-force components."""
    sel = np.zeros((system.n_palms, 2 * system.n_contacts))
    for i, c in enumerate(system.contacts):
        if c.palm >= 0:
            sel[c.palm, 2 * i + 1] = 1.0
    return sel


def _margin_rows(system: PlanarSystem, n_x: int, alpha_start: int) -> np.ndarray:
    """Rows ``alpha_j - n_i +- t_i / mu_i`` for each sticking contact (two per contact)."""
    stick = _stick_indices(system)
    rows = np.zeros((2 * len(stick), n_x))
    for j, i in enumerate(stick):
        mu = system.contacts[i].mu
        for s, sign in enumerate((1.0, -1.0)):
            r = rows[2 * j + s]
            r[alpha_start + j] = 1.0
            r[2 * i + 1] = -1.0
            r[2 * i] = sign / mu
    return rows


def build_qp1(system: PlanarSystem, fixed_normal_n: Mapping[int, float] | None = None) -> QPProblem:
    """QP1 for ``system``; ``fixed_normal_n`` maps palm index -> measured normal force (N)."""
    fixed = dict(fixed_normal_n or {})
    for palm, value in fixed.items():
        if not 0 <= palm < system.n_palms:
            raise ConfigError("fixed_normal_n", palm, f"palm index in [0, {system.n_palms})")
        if not (math.isfinite(value) and value >= 0.0):
            raise ConfigError("fixed_normal_n", value, "a finite normal force >= 0 N")
    k2 = 2 * system.n_contacts
    stick = _stick_indices(system)
    n_x = k2 + len(stick)
    variables = {"f": slice(0, k2), "alpha": slice(k2, n_x)}
    P = RIDGE * np.eye(n_x)
    q = np.zeros(n_x)
    q[variables["alpha"]] = -1.0

    blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    g = wrench_matrix(system)
    bal = np.hstack([g, np.zeros((3, len(stick)))])
    rhs = -gravity_wrench(system)
    blocks.append(("balance", bal, rhs, rhs))
    c_mat, bounds = friction_cone_rows(system)
    blocks.append(
        (
            "cones",
            np.hstack([c_mat, np.zeros((c_mat.shape[0], len(stick)))]),
            bounds[:, 0],
            bounds[:, 1],
        )
    )
    marg = _margin_rows(system, n_x, k2)
    blocks.append(("margins", marg, np.full(len(marg), -np.inf), np.zeros(len(marg))))
    if fixed:
        sel = _palm_selector(system)
        palms = sorted(fixed)
        rows = np.hstack([sel[palms], np.zeros((len(palms), len(stick)))])
        vals = np.array([fixed[p] for p in palms], dtype=float)
        blocks.append(("fixed_normal", rows, vals, vals))
    return _assemble(
        "qp1", P, q, blocks, variables, {"system": system, "fixed_normal_n": fixed, "stick": stick}
    )


@dataclass(frozen=True)
class ContactForces:
    """QP1 solution: local contact forces (k x 2, (t, n) in N) and sticking margins (N)."""

    forces: np.ndarray
    margins: np.ndarray
    result: QPResult

    @property
    def flat(self) -> np.ndarray:
        """Forces as the flat vector ``(t_0, n_0, t_1, n_1, ...)``."""
        return self.forces.reshape(-1)


def solve_qp1(
    system: PlanarSystem,
    fixed_normal_n: Mapping[int, float] | None = None,
    cache: QPSolverCache | None = None,
) -> ContactForces:
    """Build and solve QP1; raises ``InfeasibleError`` when no equilibrium exists.

    ``cache`` (optional) reuses OSQP instances across calls (see :class:`QPSolverCache`).
    """
    problem = build_qp1(system, fixed_normal_n)
    res = solve_qp(problem, cache=cache)
    f = res.block(problem, "f").reshape(-1, 2)
    return ContactForces(f, res.block(problem, "alpha"), res)


def build_qp2(
    system: PlanarSystem,
    forces: np.ndarray,
    limits: StepLimits,
    angle_target_rad: Sequence[float],
    normal_target_n: Sequence[float],
    margin_min_n: float = 0.0,
    weights: QP2Weights | None = None,
) -> QPProblem:
    """QP2 about local forces ``forces`` (flat 2k or k x 2, N) for per-palm targets.

    ``angle_target_rad`` is the wanted palm-angle increment (rad), ``normal_target_n`` the
    wanted palm normal force after the step (N), both one entry per palm.
    """
    weights = weights or QP2Weights()
    p, k2 = system.n_palms, 2 * system.n_contacts
    f0 = np.asarray(forces, dtype=float).reshape(-1)
    if f0.shape != (k2,) or not np.all(np.isfinite(f0)):
        raise InputError(f"forces must be {k2} finite values (t, n per contact)")
    da_star = np.asarray(angle_target_rad, dtype=float).reshape(-1)
    n_star = np.asarray(normal_target_n, dtype=float).reshape(-1)
    if da_star.shape != (p,) or n_star.shape != (p,):
        raise InputError(f"angle and normal targets need {p} entries each")
    if not (np.all(np.isfinite(da_star)) and np.all(np.isfinite(n_star))):
        raise InputError("targets must be finite")
    if not (math.isfinite(margin_min_n) and margin_min_n >= 0.0):
        raise ConfigError("margin_min_n", margin_min_n, "a finite value >= 0 N")
    stick = _stick_indices(system)
    n_x = k2 + p + len(stick)
    variables = {"df": slice(0, k2), "da": slice(k2, k2 + p), "alpha": slice(k2 + p, n_x)}
    sel = _palm_selector(system)
    palm_n = sel @ f0

    P = RIDGE * np.eye(n_x)
    q = np.zeros(n_x)
    P[:k2, :k2] += 2.0 * weights.normal * sel.T @ sel
    q[:k2] += 2.0 * weights.normal * (palm_n - n_star) @ sel
    P[k2 : k2 + p, k2 : k2 + p] += 2.0 * weights.angle * np.eye(p)
    q[k2 : k2 + p] += -2.0 * weights.angle * da_star
    q[variables["alpha"]] = -weights.margin

    def widen(mat: np.ndarray, cols: slice) -> np.ndarray:
        out = np.zeros((mat.shape[0], n_x))
        out[:, cols] = mat
        return out

    blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    g = wrench_matrix(system)
    bal = np.hstack([g, palm_angle_jacobian(system, f0), np.zeros((3, len(stick)))])
    rhs = -(g @ f0 + gravity_wrench(system))
    blocks.append(("balance", bal, rhs, rhs))
    c_mat, bounds = friction_cone_rows(system)
    c_f0 = c_mat @ f0
    blocks.append(
        ("cones", widen(c_mat, variables["df"]), bounds[:, 0] - c_f0, bounds[:, 1] - c_f0)
    )
    marg = _margin_rows(system, n_x, k2 + p)
    marg_rhs = -(marg[:, :k2] @ f0)
    blocks.append(("margins", marg, np.full(len(marg), -np.inf), marg_rhs))
    blocks.append(
        (
            "margin_min",
            widen(np.eye(len(stick)), variables["alpha"]),
            np.full(len(stick), margin_min_n),
            np.full(len(stick), np.inf),
        )
    )
    step = np.full(p, limits.normal_step_n)
    blocks.append(("normal_step", widen(sel, variables["df"]), -step, step))
    blocks.append(
        ("palm_normal", widen(sel, variables["df"]), -palm_n, limits.normal_force_max_n - palm_n)
    )
    astep = np.full(p, limits.angle_step_rad)
    blocks.append(("angle_step", widen(np.eye(p), variables["da"]), -astep, astep))
    meta = {
        "system": system,
        "forces": f0,
        "limits": limits,
        "angle_target_rad": da_star,
        "normal_target_n": n_star,
        "margin_min_n": margin_min_n,
        "stick": stick,
    }
    return _assemble("qp2", P, q, blocks, variables, meta)


@dataclass(frozen=True)
class PalmIncrements:
    """QP2 solution.

    Attributes:
        delta_forces: k x 2 local force increments (N).
        delta_angle_rad: per-palm angle increments (rad).
        delta_normal_n: per-palm normal-force increments (N).
        press_delta_m: per-palm press-depth increments ``dN / stiffness`` (m, + = press in).
        margins: sticking margins after the step (N), one per sticking contact.
        result: the raw solver result.
    """

    delta_forces: np.ndarray
    delta_angle_rad: np.ndarray
    delta_normal_n: np.ndarray
    press_delta_m: np.ndarray
    margins: np.ndarray
    result: QPResult


def solve_qp2(
    system: PlanarSystem,
    forces: np.ndarray,
    limits: StepLimits,
    angle_target_rad: Sequence[float],
    normal_target_n: Sequence[float],
    margin_min_n: float = 0.0,
    weights: QP2Weights | None = None,
    cache: QPSolverCache | None = None,
) -> PalmIncrements:
    """Build and solve QP2 (see :func:`build_qp2`); raises ``InfeasibleError``."""
    problem = build_qp2(
        system, forces, limits, angle_target_rad, normal_target_n, margin_min_n, weights
    )
    res = solve_qp(problem, cache=cache)
    df = res.block(problem, "df")
    dn = _palm_selector(system) @ df
    return PalmIncrements(
        df.reshape(-1, 2),
        res.block(problem, "da"),
        dn,
        dn / limits.press_stiffness_n_per_m,
        res.block(problem, "alpha"),
        res,
    )


def _assemble(
    name: str,
    P: np.ndarray,
    q: np.ndarray,
    blocks: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
    variables: dict[str, slice],
    meta: dict[str, object],
) -> QPProblem:
    rows: dict[str, slice] = {}
    start = 0
    for label, mat, _, _ in blocks:
        rows[label] = slice(start, start + mat.shape[0])
        start += mat.shape[0]
    A = np.vstack([b[1] for b in blocks])
    lower = np.concatenate([b[2] for b in blocks]).astype(float)
    upper = np.concatenate([b[3] for b in blocks]).astype(float)
    return QPProblem(name, 0.5 * (P + P.T), q, A, lower, upper, variables, rows, dict(meta))
