"""Execute one primitive on the dual-palm world, closed on tactile feedback.

Timeline (simulated time, one control tick per sensor frame): *approach* (palms move from a
stand-off onto the box; in ``tactile`` / ``oracle`` mode a guarded move that stops where the
sensor sees contact, which also measures the box's scale), *press* (press depth ramps to the
planned normal force), *execute* (the plan's samples at the nominal speed), *release* (palms
back off), *settle*.

Each tick during contact: both palms' frames -> :class:`~tacdex.control.tactile_loop.
TactileSensing` (contact estimates + object belief) -> contact-state controller (QP1 + QP2)
whose normal-force increments change the press depth (``dn / k`` with ``k`` the gel's press
stiffness) -> object-state control: the estimated box pose is compared with the plan's and
the palms' remaining trajectory is re-planned from it (an integrating correction ``E``
applied to the nominal palm poses, planar for primitives on the table), MPC-style.
The controllers' palm-angle increments re-angle the palm about its normal only through this
object-state correction (applying both would count one rotation twice); they are logged.

Ground truth is read only to evaluate (final errors, drop) and in ``oracle`` mode.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from tacdex.control.contact_controller import ContactStateController
from tacdex.control.placements import down_face
from tacdex.control.setups import grasp_setup, pivot_setup, pull_setup
from tacdex.control.tactile_loop import FEEDBACK_MODES, TactileSensing
from tacdex.control.tasks import Task
from tacdex.control.timeline import Timeline, contact_span, slice_plan, view_shifts
from tacdex.errors import ConfigError

#: Planned palm normal force per primitive (N), inside the setups' limits.
PLANNED_FORCE_N = {"push": 1.0, "pull": 3.0, "pivot": 3.0, "grasp": 4.0}
#: Furthest a guarded approach searches past the planned contact surface (m).
SEARCH_M = 0.02
#: Consecutive frames that must show contact to end a guarded approach (one noisy frame
#: can show a false contact); a palm stops moving at the first frame that shows contact.
TOUCH_FRAMES = 2
#: Hard cap on control ticks of one execution.
MAX_TICKS = 5000


@dataclass(frozen=True)
class ExecutionConfig:
    """Execution settings.

    Attributes:
        feedback: ``tactile``, ``none`` or ``oracle``.
        speed_m_s: nominal speed along the plan (m/s).
        turn_rate_rad_s: nominal rotation rate along the plan (rad/s).
        standoff_m: palm stand-off before contact and after release (m).
        approach_s, press_s, release_s, settle_s: phase durations (s).
        correction_gain: fraction of the estimated pose error corrected per tick, (0, 1].
        max_lost_frames: consecutive frames without a usable estimate that abort.
    """

    feedback: str = "tactile"
    speed_m_s: float = 0.04
    turn_rate_rad_s: float = 0.8
    standoff_m: float = 0.004
    approach_s: float = 0.27
    press_s: float = 0.15
    release_s: float = 0.1
    settle_s: float = 0.2
    correction_gain: float = 0.2
    max_lost_frames: int = 45

    def __post_init__(self) -> None:
        if self.feedback not in FEEDBACK_MODES:
            raise ConfigError("feedback", self.feedback, f"one of {FEEDBACK_MODES}")
        for name in (
            "speed_m_s",
            "turn_rate_rad_s",
            "standoff_m",
            "approach_s",
            "press_s",
            "release_s",
            "settle_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(name, v, "a finite value > 0")
        if not (0.0 < self.correction_gain <= 1.0):
            raise ConfigError("correction_gain", self.correction_gain, "(0, 1]")
        if not (isinstance(self.max_lost_frames, int) and self.max_lost_frames >= 1):
            raise ConfigError("max_lost_frames", self.max_lost_frames, "an integer >= 1")


@dataclass
class ExecutionResult:
    """Outcome of one execution (SI units; JSON keys carry display units)."""

    success: bool
    pos_err_m: float
    rot_err_rad: float
    pose_est_err_m: float
    pose_est_err_rad: float
    slip_events: int
    loop_hz: float
    dropped: bool
    aborted: bool
    ticks: int
    sim_time_s: float
    wall_s: float
    counts: dict[str, int] = field(default_factory=dict)
    events: list[dict[str, object]] = field(default_factory=list)

    def as_json(self) -> dict[str, object]:
        """The ``tacdex run --json`` fields."""
        return {
            "success": bool(self.success),
            "pos_err_mm": round(self.pos_err_m * 1e3, 4),
            "rot_err_deg": round(math.degrees(self.rot_err_rad), 4),
            "pose_est_err_mm": round(self.pose_est_err_m * 1e3, 4),
            "pose_est_err_deg": round(math.degrees(self.pose_est_err_rad), 4),
            "slip_events": int(self.slip_events),
            "loop_hz": round(self.loop_hz, 2),
            "real_time_factor": round(self.sim_time_s / max(self.wall_s, 1e-9), 4),
            "dropped": bool(self.dropped),
            "aborted": bool(self.aborted),
            "ticks": int(self.ticks),
            "events": {k: int(v) for k, v in sorted(self.counts.items())},
        }


def _tz(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def pose_error(X_a: np.ndarray, X_b: np.ndarray, planar: bool = True) -> tuple[float, float]:
    """(position error (m), rotation angle error (rad)); planar: position in x-y only."""
    d = X_a[:3, 3] - X_b[:3, 3]
    pos = float(np.linalg.norm(d[:2] if planar else d))
    rot = float(Rotation.from_matrix(X_a[:3, :3] @ X_b[:3, :3].T).magnitude())
    return pos, rot


def controller_setup(task: Task, world_cfg) -> object | None:
    """The contact-state controller's setup for the task (nominal box), None for push."""
    b = task.box
    h = b.height_on(task.start.face)
    if task.primitive == "pull":
        return pull_setup(b.size_m[0], h, b.mass_kg, 0.5, 0.15)
    if task.primitive == "grasp":
        return grasp_setup(b.size_m[0], h, b.mass_kg, 0.5)
    if task.primitive == "pivot":
        return pivot_setup(b.size_m[0], h, b.mass_kg, mu_palm=0.5, mu_table=0.15)
    return None


