"""Execute one primitive on the dual-palm world, closed on tactile feedback.

Timeline (simulated time): *approach* (palms move from a stand-off onto the box; in
``tactile`` / ``oracle`` mode a guarded move that stops where the sensor sees contact, which
also measures the box's scale), *press* (press depth ramps to the planned normal force),
*execute* (the plan's samples at the nominal speed), *release* (palms back off), *settle*.

Pull re-touch: the first touch measures the box's height, hence its scale (the protocol
scales all extents by one factor); when the corner the top palm should see is then
predicted more than 2 mm from where the camera is meant to see it, the palm backs off,
moves there and touches again (tactile exploration), so both corner edges are in view.

Two rates: the control tick runs at the physics rate (240 Hz default: the plan is
re-interpolated and both palms are commanded every physics step); the sensor rate (90 Hz
default) paces everything that needs a tactile frame.
Each sensor frame during contact: both palms' frames -> :class:`~tacdex.control.tactile_loop.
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
from dataclasses import dataclass, field, replace

import numpy as np

from tacdex.control.contact_controller import ContactStateController
from tacdex.control.loop_parts import (
    Hook,
    StageClock,
    balanced,
    belief_config,
    controller_setup,
    correction,
    face_prior,
    pose_error,
    pull_view_shift,
    safe_read,
    touch_scale,
    touching,
    tz,
)
from tacdex.control.placements import down_face
from tacdex.control.primitives.trajectory import PrimitivePlan
from tacdex.control.replanning import (
    PROBE_CONFIG,
    PROBED,
    PUSH_REPLAN_FRAMES,
    probe_task,
    replanned_pivot,
    replanned_push,
    repushed,
)
from tacdex.control.tactile_loop import FEEDBACK_MODES, TactileSensing
from tacdex.control.tasks import Task
from tacdex.control.timeline import Timeline, contact_span, slice_plan, view_shifts
from tacdex.errors import ConfigError
from tacdex.sim.transforms import invert

#: Planned palm normal force per primitive (N), inside the setups' limits. The pivot's 4.5 N
#: was chosen on trials 0-39 of ``tacdex trial --primitive pivot --seed 7`` (14 failures at
#: 3 N, 6 at 4.5 N, 9 at 6 N, 23 at 1.5 N): with too little press the rear palm slips up
#: the face of a box that has not started to turn and loses it.
PLANNED_FORCE_N = {"push": 1.0, "pull": 3.0, "pivot": 4.5, "grasp": 4.0}
#: Furthest a guarded approach searches past the planned contact surface (m).
SEARCH_M = 0.02
#: Consecutive frames that must show contact to end a guarded approach (one noisy frame
#: can show a false contact); a palm stops moving at the first frame that shows contact.
TOUCH_FRAMES = 2
#: Pull re-touch: how far the palm backs off (m) before it moves to the corner view of the
#: box size measured at first touch, and the smallest view error (m) worth a re-touch.
RETOUCH_BACKOFF_M = 0.002
RETOUCH_MIN_M = 0.002
#: Frames the palm waits backed off before it moves sideways (it must clear the box first).
RETOUCH_WAIT_FRAMES = 3
#: Primitives that go on when their palms see no contact for ``max_lost_frames``: a face
#: pressed over the whole gel shows no edge and no shading gradient, so the estimators see
#: no contact (a pusher's palm throughout; a pivot's palms once the box's faces cover
#: both gels late in the turn, traced on trial 15 of ``tacdex trial --primitive pivot
#: --seed 7``: both palms pressed, 45 frames seen as no contact, aborted); a pusher that
#: loses contact just catches up, a pivot's palms follow the plan (the loop holds its
#: correction while nothing is seen).
UNSEEN_FACES = ("push", "pivot")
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
        max_frames: stop after this many sensor frames (0: run to the end); a stopped
            execution is not a success (a preview, e.g. a short demo).
        localise: before a grasp, a push or a pivot, locate the box by touch (see
            :func:`probe_task`); in ``oracle`` mode the true pose and size are used instead.
        replan_pivot: once a pivot's palms have touched the box, re-plan it for the box
            they found (:func:`replanned_pivot`); False: the nominal plan.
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
    max_frames: int = 0
    localise: bool = True
    replan_pivot: bool = True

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
        if not (isinstance(self.max_frames, int) and self.max_frames >= 0):
            raise ConfigError("max_frames", self.max_frames, "an integer >= 0 (0: no limit)")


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
    frames: int = 0
    time_fraction: dict[str, float] = field(default_factory=dict)
    #: the last estimated box pose X_WO (4 x 4) and extents (m) during contact, if any
    estimate: np.ndarray | None = None
    size_m: tuple[float, ...] | None = None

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
            "frame_hz": round(self.frames / max(self.wall_s, 1e-9), 2),
            "real_time_factor": round(self.sim_time_s / max(self.wall_s, 1e-9), 4),
            "dropped": bool(self.dropped),
            "aborted": bool(self.aborted),
            "ticks": int(self.ticks),
            "frames": int(self.frames),
            "time_fraction": {k: round(v, 4) for k, v in self.time_fraction.items()},
            "events": {k: int(v) for k, v in sorted(self.counts.items())},
        }


def palm_target(
    E: np.ndarray, tl: Timeline, j: int, s: float, shift: np.ndarray, z: float
) -> np.ndarray:
    """World pose commanded to palm ``j`` (4 x 4): its plan pose at ``s`` (s) moved by the
    object-state correction ``E``, its view ``shift`` and ``z`` (m) along its normal."""
    X = E @ tl.palm(j, s) @ shift
    X[:3, 3] += z * X[:3, 2]
    return X


def execute(
    world, task: Task, config: ExecutionConfig, hook: Hook | None = None
) -> ExecutionResult:
    """Run ``task`` on a :class:`~tacdex.sim.palm_world.PalmWorld` (box already placed).

    Two rates: the control tick runs at the physics rate (each tick re-interpolates the
    plan, commands both palms and steps the physics once); at the sensor rate both palms'
    frames are rendered and estimated, the object belief is updated, the contact-state
    controller (QP1 + QP2) runs and the object-state correction is applied (the issue's
    "each sensor frame"; a push is re-planned from the estimate instead, see
    :func:`repushed`). Phases: ``approach`` (guarded in tactile / oracle mode: each palm
    moves along its normal until its sensor sees contact, at most ``SEARCH_M`` past the
    planned surface; open loop in ``none`` mode), ``press``, ``execute``, ``release``,
    ``settle``. ``hook`` (optional) receives a dict per sensor frame for recording. Never
    raises on estimator or QP failures.

    The loop runs on one core: numpy's BLAS is held to one thread meanwhile
    (``threadpoolctl``), since its threads for the frame-sized vector products of the
    renderer and the estimators only wait for each other, and for any other process on
    the machine (on this 2-core machine with one core busy, a grasp ran at 0.44-0.68x real
    time with the default threads and 1.02x with one); so is OpenCV's thread pool, which
    the same frames do not repay either (results are the same with either count).
    """
    import cv2
    from threadpoolctl import threadpool_limits

    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return _execute(world, task, config, hook)
    finally:
        cv2.setNumThreads(threads)


def _execute(
    world, task: Task, config: ExecutionConfig, hook: Hook | None = None
) -> ExecutionResult:
    """:func:`execute` without the thread limit (already in place)."""
    return _Execution(world, task, config, hook).run()


class _Execution:
    """One execution's loop state: built before the first tick, then :meth:`run` ticks it.

    Each control tick commands both palms (:meth:`_command`) and steps the physics once;
    when a sensor frame is due, :meth:`_sensor_frame` reads and estimates both palms and
    hands the frame to the current phase: :meth:`_approach` (the guarded move onto the
    box), the timed press, :meth:`_track` (contact-state and object-state control while
    the plan executes), the timed release and settle.
    """

    def __init__(
        self, world, task: Task, config: ExecutionConfig, hook: Hook | None = None
    ) -> None:
        from tacdex.sim.palm import SimPalm

        self.world, self.config, self.hook = world, config, hook
        wcfg = world.config
        self.wall0 = time.perf_counter()
        self.counts: Counter[str] = Counter()
        self.probe: ExecutionResult | None = None
        located = None  # (X_WO, size_m) of the box found before the primitive starts
        if config.localise and task.primitive in PROBED and config.feedback != "none":
            if config.feedback == "oracle":
                located = (world.box_pose(), tuple(wcfg.box_size_m))
            else:
                probe_config = replace(config, **PROBE_CONFIG)
                self.probe = _execute(world, probe_task(task), probe_config, hook)
                self.counts.update({f"probe_{k_}": v for k_, v in self.probe.counts.items()})
                if self.probe.estimate is not None and not self.probe.aborted:
                    located = (self.probe.estimate, self.probe.size_m)
            if located is not None and task.primitive == "push":
                task = replanned_push(task, *located)  # a pusher cannot drag the box sideways
        self.located = located
        self.task = task
        plan = task.plan
        self.n = n = len(plan.palms)
        self.palms = [SimPalm(world, j) for j in range(n)]
        self.tl = self._timeline(plan)
        self.shifts = [tz(x, y, 0.0) for x, y in view_shifts(plan, task.box)]
        self.k = k = wcfg.face_stiffness_n_per_m
        self.force_plan = PLANNED_FORCE_N[task.primitive]
        self.press = [self.force_plan / k] * n
        # never press deeper than half the gel: an edge contact is stiffer per point than a face
        self.max_press = 0.5e-3 * wcfg.sensor.gel_thickness_mm
        self.sensing = TactileSensing(
            config.feedback, task.box.size_m, wcfg.sensor.footprint_m, n, k, belief_config(wcfg)
        )
        self.clock = StageClock()
        self.sensing.clock = self.clock.s
        self.setup = controller_setup(task, wcfg)
        self.ctrl = ContactStateController(self.setup) if self.setup is not None else None
        self.planar = task.primitive != "grasp"
        self.E = np.eye(4)
        if located is not None and task.primitive != "push":
            # the palms go where the touch found the box (its planar pose)
            self.E = correction(self.tl.object(0.0), located[0], 1.0, planar=True)
        self.dt = 1.0 / wcfg.sensor_hz  # sensor period (s)
        self.dt_ctrl = world.dt_s  # control tick = physics step (s)
        self.back = config.standoff_m + 0.004
        # palm offset along its normal where contact was found (m)
        self.surface = [-self.back] * n
        # a pushed box slides away from a searching palm: push approaches open loop (on the
        # box the probe found)
        self.guarded = config.feedback != "none" and task.primitive != "push"
        self.found = [not self.guarded] * n
        # a palm that backed off to re-touch must first be seen out of contact: frames of the
        # old touch (the palm still leaving, or lagging its command) do not find the surface
        self.clear = [True] * n
        self.streak = [0] * n
        self.v_app = config.standoff_m / config.approach_s
        # the palms start where their approach starts: the probe's correction E included (a
        # palm teleported to the nominal plan swept onto its corrected start in the first
        # frames, and brushing the box on the way read as the touch)
        for j in range(n):
            world.teleport_palm(j, palm_target(self.E, self.tl, j, 0.0, self.shifts[j], -self.back))
        self.state, self.t_state = "approach", 0.0
        self.retouch = task.primitive == "pull" and self.guarded  # one re-touch at most
        # (frame to move at, new view shift) of a re-touch under way
        self.pending: tuple[int, np.ndarray] | None = None
        self.slipping = [False] * n
        self.slip_events = self.lost_run = self.ticks = self.frames_n = 0
        self.aborted = self.dropped = self.stopped = False
        self.est_err = (math.nan, math.nan)
        self.max_ticks = int(MAX_TICKS * self.dt / self.dt_ctrl)
        self.X_last: np.ndarray | None = None
        self.size_last: tuple[float, ...] | None = None
        # frames the probe used already
        self.probed = self.probe.frames if self.probe is not None else 0
        if config.max_frames and self.probed >= config.max_frames:  # the preview ended there
            self.counts["stopped_early"] += 1
            self.stopped, self.state = True, "done"
        self.s = 0.0  # time along the plan (s)
        self.replanned_at = 0  # the sensor frame of the last push re-plan
        self.floor = [0.0] * n  # least press depth per palm (m), set every sensor frame

    def _timeline(self, plan: PrimitivePlan) -> Timeline:
        """The timeline of ``plan``'s part in contact (:func:`contact_span`) at the
        configured speeds."""
        config = self.config
        return Timeline(
            slice_plan(plan, contact_span(plan)), config.speed_m_s, config.turn_rate_rad_s
        )

    def run(self) -> ExecutionResult:
        """Tick until the settle phase ends (or an abort, the tick cap, ``max_frames``)."""
        config = self.config
        while self.state != "done":
            t = self.ticks * self.dt_ctrl  # time since the start of the execution (s)
            if t >= self.frames_n * self.dt - 1e-9:  # a sensor frame is due
                self._sensor_frame(t)
            self._command(t)
            c0 = time.perf_counter()
            self.world.step(1)
            self.clock.s["physics"] += time.perf_counter() - c0
            self.ticks += 1
            if self.ticks > self.max_ticks:
                self.counts["abort_timeout"] += 1
                self.aborted = True
                break
            if (
                config.max_frames
                and self.frames_n + self.probed >= config.max_frames
                and self.state != "done"
            ):
                self.counts["stopped_early"] += 1
                self.stopped = True
                break
        return self._result()

    def _sensor_frame(self, t: float) -> None:
        """Read and estimate both palms, advance the phase on what they show, record."""
        n, config, sensing, task = self.n, self.config, self.sensing, self.task
        self.frames_n += 1
        tf = self.frames_n * self.dt  # the phase clock advances in sensor periods
        c0 = time.perf_counter()
        frames = [safe_read(p, self.counts) for p in self.palms]
        self.clock.s["render"] += time.perf_counter() - c0
        X_WS = [p.pose() for p in self.palms]
        X_plan = self.tl.object(self.s)
        # least press depth per palm this frame (m): the gel's limit where the plan asks
        self.floor = [self.max_press if full else 0.0 for full in self.tl.full_press_at(self.s)]
        holding = self.state in ("press", "execute")
        if holding and sensing.belief.X_SO[0] is None:
            size = task.box.size_m
            if self.probe is not None and self.probe.size_m is not None:
                size = self.probe.size_m  # measured by the probing touch
                sensing.set_size(size)
            elif config.feedback == "tactile":  # box scale from where the palms touched
                size = tuple(v * touch_scale(task, self.surface) for v in size)
                sensing.set_size(size)
            for j in range(n):  # prior at first contact: the box is where the plan says
                prior = invert(X_WS[j]) @ self.E @ X_plan
                sensing.init_belief(j, face_prior(prior, size))
        ests = [
            sensing.estimate(j, frames[j], self.press[j] if holding else 0.0, holding)
            for j in range(n)
        ]
        truth = self.world.box_pose()
        X_est = sensing.object_pose(X_WS, truth, self.E @ X_plan)
        if holding and config.feedback == "tactile" and sensing.belief.X_SO[0] is not None:
            self.X_last, self.size_last = X_est, sensing.size_m
        status = self.state
        if self.state == "approach":
            self._approach(frames, ests, tf)
        elif self.state == "press" and tf - self.t_state >= config.press_s:
            self.state, self.t_state = "execute", tf
        elif self.state == "execute":
            status = self._track(t, tf, frames, ests, X_WS, X_plan, X_est, truth)
        elif self.state == "release" and tf - self.t_state >= config.release_s:
            self.state, self.t_state = "settle", tf
        elif self.state == "settle" and tf - self.t_state >= config.settle_s:
            self.state = "done"
        if self.hook is not None:
            self.hook(
                {
                    "t_s": self.world.t_s,
                    "frames": frames,
                    "estimates": ests,
                    "X_WS": X_WS,
                    "truth": truth,
                    "X_est": X_est,
                    "X_plan": X_plan,
                    "press_m": list(self.press),
                    "status": status,
                    "perception": sensing.last_perception,
                    "size_m": self.world.config.box_size_m,
                    "state": self.state,
                    # truth, for tracing: palm-box contact points (see palm_contacts)
                    "palm_contacts_W": [self.world.palm_contacts(j) for j in range(self.n)],
                }
            )

    def _approach(self, frames: list, ests: list, tf: float) -> None:
        """The guarded approach: each palm moves on until it sees contact (re-touch, re-plan
        of a pivot, aborts when nothing is found within ``SEARCH_M``)."""
        n, config, task = self.n, self.config, self.task
        found, clear, streak, surface = self.found, self.clear, self.streak, self.surface
        dt = self.dt
        for j in range(n):
            touched = touching(ests[j], frames[j], config.feedback)
            clear[j] = clear[j] or not touched
            counted = touched and clear[j] and self.pending is None
            streak[j] = streak[j] + 1 if counted else 0
            if not found[j] and streak[j] >= TOUCH_FRAMES:
                found[j] = True
            elif not found[j] and not touched and self.pending is None:
                surface[j] += self.v_app * dt  # a palm that feels contact waits
                if surface[j] > SEARCH_M:
                    self.aborted = True
                    self.counts["abort_no_contact"] += 1
            elif not found[j] and not clear[j] and self.pending is None:
                # in contact before its gel was ever seen clear (a box taller than
                # planned, met at the stand-off): a touch only counts after a clear
                # frame, so back off until the gel clears, then approach again
                surface[j] -= self.v_app * dt
                self.counts["approach_backoff_frames"] += 1
                if surface[j] < -SEARCH_M:
                    self.aborted = True
                    self.counts["abort_no_clear"] += 1
        if self.pending is not None and self.frames_n >= self.pending[0]:
            self.shifts[0], self.pending = self.pending[1], None  # backed off: move sideways
        if not self.guarded:
            self.surface = [min(v + self.v_app * dt, 0.0) for v in surface]
            self.found = [True] * n
            if self.surface[0] >= 0.0:
                self.state, self.t_state = "press", tf
        elif all(found) and self.retouch:
            # the touch measured the box's size: if its corner is not where the
            # camera should see it, back off, move there and touch again
            self.retouch = False
            shift = pull_view_shift(task, touch_scale(task, surface))
            if np.linalg.norm(shift[:2, 3] - self.shifts[0][:2, 3]) > RETOUCH_MIN_M:
                self.counts["retouch"] += 1
                surface[0] -= RETOUCH_BACKOFF_M
                found[0], streak[0], clear[0] = False, 0, False
                self.pending = (self.frames_n + RETOUCH_WAIT_FRAMES, shift)
            else:
                self.state, self.t_state = "press", tf
        elif all(found) and self.pending is None:
            if task.primitive == "pivot" and config.replan_pivot:
                # turn the box that was touched, about its own edge, onto the goal
                X_now = [
                    palm_target(self.E, self.tl, j, 0.0, self.shifts[j], surface[j])
                    for j in range(n)
                ]
                self.task = replanned_pivot(task, surface, X_now, self.located)
                self.tl = self._timeline(self.task.plan)
                self.shifts, self.surface, self.E = [np.eye(4)] * n, [0.0] * n, np.eye(4)
                self.counts["replan"] += 1
            self.state, self.t_state = "press", tf
        if self.aborted:
            self.state, self.t_state = "release", tf

    def _track(
        self,
        t: float,
        tf: float,
        frames: list,
        ests: list,
        X_WS: list[np.ndarray],
        X_plan: np.ndarray,
        X_est: np.ndarray,
        truth: np.ndarray,
    ) -> str:
        """One sensor frame while the plan executes: slip events, the contact-state
        controller's press changes, lost contact, the object-state correction (a push's
        re-plan), a dropped grasp. Returns the controller's status (the phase without one).
        """
        n, config, task, k = self.n, self.config, self.task, self.k
        status = self.state
        self.s = min(t - self.t_state, self.tl.duration_s)
        self.est_err = pose_error(X_est, truth, planar=False)
        if config.feedback != "none":
            for j, e in enumerate(ests):
                if e.slipping and not self.slipping[j]:
                    self.slip_events += 1
                self.slipping[j] = e.slipping
            if self.ctrl is not None:
                c0 = time.perf_counter()
                planned = [
                    self.sensing.planned(invert(X_WS[j]) @ self.E @ X_plan, self.force_plan)
                    for j in range(n)
                ]
                cmd = self.ctrl.step(balanced(task, ests), planned, tf)
                status = cmd.status
                if cmd.status == "ok":
                    limit = min(self.setup.limits.normal_force_max_n / k, self.max_press)
                    for j in range(n):
                        self.press[j] = float(
                            np.clip(self.press[j] + cmd.delta_normal_n[j] / k, 0.0, limit)
                        )
                self.clock.s["qp"] += time.perf_counter() - c0
            # a frame that failed to render is no evidence of lost contact: hold only
            seen = all(f is not None for f in frames)
            if any(e.in_contact for e in ests):
                self.lost_run = 0
            elif seen:
                self.lost_run += 1
            if self.lost_run > config.max_lost_frames and task.primitive not in UNSEEN_FACES:
                self.aborted = True
                self.counts["abort_lost_contact"] += 1
            usable = any(e.valid for e in ests) or config.feedback == "oracle"
            if not usable:  # hold: no correction from a frame that showed nothing
                self.counts["hold"] += 1
            elif task.primitive != "push":
                self.E = correction(X_est, X_plan, config.correction_gain, self.planar) @ self.E
            elif self.frames_n - self.replanned_at >= PUSH_REPLAN_FRAMES:
                new_task = repushed(task, X_est)
                self.replanned_at = self.frames_n
                if new_task is not None:
                    self.task = new_task
                    self.tl = Timeline(new_task.plan, config.speed_m_s, config.turn_rate_rad_s)
                    self.t_state, self.s = t, 0.0
                    self.counts["replan"] += 1
        if self.task.primitive == "grasp" and truth[2, 3] < X_plan[2, 3] - 0.015:
            self.dropped = True
        if t - self.t_state >= self.tl.duration_s or self.aborted:
            self.state, self.t_state = "release", tf
        return status

    def _command(self, t: float) -> None:
        """Every control tick: the plan at this instant, the press, both palms commanded."""
        config, state = self.config, self.state
        if state == "execute":
            self.s = min(max(t - self.t_state, 0.0), self.tl.duration_s)
        for j in range(self.n):
            z = self.surface[j]
            if state == "press":
                z += self.press[j] * min(max(t - self.t_state, 0.0) / config.press_s, 1.0)
            elif state == "execute":
                z += max(self.press[j], self.floor[j])
            elif state in ("release", "settle"):
                u = min(max(t - self.t_state, 0.0) / config.release_s, 1.0)
                u = u if state == "release" else 1.0
                z += self.press[j] * (1 - u) - self.back * u
            self.palms[j].command(palm_target(self.E, self.tl, j, self.s, self.shifts[j], z))

    def _result(self) -> ExecutionResult:
        """The outcome: final errors against the goal, counts, rates (the probe's included)."""
        wall = time.perf_counter() - self.wall0
        task, counts, probe = self.task, self.counts, self.probe
        final = self.world.box_pose()
        goal = task.goal.matrix(task.box)
        pos_err, rot_err = pose_error(final, goal, planar=True)
        dropped = self.dropped or down_face(final[:3, :3]) != task.goal.face
        counts.update(self.sensing.counts)
        if self.ctrl is not None:
            counts.update({f"qp_{k_}": v for k_, v in self.ctrl.counts.items()})
        success = (
            pos_err <= 0.003
            and rot_err <= math.radians(2.0)
            and not (dropped or self.aborted or self.stopped)
        )
        out = ExecutionResult(
            success,
            pos_err,
            rot_err,
            self.est_err[0],
            self.est_err[1],
            self.slip_events,
            self.ticks / max(wall, 1e-9),
            dropped,
            self.aborted,
            self.ticks,
            self.ticks * self.dt_ctrl,
            wall,
            dict(counts),
            list(self.ctrl.events) if self.ctrl is not None else [],
            self.frames_n,
            self.clock.fractions(wall),
            self.X_last,
            self.size_last,
        )
        if probe is not None:  # the probing touch is part of this execution's loop
            for k_, v in probe.time_fraction.items():
                if k_ in self.clock.s:
                    self.clock.s[k_] += v * probe.wall_s
            out.ticks += probe.ticks
            out.frames += probe.frames
            out.sim_time_s += probe.sim_time_s
            out.loop_hz = out.ticks / max(wall, 1e-9)
            out.time_fraction = self.clock.fractions(wall)
        return out
