"""Common parts of the hybrid MPCs: the result of one controller step, the nominal window."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import MPCConfig
from tacdex.control.pusher_slider.qp import QPBuilder
from tacdex.control.pusher_slider.trajectories import Reference
from tacdex.errors import InputError


@dataclass
class ControlStep:
    """What one controller step returns.

    Attributes:
        u: force-form input to apply now (absolute, ``u* + du_0``).
        schedule: the mode schedule of the chosen plan ``(N,)``.
        plan_u: the whole planned input sequence (absolute) ``(N, nu)``.
        plan_e: the planned errors ``e_1..e_N`` ``(N, 4)``.
        cost: objective value of the chosen plan.
        solve_time_s: wall time of the whole step (linearisation, updates, all solves).
        solve_cpu_s: CPU time of the calling thread over the same step (insensitive to
            other processes competing for the cores).
        info: solver statuses and controller-specific details.
    """

    u: np.ndarray
    schedule: np.ndarray
    plan_u: np.ndarray
    plan_e: np.ndarray
    cost: float
    solve_time_s: float
    solve_cpu_s: float = float("nan")
    info: dict = field(default_factory=dict)

    @property
    def mode(self) -> int:
        """Mode of the first step of the chosen plan."""
        return int(self.schedule[0])


@dataclass
class LinearWindow:
    """One step's linearised MPC data (SI units; rows per horizon step).

    ``x_nom`` (N+1, 4) and ``u_nom`` (N, nu): the nominal window; ``e0`` (4,): the current
    error in the nominal frame; ``Ad``, ``Bd``, ``c``: the discrete error dynamics
    ``e_{k+1} = Ad e_k + Bd du_k + c``; ``Ax``: the QP constraint matrix's data for them;
    ``rhs``: the dynamics rows' right-hand sides; ``lo``, ``hi``: the mode rows' bound
    tables per mode (see :meth:`QPBuilder.mode_bound_tables`).
    """

    x_nom: np.ndarray
    u_nom: np.ndarray
    e0: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    c: np.ndarray
    Ax: np.ndarray
    rhs: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def a_changed(new: np.ndarray, old: np.ndarray | None, rtol: float = 1e-9) -> bool:
    """Whether a constraint matrix's data changed by more than ``rtol`` (relative)."""
    if old is None:
        return True
    return bool(np.max(np.abs(new - old)) > rtol * max(1.0, float(np.max(np.abs(new)))))


class HybridMPC:
    """Base class: holds the model, config, reference and QP builder."""

    name = "mpc"

    def __init__(self, model: PusherSliderModel, cfg: MPCConfig, reference: Reference):
        if abs(reference.dt - cfg.dt) > 1e-12:
            raise InputError(f"reference dt {reference.dt} differs from the MPC dt {cfg.dt}")
        if reference.u.shape[1] != model.nu:
            raise InputError("reference inputs do not match the model's pusher")
        self.model = model
        self.cfg = cfg
        self.ref = reference
        self.builder = QPBuilder(model, cfg)
        self.N = cfg.horizon
        self._c_all = cfg.dt * reference.residual(model)
        self._plan: tuple[int, np.ndarray, np.ndarray] | None = None

    def window(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Nominal window at step ``k``: ``x (N+1, 4), u (N, nu), omega (N,), c (N, 4)``.

        ``c`` is the discrete residual ``h (f(x*, u*) - reference velocity)``.
        """
        N = self.N
        last = self.ref.x.shape[0] - (N + 1)
        if k < 0 or k > last:
            raise InputError(f"step {k} outside the reference (0..{last})")
        return (
            self.ref.x[k : k + N + 1],
            self.ref.u[k : k + N],
            self.ref.omega_ref[k : k + N],
            self._c_all[k : k + N],
        )

    def linearize(
        self,
        k: int,
        e0: np.ndarray,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        omega: np.ndarray,
        c_res: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Ad, Bd, c)`` for the window at step ``k`` (about the shifted plan or nominal)."""
        b = self.builder
        plan = self._plan
        if self.cfg.linearization == "nominal" or plan is None or k - plan[0] != 1:
            Ad, Bd, _ = b.discretize(x_nom[:-1], u_nom, omega)
            return Ad, Bd, c_res
        _, du_p, e_p = plan
        N = self.N
        e_bar = np.empty((N, 4))
        e_bar[0] = e0
        e_bar[1:] = e_p[: N - 1]
        du_bar = np.empty_like(du_p)
        du_bar[: N - 1] = du_p[1:]
        du_bar[N - 1] = du_p[N - 1]
        return b.discretize(
            x_nom[:-1],
            u_nom,
            omega,
            None,
            e_bar,
            du_bar,
            self.ref.v_ref_body[k : k + N],
            self.ref.dpy_ref[k : k + N],
        )

    def linear_window(self, k: int, x: np.ndarray) -> LinearWindow:
        """Step ``k``'s linearised problem at state ``x`` (what every controller solves)."""
        b = self.builder
        x_nom, u_nom, om, c = self.window(k)
        e0 = self.error(k, x)
        Ad, Bd, c = self.linearize(k, e0, x_nom, u_nom, om, c)
        lo, hi = b.mode_bound_tables(u_nom, x_nom[1:, 3], float(x[3]))
        return LinearWindow(
            x_nom, u_nom, e0, Ad, Bd, c, b.a_data(Ad, Bd), b.dynamics_rhs(Ad[0], e0, c), lo, hi
        )

    def remember_plan(self, k: int, du: np.ndarray, e: np.ndarray) -> None:
        """Keep the chosen plan (deviations from nominal) to linearise about next step."""
        self._plan = (k, du, e)

    def error(self, k: int, x: np.ndarray) -> np.ndarray:
        """Current error in the nominal frame."""
        return self.model.error_state(x, self.ref.x[k])

    def reset(self) -> None:
        """Forget warm starts and the previous plan (start of a new run)."""
        self._plan = None

    def step(self, k: int, x: np.ndarray) -> ControlStep:  # pragma: no cover - abstract
        """The control at step ``k`` of the reference from the measured state ``x``
        (x, y, theta, p_y: m, m, rad, m)."""
        raise NotImplementedError


def shift_plan(z: np.ndarray, N: int, nu: int, nx: int = 4) -> np.ndarray:
    """Shift a solution ``[du_0..du_{N-1}, e_1..e_N]`` one step ahead (last step repeated)."""
    out = np.empty_like(z)
    nU = N * nu
    out[: nU - nu] = z[nu:nU]
    out[nU - nu : nU] = z[nU - nu : nU]
    out[nU : nU + (N - 1) * nx] = z[nU + nx :]
    out[nU + (N - 1) * nx :] = z[nU + (N - 1) * nx :]
    return out


def shift_rows(y: np.ndarray, N: int, rps: int) -> np.ndarray:
    """Shift per-step dual blocks one step ahead (last block repeated)."""
    out = np.empty_like(y)
    out[: (N - 1) * rps] = y[rps:]
    out[(N - 1) * rps :] = y[(N - 1) * rps :]
    return out


class Timer:
    """``with Timer() as t: ...; t.s`` measures wall time with ``perf_counter``."""

    def __enter__(self) -> Timer:
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.s = time.perf_counter() - self.t0
