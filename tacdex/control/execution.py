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
from tacdex.control.placements import PlanarPose, down_face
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
#: Primitives that first locate the box by a probing touch: a grasp's palms see only the
#: upper edge of the side faces, which leaves the box's yaw and its position along the faces
#: unobserved (a yawed face also touches a flat palm along one side only, so the squeeze
#: holds with a fraction of the planned force); a pusher's view shows no box edge at all,
#: and a pusher cannot correct the box sideways, so a push is re-planned from the probe; a
#: pivot is re-planned from the probe once its palms touch (:func:`replanned_pivot`): it
#: turns the box found about its own edge and slides and turns that edge onto the goal.
PROBED = ("grasp", "push", "pivot")
#: The probing touch: a short press, no object-state correction (the box must not move).
PROBE_CONFIG = {"localise": False, "correction_gain": 1e-3, "release_s": 0.1, "settle_s": 0.05}
#: Object-state control of a push: every this many sensor frames the push is re-planned
#: from the estimated box pose (MPC-style), while the box is further than
#: ``PUSH_REPLAN_STOP_M`` from the goal and the new path is at most ``PUSH_REPLAN_SLACK``
#: (factor, m) times the straight way left (a Dubins path that loops back is refused). A
#: pusher cannot drag the box sideways, so the rigid palm correction of the other primitives
#: would only turn the palm off the face.
PUSH_REPLAN_FRAMES = 9
PUSH_REPLAN_STOP_M = 0.015
PUSH_REPLAN_SLACK = (1.5, 0.02)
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


def probe_task(task: Task) -> Task:
    """A probing touch before ``task``: palm 0 presses the box's top face at a corner.

    A pull without motion (start = goal = the task's start): the guarded approach measures
    the box's height (its scale), the re-touch brings a corner into the camera's view, the
    press lets the object belief fit both corner edges: the box's full planar pose.
    """
    from tacdex.control.primitives import pull_plan

    start = task.start
    return Task("pull", task.box, start, start, pull_plan(task.box, start, start))


def located_start(X_WO: np.ndarray, face: int) -> PlanarPose:
    """The planar pose on ``face`` of a box found at ``X_WO`` (4 x 4): its centre's (x, y)
    and its yaw (an estimate need not be exactly level, unlike
    :meth:`PlanarPose.from_rotation`)."""
    from tacdex.control.placements import face_rotation

    m = X_WO[:3, :3] @ face_rotation(face).T
    return PlanarPose(float(X_WO[0, 3]), float(X_WO[1, 3]), math.atan2(m[1, 0], m[0, 0]), face)


def replanned_push(task: Task, X_WO: np.ndarray, size_m: tuple[float, ...]) -> Task:
    """The push re-planned from the box found at ``X_WO`` (4 x 4) with extents ``size_m``."""
    from tacdex.control.placements import Box
    from tacdex.control.primitives import push_plan

    box = Box(tuple(float(v) for v in size_m), task.box.mass_kg)
    start = located_start(X_WO, task.start.face)
    return Task("push", box, start, task.goal, push_plan(box, start, task.goal))


def repushed(task: Task, X_WO: np.ndarray) -> Task | None:
    """The push re-planned from the box estimated at ``X_WO`` (4 x 4) to the task's goal,
    keeping the palm's place across the face (:func:`plan_palm_offset_m`), or None near the
    goal, where the new path would loop (see ``PUSH_REPLAN_SLACK``) or where its turns need
    a push line beyond the pad's reach from there (:func:`pad_reaches`)."""
    from tacdex.control.primitives import push_path
    from tacdex.control.primitives.push import (
        face_extents,
        pad_reaches,
        plan_palm_offset_m,
        push_plan_along,
    )

    start = located_start(X_WO, task.start.face)
    goal = task.goal
    way = math.hypot(goal.x_m - start.x_m, goal.y_m - start.y_m)
    if way < PUSH_REPLAN_STOP_M:
        return None
    offset = plan_palm_offset_m(task.plan)
    way_path = push_path((start.x_m, start.y_m, start.yaw_rad), (goal.x_m, goal.y_m, goal.yaw_rad))
    if not pad_reaches(way_path, face_extents(task.box, start.face), offset):
        return None  # turns tighter than the palm, where it sits, can push the box round
    plan = push_plan_along(task.box, start.face, way_path, palm_offset_m=offset)
    path = plan.object.positions_m
    length = float(np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum())
    factor, extra = PUSH_REPLAN_SLACK
    if length > factor * way + extra:
        return None
    return Task("push", task.box, start, goal, plan)