def correction(X_est: np.ndarray, X_plan: np.ndarray, gain: float, planar: bool) -> np.ndarray:
    """World transform moving the palms a ``gain`` fraction so the box goes from the
    estimated pose towards the planned one: x, y and the rotation (planar: yaw only)."""
    R = X_plan[:3, :3] @ X_est[:3, :3].T
    d = X_plan[:3, 3] - X_est[:3, 3]
    rv = Rotation.from_matrix(R).as_rotvec()
    if planar:
        rv = np.array([0.0, 0.0, rv[2]])
    d = np.array([d[0], d[1], 0.0])  # heights are set by the table and the plan
    C = np.eye(4)
    C[:3, :3] = Rotation.from_rotvec(gain * rv).as_matrix()
    p = X_est[:3, 3]
    C[:3, 3] = p - C[:3, :3] @ p + gain * d
    return C


Hook = Callable[[dict[str, object]], None]


def _face_prior(X_SO: np.ndarray, size_m: tuple[float, float, float]) -> np.ndarray:
    """Shift a prior belief along the sensor normal so the box face touches the gel."""
    R = X_SO[:3, :3]
    nb = R.T @ np.array([0.0, 0.0, -1.0])
    axis = int(np.argmax(np.abs(nb)))
    p = np.zeros(3)
    p[axis] = math.copysign(0.5 * size_m[axis], nb[axis])
    out = X_SO.copy()
    out[2, 3] -= (X_SO @ np.append(p, 1.0))[2]
    return out


def touch_scale(task: Task, surface: list[float]) -> float:
    """Box scale factor from the guarded approach: where the palms found the box.

    ``surface[j]`` is how far past its planned contact surface palm ``j`` moved before it
    touched (m). Pull: the top palm measures the height; pivot: the top palm (palm 1);
    grasp: the two palms measure the width along the grasp axis; push: no measurement (1).
    Assumes the nominal proportions (the protocol scales all extents by one factor).
    """
    h = task.box.height_on(task.start.face)
    if task.primitive == "pull":
        return max(0.5, (h - surface[0]) / h)
    if task.primitive == "pivot":
        return max(0.5, (h - surface[1]) / h)
    if task.primitive == "grasp":  # the grasp axis: palm 0's normal in the box frame
        axis = int(np.argmax(np.abs(task.plan.palm_in_object(0)[0][:3, 2])))
        w = task.box.extent(axis)
        return max(0.5, (w - surface[0] - surface[1]) / w)
    return 1.0


def _balanced(task: Task, ests: list) -> list:
    """Grasp: the two opposing palms' normal forces are equal at equilibrium, so QP1 gets
    their mean (measured forces that differ make its fixed-force balance infeasible)."""
    if task.primitive != "grasp" or not all(e.has_force for e in ests):
        return ests
    from dataclasses import replace

    mean = float(np.mean([e.normal_force_n for e in ests]))
    return [replace(e, normal_force_n=mean) for e in ests]


