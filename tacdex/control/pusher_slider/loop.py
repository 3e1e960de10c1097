"""Closed-loop runner: controller + plant along a reference, with a safe fallback.

Each period the controller gets the measured state and returns a force-form input; the
input becomes a pusher velocity (with the controller's model) that the plant executes for
one period. When a solve fails (a :class:`~tacdex.errors.SolverError`, infeasible or not
converged) the loop falls back safely: it plays the previous plan shifted by the number of
periods since it was made, and when that plan is used up it stops the pusher. Every
fallback is logged (``logging``) and counted in the result's ``events``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import MODE_NAMES
from tacdex.control.pusher_slider.plants import command_velocity
from tacdex.control.pusher_slider.trajectories import Reference
from tacdex.errors import SolverError

log = logging.getLogger(__name__)

#: Event kinds counted in :attr:`RunResult.events`.
EVENT_KINDS = ("solver_error", "fallback_shifted_plan", "fallback_stop")


@dataclass
class RunResult:
    """Everything a closed-loop run recorded.

    Arrays are per controller step ``k = 0..n-1`` unless noted; ``states`` has ``n + 1``
    rows (the state before each step and after the last).
    """

    controller: str
    plant: str
    reference: Reference
    t: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    pusher_vel: np.ndarray
    modes: np.ndarray
    solve_time_s: np.ndarray
    solve_cpu_s: np.ndarray
    schedules: list[np.ndarray]
    events: dict[str, int] = field(default_factory=dict)
    event_log: list[dict] = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    # ----------------------------------------------------------------- metrics
    def position_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(times, errors_m)`` at the reference's evaluation samples within the run."""
        ref = self.reference
        te = ref.eval_t
        keep = (te >= self.t[0] - 1e-9) & (te <= self.t[-1] + 1e-9)
        te = te[keep]
        xs = np.interp(te, self.t, self.states[:, 0])
        ys = np.interp(te, self.t, self.states[:, 1])
        err = np.hypot(xs - ref.eval_xy[keep, 0], ys - ref.eval_xy[keep, 1])
        return te, err

    def lateral_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(times, signed lateral error_m)`` to the nominal path (nominal-frame ``e_y``)."""
        ref = self.reference
        n = self.states.shape[0]
        d = self.states[:, :2] - ref.x[:n, :2]
        th = ref.x[:n, 2]
        ey = -np.sin(th) * d[:, 0] + np.cos(th) * d[:, 1]
        return self.t, ey

    def metrics(self) -> dict:
        """Tracking and timing figures (JSON-ready, display units in the key names)."""
        te, err = self.position_errors()
        st = self.solve_time_s[np.isfinite(self.solve_time_s)]
        ref = self.reference
        out: dict = {
            "rms_err_mm": float(np.sqrt(np.mean(err**2)) * 1e3) if err.size else math.nan,
            "max_err_mm": float(np.max(err) * 1e3) if err.size else math.nan,
        }
        if ref.name == "line":
            t3 = ref.t[0] + 3.0
            out["final_err_mm"] = float(np.interp(t3, te, err) * 1e3)
            tl, ey = self.lateral_errors()
            after = tl >= t3 - 1e-9
            out["lateral_err_at_3s_mm"] = float(abs(np.interp(t3, tl, ey)) * 1e3)
            out["max_lateral_err_after_3s_mm"] = (
                float(np.max(np.abs(ey[after])) * 1e3) if np.any(after) else math.nan
            )
            out["err_at_end_mm"] = float(err[-1] * 1e3)
        else:
            out["final_err_mm"] = float(err[-1] * 1e3) if err.size else math.nan
        out["solve_ms_median"] = float(np.median(st) * 1e3) if st.size else math.nan
        out["solve_ms_p95"] = float(np.percentile(st, 95) * 1e3) if st.size else math.nan
        out["solve_ms_max"] = float(np.max(st) * 1e3) if st.size else math.nan
        sc = self.solve_cpu_s[np.isfinite(self.solve_cpu_s)]
        out["solve_cpu_ms_median"] = float(np.median(sc) * 1e3) if sc.size else math.nan
        out["solve_cpu_ms_p95"] = float(np.percentile(sc, 95) * 1e3) if sc.size else math.nan
        counts = {name: int(np.sum(self.modes == i)) for i, name in enumerate(MODE_NAMES)}
        counts["none"] = int(np.sum(self.modes < 0))
        out["mode_counts"] = counts
        out["events"] = dict(self.events)
        if self.extra.get("status_counts"):
            out["solver_status_counts"] = dict(self.extra["status_counts"])
        out["steps"] = int(self.inputs.shape[0])
        out["duration_s"] = float(self.t[-1] - self.t[0])
        return out


def run_closed_loop(
    controller: HybridMPC,
    plant,
    model: PusherSliderModel,
    reference: Reference,
    x0: np.ndarray | None = None,
    *,
    n_steps: int | None = None,
    on_step=None,
) -> RunResult:
    """Run ``controller`` on ``plant`` along ``reference``.

    Args:
        controller: a hybrid MPC bound to ``reference``.
        plant: :class:`~tacdex.control.pusher_slider.plants.ModelPlant` or
            :class:`~tacdex.control.pusher_slider.plants.PybulletPlant`.
        model: the controller's model (turns force inputs into pusher velocities).
        x0: initial state (default ``reference.x0``).
        n_steps: number of periods (default ``reference.n_run``).
        on_step: optional callback ``on_step(k, x, step_or_None)`` (e.g. shadow solvers).
    """
    n = reference.n_run if n_steps is None else int(n_steps)
    dt = reference.dt
    x0 = reference.x0 if x0 is None else np.asarray(x0, dtype=float)
    controller.reset()
    plant.reset(x0)
    nu = model.nu
    states = np.zeros((n + 1, 4))
    inputs = np.zeros((n, nu))
    vels = np.zeros((n, 2))
    modes = np.full(n, -1, dtype=np.int64)
    times = np.full(n, np.nan)
    cpu = np.full(n, np.nan)
    schedules: list[np.ndarray] = []
    events = dict.fromkeys(EVENT_KINDS, 0)
    event_log: list[dict] = []
    last_plan: np.ndarray | None = None
    last_plan_k = 0
    last_sched: np.ndarray | None = None
    status_counts: dict[str, int] = {}
    x = plant.state()
    states[0] = x
    for k in range(n):
        step: ControlStep | None = None
        try:
            step = controller.step(k, x)
            u = step.u
            times[k] = step.solve_time_s
            cpu[k] = step.solve_cpu_s
            last_plan, last_plan_k, last_sched = step.plan_u, k, step.schedule
            modes[k] = step.mode
            schedules.append(step.schedule)
            for key in ("miqp_status", "source"):
                if key in step.info:
                    tag = f"{key}:{step.info[key]}"
                    status_counts[tag] = status_counts.get(tag, 0) + 1
            if step.info.get("stick_fallback"):
                status_counts["lms_stick_fallback"] = status_counts.get("lms_stick_fallback", 0) + 1
        except SolverError as exc:
            events["solver_error"] += 1
            age = k - last_plan_k
            if last_plan is not None and age < last_plan.shape[0]:
                u = last_plan[age]
                modes[k] = int(last_sched[age]) if last_sched is not None else -1
                events["fallback_shifted_plan"] += 1
                kind = "fallback_shifted_plan"
            else:
                u = np.zeros(nu)
                events["fallback_stop"] += 1
                kind = "fallback_stop"
            event_log.append({"step": k, "kind": kind, "status": str(exc.status)})
            log.warning("step %d: %s (%s); %s", k, type(exc).__name__, exc.status, kind)
        if on_step is not None:
            on_step(k, x, step)
        u = np.asarray(u, dtype=float)
        if np.allclose(u, 0.0):
            v = np.zeros(2)
        else:
            v = command_velocity(model, x, u)
        inputs[k] = u
        vels[k] = v
        plant.apply(v, dt)
        x = plant.state()
        states[k + 1] = x
    t = reference.t[0] + np.arange(n + 1) * dt
    return RunResult(
        controller=controller.name,
        plant=getattr(plant, "name", type(plant).__name__),
        reference=reference,
        t=t,
        states=states,
        inputs=inputs,
        pusher_vel=vels,
        modes=modes,
        solve_time_s=times,
        solve_cpu_s=cpu,
        schedules=schedules,
        events=events,
        event_log=event_log,
        extra={"status_counts": status_counts},
    )