def replanned_pivot(
    task: Task,
    surface: list[float],
    X_palms: list[np.ndarray],
    located: tuple[np.ndarray, tuple[float, ...]] | None = None,
) -> Task:
    """The pivot re-planned for the box the palms touched, landing on the goal.

    ``surface[j]`` is how far past its planned surface palm ``j`` found the box (m) and
    ``X_palms[j]`` its pose there (4 x 4). The box is where the probing touch ``located``
    it (pose X_WO and size) when given; otherwise the top palm's touch gives its scale
    (:func:`touch_scale`) and the rear palm's its position along the tipping direction.
    The box then turns about its own bottom edge, which slides and turns on the table so
    that the box lands on the goal (a box of another size or pose lands elsewhere), and
    the palms ride it rigidly from where they touch it.
    """
    from tacdex.control.placements import Box
    from tacdex.control.primitives.pivot import PIVOT_DIRECTIONS, pivot_direction, pivot_plan
    from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan

    box0, start0 = task.box, task.start
    objs = task.plan.object.matrices()
    moved = objs[-1, :2, 3] - objs[0, :2, 3]
    direction = max(PIVOT_DIRECTIONS, key=lambda k: float(pivot_direction(start0, k)[:2] @ moved))
    if located is not None:
        X_WO, size = located
        box = Box(tuple(float(v) for v in size), box0.mass_kg)
        start = located_start(X_WO, start0.face)
    else:
        d = pivot_direction(start0, direction)
        scale = touch_scale(task, surface)
        box = Box(tuple(v * scale for v in box0.size_m), box0.mass_kg)
        depth0 = float(np.abs(start0.rotation().T @ d) @ np.asarray(box0.size_m))
        rear = start0.position(box0) + (surface[0] - 0.5 * depth0) * d
        centre = rear + 0.5 * scale * depth0 * d
        start = PlanarPose(float(centre[0]), float(centre[1]), start0.yaw_rad, start0.face)
    plan = pivot_plan(box, start, direction, goal=task.goal)
    objs = plan.object.matrices()
    inv0 = invert(objs[0])
    palms = []
    for X_palm in X_palms:
        M = objs @ (inv0 @ X_palm)
        palms.append(PoseTrajectory.from_matrices(M[:, :3, 3], M[:, :3, :3]))
    return Task(
        "pivot",
        box,
        start,
        task.goal,
        PrimitivePlan("pivot", plan.object, tuple(palms), plan.phase, plan.full_press),
    )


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
    from tacdex.sim.palm import SimPalm

    wcfg = world.config
    wall0 = time.perf_counter()
    counts: Counter[str] = Counter()
    probe = None
    located = None  # (X_WO, size_m) of the box found before the primitive starts
    if config.localise and task.primitive in PROBED and config.feedback != "none":
        if config.feedback == "oracle":
            located = (world.box_pose(), tuple(wcfg.box_size_m))
        else:
            probe = _execute(world, probe_task(task), replace(config, **PROBE_CONFIG), hook)
            counts.update({f"probe_{k_}": v for k_, v in probe.counts.items()})
            if probe.estimate is not None and not probe.aborted:
                located = (probe.estimate, probe.size_m)
        if located is not None and task.primitive == "push":
            task = replanned_push(task, *located)  # a pusher cannot drag the box sideways
    plan = task.plan
    n = len(plan.palms)
    palms = [SimPalm(world, j) for j in range(n)]
    span = contact_span(plan)
    tl = Timeline(slice_plan(plan, span), config.speed_m_s, config.turn_rate_rad_s)
    shifts = [tz(x, y, 0.0) for x, y in view_shifts(plan, task.box)]
    k = wcfg.face_stiffness_n_per_m
    force_plan = PLANNED_FORCE_N[task.primitive]
    press = [force_plan / k] * n
    # never press deeper than half the gel: an edge contact is stiffer per point than a face
    max_press = 0.5e-3 * wcfg.sensor.gel_thickness_mm
    sensing = TactileSensing(
        config.feedback, task.box.size_m, wcfg.sensor.footprint_m, n, k, belief_config(wcfg)
    )
    clock = StageClock()
    sensing.clock = clock.s
    setup = controller_setup(task, wcfg)
    ctrl = ContactStateController(setup) if setup is not None else None
    planar = task.primitive != "grasp"
    E = np.eye(4)
    if located is not None and task.primitive != "push":
        # the palms go where the touch found the box (its planar pose)
        X_plan0 = Timeline(slice_plan(plan, span), 1.0, 1.0).object(0.0)
        E = correction(X_plan0, located[0], 1.0, planar=True)
    dt = 1.0 / wcfg.sensor_hz  # sensor period (s)
    dt_ctrl = world.dt_s  # control tick = physics step (s)
    back = config.standoff_m + 0.004
    surface = [-back] * n  # palm offset along its normal where contact was found (m)
    # a pushed box slides away from a searching palm: push approaches open loop (on the
    # box the probe found)
    guarded = config.feedback != "none" and task.primitive != "push"
    found = [not guarded] * n
    # a palm that backed off to re-touch must first be seen out of contact: frames of the
    # old touch (the palm still leaving, or lagging its command) do not find the surface
    clear = [True] * n
    streak = [0] * n
    v_app = config.standoff_m / config.approach_s
    # the palms start where their approach starts: the probe's correction E included (a
    # palm teleported to the nominal plan swept onto its corrected start in the first
    # frames, and brushing the box on the way read as the touch)
    for j in range(n):
        world.teleport_palm(j, palm_target(E, tl, j, 0.0, shifts[j], -back))
    state, t_state = "approach", 0.0
    retouch = task.primitive == "pull" and guarded  # one re-touch at most
    pending: tuple[int, np.ndarray] | None = None  # (frame to move at, new view shift)
    slipping = [False] * n
    slip_events = lost_run = ticks = frames_n = 0
    aborted = dropped = stopped = False
    est_err = (math.nan, math.nan)
    max_ticks = int(MAX_TICKS * dt / dt_ctrl)
    X_last = size_last = None
    probed = probe.frames if probe is not None else 0  # frames the probe used already
    if config.max_frames and probed >= config.max_frames:  # the preview ended in the probe
        counts["stopped_early"] += 1
        stopped, state = True, "done"
    s = 0.0
    replanned_at = 0  # the sensor frame of the last push re-plan
    cmd_status = state
    while state != "done":
        t = ticks * dt_ctrl  # time since the start of the execution (s)
        if t >= frames_n * dt - 1e-9:  # a sensor frame is due
            frames_n += 1
            tf = frames_n * dt  # the phase clock advances in sensor periods
            c0 = time.perf_counter()
            frames = [safe_read(p, counts) for p in palms]
            clock.s["render"] += time.perf_counter() - c0
            X_WS = [p.pose() for p in palms]
            X_plan = tl.object(s)
            # least press depth per palm this frame (m): the gel's limit where the plan asks
            floor = [max_press if full else 0.0 for full in tl.full_press_at(s)]
            holding = state in ("press", "execute")
            if holding and sensing.belief.X_SO[0] is None:
                size = task.box.size_m
                if probe is not None and probe.size_m is not None:
                    size = probe.size_m  # measured by the probing touch
                    sensing.set_size(size)
                elif config.feedback == "tactile":  # box scale from where the palms touched
                    size = tuple(v * touch_scale(task, surface) for v in size)
                    sensing.set_size(size)
                for j in range(n):  # prior at first contact: the box is where the plan says
                    prior = invert(X_WS[j]) @ E @ X_plan
                    sensing.init_belief(j, face_prior(prior, size))
            ests = [
                sensing.estimate(j, frames[j], press[j] if holding else 0.0, holding)
                for j in range(n)
            ]
            truth = world.box_pose()
            X_est = sensing.object_pose(X_WS, truth, E @ X_plan)
            if holding and config.feedback == "tactile" and sensing.belief.X_SO[0] is not None:
                X_last, size_last = X_est, sensing.size_m
            cmd_status = state
            if state == "approach":
                for j in range(n):
                    touched = touching(ests[j], frames[j], config.feedback)
                    clear[j] = clear[j] or not touched
                    counted = touched and clear[j] and pending is None
                    streak[j] = streak[j] + 1 if counted else 0
                    if not found[j] and streak[j] >= TOUCH_FRAMES:
                        found[j] = True
                    elif not found[j] and not touched and pending is None:
                        surface[j] += v_app * dt  # a palm that feels contact waits
                        if surface[j] > SEARCH_M:
                            aborted = True
                            counts["abort_no_contact"] += 1
                    elif not found[j] and not clear[j] and pending is None:
                        # in contact before its gel was ever seen clear (a box taller than
                        # planned, met at the stand-off): a touch only counts after a clear
                        # frame, so back off until the gel clears, then approach again
                        surface[j] -= v_app * dt
                        counts["approach_backoff_frames"] += 1
                        if surface[j] < -SEARCH_M:
                            aborted = True
                            counts["abort_no_clear"] += 1
                if pending is not None and frames_n >= pending[0]:
                    shifts[0], pending = pending[1], None  # backed off: move sideways now
                if not guarded:
                    surface = [min(v + v_app * dt, 0.0) for v in surface]
                    found = [True] * n
                    if surface[0] >= 0.0:
                        state, t_state = "press", tf
                elif all(found) and retouch:
                    # the touch measured the box's size: if its corner is not where the
                    # camera should see it, back off, move there and touch again
                    retouch = False
                    shift = pull_view_shift(task, touch_scale(task, surface))
                    if np.linalg.norm(shift[:2, 3] - shifts[0][:2, 3]) > RETOUCH_MIN_M:
                        counts["retouch"] += 1
                        surface[0] -= RETOUCH_BACKOFF_M
                        found[0], streak[0], clear[0] = False, 0, False
                        pending = (frames_n + RETOUCH_WAIT_FRAMES, shift)
                    else:
                        state, t_state = "press", tf
                elif all(found) and pending is None:
                    if task.primitive == "pivot" and config.replan_pivot:
                        # turn the box that was touched, about its own edge, onto the goal
                        X_now = [
                            palm_target(E, tl, j, 0.0, shifts[j], surface[j]) for j in range(n)
                        ]
                        task = replanned_pivot(task, surface, X_now, located)
                        tl = Timeline(
                            slice_plan(task.plan, contact_span(task.plan)),
                            config.speed_m_s,
                            config.turn_rate_rad_s,
                        )
                        shifts, surface, E = [np.eye(4)] * n, [0.0] * n, np.eye(4)
                        counts["replan"] += 1
                    state, t_state = "press", tf
                if aborted:
                    state, t_state = "release", tf
            elif state == "press" and tf - t_state >= config.press_s:
                state, t_state = "execute", tf
            elif state == "execute":
                s = min(t - t_state, tl.duration_s)
                est_err = pose_error(X_est, truth, planar=False)
                if config.feedback != "none":
                    for j, e in enumerate(ests):
                        if e.slipping and not slipping[j]:
                            slip_events += 1
                        slipping[j] = e.slipping
                    if ctrl is not None:
                        c0 = time.perf_counter()
                        planned = [
                            sensing.planned(invert(X_WS[j]) @ E @ X_plan, force_plan)
                            for j in range(n)
                        ]
                        cmd = ctrl.step(balanced(task, ests), planned, tf)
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
                        clock.s["qp"] += time.perf_counter() - c0
                    # a frame that failed to render is no evidence of lost contact: hold only
                    seen = all(f is not None for f in frames)
                    if any(e.in_contact for e in ests):
                        lost_run = 0
                    elif seen:
                        lost_run += 1
                    if lost_run > config.max_lost_frames and task.primitive not in UNSEEN_FACES:
                        aborted = True
                        counts["abort_lost_contact"] += 1
                    usable = any(e.valid for e in ests) or config.feedback == "oracle"
                    if not usable:  # hold: no correction from a frame that showed nothing
                        counts["hold"] += 1
                    elif task.primitive != "push":
                        E = correction(X_est, X_plan, config.correction_gain, planar) @ E
                    elif frames_n - replanned_at >= PUSH_REPLAN_FRAMES:
                        new_task = repushed(task, X_est)
                        replanned_at = frames_n
                        if new_task is not None:
                            task = new_task
                            tl = Timeline(task.plan, config.speed_m_s, config.turn_rate_rad_s)
                            t_state, s = t, 0.0
                            counts["replan"] += 1
                if task.primitive == "grasp" and truth[2, 3] < X_plan[2, 3] - 0.015:
                    dropped = True
                if t - t_state >= tl.duration_s or aborted:
                    state, t_state = "release", tf
            elif state == "release" and tf - t_state >= config.release_s:
                state, t_state = "settle", tf
            elif state == "settle" and tf - t_state >= config.settle_s:
                state = "done"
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
                        # truth, for tracing: palm-box contact points (see palm_contacts)
                        "palm_contacts_W": [world.palm_contacts(j) for j in range(n)],
                    }
                )
        # every control tick: the plan at this instant, the press, both palms commanded
        if state == "execute":
            s = min(max(t - t_state, 0.0), tl.duration_s)
        for j in range(n):
            z = surface[j]
            if state == "press":
                z += press[j] * min(max(t - t_state, 0.0) / config.press_s, 1.0)
            elif state == "execute":
                z += max(press[j], floor[j])
            elif state in ("release", "settle"):
                u = min(max(t - t_state, 0.0) / config.release_s, 1.0)
                u = u if state == "release" else 1.0
                z += press[j] * (1 - u) - back * u
            palms[j].command(palm_target(E, tl, j, s, shifts[j], z))
        c0 = time.perf_counter()
        world.step(1)
        clock.s["physics"] += time.perf_counter() - c0
        ticks += 1
        if ticks > max_ticks:
            counts["abort_timeout"] += 1
            aborted = True
            break
        if config.max_frames and frames_n + probed >= config.max_frames and state != "done":
            counts["stopped_early"] += 1
            stopped = True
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
    success = (
        pos_err <= 0.003 and rot_err <= math.radians(2.0) and not (dropped or aborted or stopped)
    )
    out = ExecutionResult(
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
        ticks * dt_ctrl,
        wall,
        dict(counts),
        list(ctrl.events) if ctrl is not None else [],
        frames_n,
        clock.fractions(wall),
        X_last,
        size_last,
    )
    if probe is not None:  # the probing touch is part of this execution's loop
        for k_, v in probe.time_fraction.items():
            if k_ in clock.s:
                clock.s[k_] += v * probe.wall_s
        out.ticks += probe.ticks
        out.frames += probe.frames
        out.sim_time_s += probe.sim_time_s
        out.loop_hz = out.ticks / max(wall, 1e-9)
        out.time_fraction = clock.fractions(wall)
    return out
