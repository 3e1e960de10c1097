"""Validated, frozen configuration of the pusher-slider system and its controllers.

Conventions (SI units throughout):

- The slider is a rectangle with ``length_m`` along its body x axis (the push direction) and
  ``width_m`` along its body y axis (the pushed face). The pusher touches the face at
  ``p_x = -length_m / 2`` and slides along it; ``p_y`` is its coordinate along the face.
- ``mu_ground`` is the slider-table friction coefficient, ``mu_pusher`` the pusher-slider one.
- Defaults are the lab's parameters (DESIGN.md §5): 0.09 x 0.09 m, 1.05 kg, mu_g = 0.35,
  mu_p = 0.3, h = 0.03 s, N = 35, R = 0.5 diag(1, 1, 0.01), except the state weights:
  the lab's Q = 10 diag(3, 3, 0.1, 0), Q_N = 2000 diag(3, 3, 0.1, 0) make the receding
  horizon close a lateral offset with a ~1 s time constant and weigh heading errors so much
  that the straight-line test (5 cm, 30 deg off) is still ~5-10 mm off after 3 s; the
  defaults Q = diag(300, 300, 0.1, 0), Q_N = diag(6000, 6000, 2, 0) (position weight x10
  on the stages, heading weight /10 and /100) converge in under 3 s.
  :meth:`MPCConfig.thesis` gives the lab's weights.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from tacdex.errors import ConfigError

GRAVITY_M_S2 = 9.81

#: Contact-mode indices used in every schedule array.
STICK, UP, DOWN = 0, 1, 2
MODE_NAMES = ("stick", "up", "down")


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(name, value, "a finite number > 0")
    if value <= 0:
        raise ConfigError(name, value, "a finite number > 0")
    return float(value)


def _nonneg(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(name, value, "a finite number >= 0")
    if value < 0:
        raise ConfigError(name, value, "a finite number >= 0")
    return float(value)


def rectangle_mean_distance(length_m: float, width_m: float) -> float:
    """Mean distance of a uniformly loaded rectangle's points from its centre (m).

    Closed form of ``(1/A) * integral |r| dA`` over ``[-L/2, L/2] x [-W/2, W/2]``.
    For a square of side ``a`` it is ``a (sqrt 2 + ln(1 + sqrt 2)) / 6 ~= 0.3826 a``.
    """
    a, b = 0.5 * length_m, 0.5 * width_m
    d = math.hypot(a, b)
    quarter = (2.0 * a * b * d + a**3 * math.log((b + d) / a) + b**3 * math.log((a + d) / b)) / 6.0
    return quarter / (a * b)


@dataclass(frozen=True)
class SliderParams:
    """The sliding box and its support on the table.

    Attributes:
        length_m: extent along the body x axis (push direction), m.
        width_m: extent along the body y axis (the pushed face), m.
        mass_kg: mass, kg.
        mu_ground: slider-table Coulomb friction coefficient.
        height_m: box height (used by the pybullet world only), m.
    """

    length_m: float = 0.09
    width_m: float = 0.09
    mass_kg: float = 1.05
    mu_ground: float = 0.35
    height_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "height_m"):
            v = _positive(name, getattr(self, name))
            if v > 2.0:
                raise ConfigError(name, v, "a size in (0, 2] m")
        _positive("mass_kg", self.mass_kg)
        v = _positive("mu_ground", self.mu_ground)
        if v > 3.0:
            raise ConfigError("mu_ground", v, "a friction coefficient in (0, 3]")

    @property
    def f_max(self) -> float:
        """Maximum friction force of the support, ``mu_g m g`` (N)."""
        return self.mu_ground * self.mass_kg * GRAVITY_M_S2

    @property
    def m_max(self) -> float:
        """Maximum friction moment for uniform pressure, ``mu_g (m g / A) int |r| dA`` (N m)."""
        return self.f_max * rectangle_mean_distance(self.length_m, self.width_m)

    @property
    def c(self) -> float:
        """Limit-surface ratio ``c = m_max / f_max`` (m)."""
        return self.m_max / self.f_max

    @property
    def limit_surface(self) -> np.ndarray:
        """Ellipsoidal limit surface matrix ``L = diag(2/f_max^2, 2/f_max^2, 2/m_max^2)``.

        Body twist = ``L @ wrench`` (quasi-static, ellipsoidal approximation).
        """
        return np.diag([2.0 / self.f_max**2, 2.0 / self.f_max**2, 2.0 / self.m_max**2])

    def with_(self, **changes: object) -> SliderParams:
        """Return a validated copy with some fields changed."""
        return replace(self, **changes)


@dataclass(frozen=True)
class PusherParams:
    """The pusher: a point, or a line of two points ``line_spacing_m`` apart.

    Attributes:
        kind: ``"point"`` or ``"line"``.
        mu_pusher: pusher-slider Coulomb friction coefficient.
        line_spacing_m: distance between the two contact points of a line pusher, m.
        radius_m: radius of the pusher tip (pybullet world only), m.
    """

    kind: str = "point"
    mu_pusher: float = 0.3
    line_spacing_m: float = 0.03
    radius_m: float = 0.005

    def __post_init__(self) -> None:
        if self.kind not in ("point", "line"):
            raise ConfigError("kind", self.kind, "'point' or 'line'")
        v = _positive("mu_pusher", self.mu_pusher)
        if v > 3.0:
            raise ConfigError("mu_pusher", v, "a friction coefficient in (0, 3]")
        _positive("line_spacing_m", self.line_spacing_m)
        _positive("radius_m", self.radius_m)

    @property
    def offsets(self) -> tuple[float, ...]:
        """Offsets of the contact points along the face from ``p_y`` (m)."""
        if self.kind == "point":
            return (0.0,)
        half = 0.5 * self.line_spacing_m
        return (-half, half)

    @property
    def n_points(self) -> int:
        """Number of contact points (1 for a point pusher, 2 for a line pusher)."""
        return len(self.offsets)

    def with_(self, **changes: object) -> PusherParams:
        """Return a validated copy with some fields changed."""
        return replace(self, **changes)


def _diag(name: str, values: tuple[float, ...], n: int) -> tuple[float, ...]:
    if len(values) != n:
        raise ConfigError(name, values, f"{n} diagonal weights")
    for v in values:
        _nonneg(name, v)
    return tuple(float(v) for v in values)


@dataclass(frozen=True)
class MPCConfig:
    """Hybrid MPC settings shared by the MIQP, FOM and LMS controllers.

    Attributes:
        dt: controller period h, s.
        horizon: number of steps N.
        q_diag, qn_diag, r_diag: diagonals of the stage, terminal and input weights for the
            error state ``[x, y, theta, p_y]`` and the point-pusher input ``[f_n, f_t, dp_y]``
            (a line pusher repeats the force weights for each contact point).
        f_n_max: upper bound on each normal force, N.
        fn_min_frac: lower bound on each normal force as a fraction of its nominal value
            (keeps the pusher pressing: the linearised model would otherwise credit a
            lateral pusher offset with turning the slider even at zero normal force).
        dpy_max: bound on the pusher's sliding speed along the face, m/s.
        py_margin: keep the contact point this far from the face's corners, m.
        big_m: big-M of the MIQP friction rows; ``None`` picks ``2 mu_p f_n_max`` (tight).
        eps_abs, eps_rel, max_iter: OSQP tolerances and iteration cap.
        miqp_time_limit_s: SCIP/Gurobi time limit per solve (the incumbent is used on
            a time-out), s.
        miqp_gap: relative optimality gap at which SCIP/Gurobi and the branch and bound
            stop.
        miqp_node_limit: SCIP/Gurobi branch-and-bound node limit (-1: none); unlike the
            time limit it keeps results reproducible.
        osqp_rho: OSQP's step size rho (fixed: no adaptation, which would refactorise).
        miqp_solver: the MIQP controller's solver: ``"bnb"`` (the branch and bound over
            mode schedules with OSQP relaxations, :mod:`~tacdex.control.pusher_slider.bnb`),
            ``"scip"`` (pyscipopt on the big-M model) or ``"gurobi"`` (needs gurobipy).
        miqp_mode_steps: steps with a free mode (later steps stick); ``None`` picks the
            solver's default: ``BNB_MODE_STEPS`` (4) for ``"bnb"``, all ``horizon`` steps
            for SCIP / Gurobi (see the package README for why the branch and bound
            frees fewer steps).
        miqp_bnb_node_limit: most node relaxations per branch-and-bound solve (-1: none);
            on the limit the incumbent is used and the step reports ``"nodelimit"``.
        miqp_bnb_time_limit_s: wall-clock backstop per branch-and-bound solve, s (the
            step reports ``"timelimit"``; the node limit keeps runs reproducible, this
            only guards the controller period).
        miqp_bnb_rho: OSQP's rho for the node relaxations (fixed, so one factorisation
            serves every node of a step).
        linearization: ``"plan"`` linearises the error dynamics about the previous plan
            shifted by one step (the nominal where there is none); ``"nominal"`` always
            about the nominal trajectory (the thesis's choice).
    """

    dt: float = 0.03
    horizon: int = 35
    q_diag: tuple[float, ...] = (300.0, 300.0, 0.1, 0.0)
    qn_diag: tuple[float, ...] = (6000.0, 6000.0, 2.0, 0.0)
    r_diag: tuple[float, ...] = (0.5, 0.5, 0.005)
    f_n_max: float = 1.5
    fn_min_frac: float = 0.5
    dpy_max: float = 0.1
    py_margin: float = 0.005
    big_m: float | None = None
    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 4000
    miqp_time_limit_s: float = 0.5
    miqp_gap: float = 1e-2
    miqp_node_limit: int = -1
    linearization: str = "nominal"
    osqp_rho: float = 10.0
    miqp_solver: str = "bnb"
    miqp_mode_steps: int | None = None
    miqp_bnb_node_limit: int = 60
    miqp_bnb_time_limit_s: float = 0.02
    miqp_bnb_rho: float = 2.0

    def __post_init__(self) -> None:
        dt = _positive("dt", self.dt)
        if dt > 1.0:
            raise ConfigError("dt", dt, "a controller period in (0, 1] s")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, int):
            raise ConfigError("horizon", self.horizon, "an integer in [1, 500]")
        if not 1 <= self.horizon <= 500:
            raise ConfigError("horizon", self.horizon, "an integer in [1, 500]")
        _diag("q_diag", self.q_diag, 4)
        _diag("qn_diag", self.qn_diag, 4)
        if len(self.r_diag) != 3:
            raise ConfigError("r_diag", self.r_diag, "3 diagonal weights [f_n, f_t, dp_y]")
        for v in self.r_diag:
            _positive("r_diag", v)
        _positive("f_n_max", self.f_n_max)
        _positive("dpy_max", self.dpy_max)
        if not (isinstance(self.fn_min_frac, int | float) and 0 <= self.fn_min_frac <= 1):
            raise ConfigError("fn_min_frac", self.fn_min_frac, "a fraction in [0, 1]")
        _nonneg("py_margin", self.py_margin)
        if self.big_m is not None:
            _positive("big_m", self.big_m)
        _positive("eps_abs", self.eps_abs)
        _positive("eps_rel", self.eps_rel)
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ConfigError("max_iter", self.max_iter, "an integer >= 1")
        _positive("miqp_time_limit_s", self.miqp_time_limit_s)
        _nonneg("miqp_gap", self.miqp_gap)
        if not (isinstance(self.miqp_node_limit, int) and self.miqp_node_limit >= -1):
            raise ConfigError("miqp_node_limit", self.miqp_node_limit, "an integer >= -1")
        _positive("osqp_rho", self.osqp_rho)
        if self.linearization not in ("plan", "nominal"):
            raise ConfigError("linearization", self.linearization, "'plan' or 'nominal'")
        if self.miqp_solver not in ("bnb", "scip", "gurobi"):
            raise ConfigError("miqp_solver", self.miqp_solver, "'bnb', 'scip' or 'gurobi'")
        ms = self.miqp_mode_steps
        if ms is not None and (
            isinstance(ms, bool) or not isinstance(ms, int) or not 1 <= ms <= self.horizon
        ):
            raise ConfigError("miqp_mode_steps", ms, f"None or an integer in [1, {self.horizon}]")
        nl = self.miqp_bnb_node_limit
        if isinstance(nl, bool) or not isinstance(nl, int) or not (nl == -1 or nl >= 1):
            raise ConfigError("miqp_bnb_node_limit", nl, "-1 or an integer >= 1")
        _positive("miqp_bnb_time_limit_s", self.miqp_bnb_time_limit_s)
        _positive("miqp_bnb_rho", self.miqp_bnb_rho)

    def with_(self, **changes: object) -> MPCConfig:
        """Return a validated copy with some fields changed."""
        return replace(self, **changes)

    @classmethod
    def thesis(cls, **changes: object) -> MPCConfig:
        """The lab's weights: Q = 10 diag(3, 3, 0.1, 0), Q_N = 2000 diag(3, 3, 0.1, 0)."""
        base = dict(q_diag=(30.0, 30.0, 1.0, 0.0), qn_diag=(6000.0, 6000.0, 200.0, 0.0))
        base.update(changes)
        return cls(**base)