def _touching(e, frame, mode: str) -> bool:
    if mode == "oracle":
        return frame is not None and float(frame.normal_force_n) > 0.05
    return e.in_contact


def execute(
    world, task: Task, config: ExecutionConfig, hook: Hook | None = None
) -> ExecutionResult:
    """Run ``task`` on a :class:`~tacdex.sim.palm_world.PalmWorld` (box already placed).

    Phases: ``approach`` (guarded in tactile / oracle mode: each palm moves along its normal
    until its sensor sees contact, at most ``SEARCH_M`` past the planned surface; open loop
    in ``none`` mode), ``press``, ``execute``, ``release``, ``settle``. ``hook`` (optional)
    receives a dict per tick for recording. Never raises on estimator or QP failures.
    """
    from tacdex.sim.palm import SimPalm

    wcfg = world.config
    plan = task.plan
    n = len(plan.palms)
    palms = [SimPalm(world, j) for j in range(n)]
    span = contact_span(plan)
    tl = Timeline(slice_plan(plan, span), config.speed_m_s, config.turn_rate_rad_s)
    shifts = view_shifts(plan, task.box)
    k = wcfg.face_stiffness_n_per_m
    force_plan = PLANNED_FORCE_N[task.primitive]
    press = [force_plan / k] * n
    # never press deeper than half the gel: an edge contact is stiffer per point than a face
    max_press = 0.5e-3 * wcfg.sensor.gel_thickness_mm
    sensing = TactileSensing(
        config.feedback, task.box.size_m, wcfg.sensor.footprint_m, n, k, _belief_config(wcfg)
    )
    setup = controller_setup(task, wcfg)
    ctrl = ContactStateController(setup) if setup is not None else None
    planar = task.primitive != "grasp"
    E = np.eye(4)
    counts: Counter[str] = Counter()
    dt = 1.0 / wcfg.sensor_hz
    back = config.standoff_m + 0.004
    surface = [-back] * n  # palm offset along its normal where contact was found (m)
    # a pushed box slides away from a searching palm: push approaches open loop
    guarded = config.feedback != "none" and task.primitive != "push"
    found = [not guarded] * n
    streak = [0] * n
    v_app = config.standoff_m / config.approach_s
    for j in range(n):
        world.teleport_palm(j, tl.palm(j, 0.0) @ _tz(*shifts[j], -back))
    base = world.t_s
    state, t_state = "approach", 0.0
    slipping = [False] * n
    slip_events = lost_run = ticks = 0
    aborted = dropped = False
    est_err = (math.nan, math.nan)
    wall0 = time.perf_counter()
    s = 0.0
    while state != "done":
        ticks += 1
        t = ticks * dt
        frames = [_safe_read(p, counts) for p in palms]
        X_WS = [p.pose() for p in palms]
        X_plan = tl.object(s)
        holding = state in ("press", "execute")
        if holding and sensing.belief.X_SO[0] is None:
            size = task.box.size_m
            if config.feedback == "tactile":  # box scale from where the palms touched
                size = tuple(v * touch_scale(task, surface) for v in size)
                sensing.set_size(size)
            for j in range(n):  # prior at first contact: the box is where the plan says
                prior = np.linalg.inv(X_WS[j]) @ E @ X_plan
                sensing.init_belief(j, _face_prior(prior, size))
        ests = [
            sensing.estimate(j, frames[j], press[j] if holding else 0.0, update_belief=holding)
            for j in range(n)
        ]
        truth = world.box_pose()
        X_est = sensing.object_pose(X_WS, truth, E @ X_plan)
        cmd_status = state
        if state == "approach":
            for j in range(n):
                touched = _touching(ests[j], frames[j], config.feedback)
                streak[j] = streak[j] + 1 if touched else 0
                if not found[j] and streak[j] >= TOUCH_FRAMES:
                    found[j] = True
                elif not found[j] and not touched:  # a palm that feels contact waits
                    surface[j] += v_app * dt
                    if surface[j] > SEARCH_M:
                        aborted = True
                        counts["abort_no_contact"] += 1
            if not guarded:
                surface = [min(v + v_app * dt, 0.0) for v in surface]
                found = [True] * n
                if surface[0] >= 0.0:
                    state, t_state = "press", t
            elif all(found):
                state, t_state = "press", t
            if aborted:
                state, t_state = "release", t
        elif state == "press" and t - t_state >= config.press_s:
            state, t_state = "execute", t
        elif state == "execute":
            s = t - t_state
            est_err = pose_error(X_est, truth, planar=False)
            if config.feedback != "none":
                for j, e in enumerate(ests):
                    if e.slipping and not slipping[j]:
                        slip_events += 1
                    slipping[j] = e.slipping
                if ctrl is not None:
                    planned = [
                        sensing.planned(np.linalg.inv(X_WS[j]) @ E @ X_plan, force_plan)
                        for j in range(n)
                    ]
                    cmd = ctrl.step(_balanced(task, ests), planned, t)
                    cmd_status = cmd.status
                    if cmd.status == "ok":
                        for j in range(n):
                            press[j] = float(
                                np.clip(
                                    press[j] + cmd.delta_normal_n[j] / k,
                                    0.0,
                                    min(setup.limits.normal_force_max_n / k, max_press),
                                )
                            )
                # a frame that failed to render is no evidence of lost contact: hold only
                seen = all(f is not None for f in frames)
                if any(e.in_contact for e in ests):
                    lost_run = 0
                elif seen:
                    lost_run += 1
                if lost_run > config.max_lost_frames and task.primitive != "push":
                    aborted = True  # a pusher that loses contact just catches up: no abort
                    counts["abort_lost_contact"] += 1
                usable = any(e.valid for e in ests) or config.feedback == "oracle"
                if usable:  # else hold: no correction from a frame that showed nothing usable
                    E = correction(X_est, X_plan, config.correction_gain, planar) @ E
                else:
                    counts["hold"] += 1
            if task.primitive == "grasp" and truth[2, 3] < X_plan[2, 3] - 0.015:
                dropped = True
            if s >= tl.duration_s or aborted:
                s = min(s, tl.duration_s)
                state, t_state = "release", t
        elif state == "release" and t - t_state >= config.release_s:
            state, t_state = "settle", t
        elif state == "settle" and t - t_state >= config.settle_s:
            state = "done"
        for j in range(n):
            z = surface[j]
            if state == "press":
                z += press[j] * min((t - t_state) / config.press_s, 1.0)
            elif state == "execute":
                z += press[j]
            elif state in ("release", "settle"):
                u = min((t - t_state) / config.release_s, 1.0) if state == "release" else 1.0
                z += press[j] * (1 - u) - back * u
            palms[j].command(E @ tl.palm(j, s) @ _tz(*shifts[j], z))
        if hook is not None:
            hook(
                {
                    "t_s": world.t_s,
                    "frames": frames,
                    "estimates": ests,
                    "X_WS": X_WS,
                    "truth": truth,
                    "X_est": X_est,
                    "X_plan": X_plan,
                    "press_m": list(press),
                    "status": cmd_status,
                    "perception": sensing.last_perception,
                    "size_m": world.config.box_size_m,
                    "state": state,
                }
            )
        world.step_until(base + ticks * dt)
        if ticks > MAX_TICKS:
            counts["abort_timeout"] += 1
            aborted = True
            break
    wall = time.perf_counter() - wall0
    final = world.box_pose()
    goal = task.goal.matrix(task.box)
    pos_err, rot_err = pose_error(final, goal, planar=True)
    if down_face(final[:3, :3]) != task.goal.face:
        dropped = True
    counts.update(sensing.counts)
    if ctrl is not None:
        counts.update({f"qp_{k_}": v for k_, v in ctrl.counts.items()})
    success = pos_err <= 0.003 and rot_err <= math.radians(2.0) and not dropped and not aborted
    return ExecutionResult(
        success,
        pos_err,
        rot_err,
        est_err[0],
        est_err[1],
        slip_events,
        ticks / max(wall, 1e-9),
        dropped,
        aborted,
        ticks,
        ticks * dt,
        wall,
        dict(counts),
        list(ctrl.events) if ctrl is not None else [],
    )


def _belief_config(wcfg):
    from tacdex.control.object_belief import BeliefConfig
    from tacdex.control.tactile_loop import calibrate_edge_bias

    key = (wcfg.sensor_scale, wcfg.image_noise)
    if key not in _BIAS_CACHE:
        _BIAS_CACHE[key] = calibrate_edge_bias(wcfg.sensor, wcfg.options)
    return BeliefConfig(edge_bias_m=_BIAS_CACHE[key])


_BIAS_CACHE: dict[tuple[int, bool], float] = {}


def _safe_read(palm, counts: Counter[str]):
    from tacdex.errors import TacdexError

    try:
        return palm.read()
    except (TacdexError, ValueError) as exc:
        counts["sensor_error"] += 1
        del exc
        return None
