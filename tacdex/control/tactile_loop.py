"""One tick of the tactile loop: frames -> estimators -> contact and object state.

:class:`TactileSensing` turns the palms' tactile frames into what the controllers use, in
one of three feedback modes:

* ``tactile``: the OpenCV estimators (marker tracking, contact region, slip) on the image
  only; the object belief (:mod:`tacdex.control.object_belief`) is corrected by the edges
  seen in the estimated contact region; the contact line is the belief's first visible edge
  and the normal force is the press depth times the gel stiffness (palm kinematics).
* ``oracle``: the same quantities from simulator ground truth (the frame's slip state and
  force, the true box pose): an upper bound for evaluations only.
* ``none``: nothing is estimated; the box is believed to follow the plan (open loop).

Estimator failures never raise: a frame whose estimators fail (exception, no contact, lost
markers, NaN) gives an invalid :class:`~tacdex.control.contact_state.ContactEstimate`, and the
event is counted.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from typing import TYPE_CHECKING

import numpy as np

from tacdex.control.contact_state import SLIP_NONE, SLIP_STICK, ContactEstimate, PlannedContact
from tacdex.control.object_belief import BeliefConfig, ObjectBelief, visible_edges
from tacdex.errors import ConfigError
from tacdex.sim.frame import TactileFrame

if TYPE_CHECKING:  # perception is imported when the tactile mode runs (it is heavy)
    from tacdex.perception.estimator import OpenCVEstimator

FEEDBACK_MODES: tuple[str, ...] = ("tactile", "none", "oracle")


def edge_line(seg: tuple[np.ndarray, np.ndarray]) -> tuple[float, float, float]:
    """Contact line (angle_rad, offset_m, length_m) of a segment in S (frame.py convention)."""
    p0, p1 = seg
    d = p1 - p0
    a = (math.atan2(d[1], d[0]) + math.pi / 2) % math.pi - math.pi / 2
    n = np.array([-math.sin(a), math.cos(a)])
    return a, float(n @ p0), float(np.linalg.norm(d))


def line_of(size_m: tuple[float, float, float], X_SO: np.ndarray, footprint_m) -> tuple:
    """The first visible edge's line of a box at ``X_SO``, or NaNs when none is in view."""
    edges = visible_edges(size_m, X_SO, footprint_m)
    if not edges:
        return (math.nan, math.nan, math.nan)
    return edge_line(edges[0][0])


def palm_estimator() -> OpenCVEstimator:
    """The OpenCV estimator the loop runs on each palm's frames.

    Its contact region keeps one noise floor for the whole image
    (``ContactConfig(adaptive_floor=False)``): the loop's controllers and belief were tuned
    with it, and the adaptive floor (the estimators' default elsewhere) changes the palms'
    contact regions and slip calls enough to cost the pivot: 0.97 -> 0.92 success over the
    100 randomised trials, the misses boxes tipped past their goal (fifteenth session,
    ``docs/measurements.md``). Retuning the loop for it is left to a later change.
    For the same reason it keeps the slip network over the frame features
    (``SlipConfig(network="frame")``): the marker-reading network, the default elsewhere,
    reports more slip on the palms and made the pivot worse (seventh session). And it keeps
    the slip state on the contact's own region at every noise level
    (``ContactConfig(slip_smooth_sigma_px=None)``; the default elsewhere gives noisy images
    a coarser region for the slip state, twenty-sixth session): the palms' half-resolution
    images with the ``--noise`` preset measure 3.6-7.6 in the noise figure that switches it
    on (``ContactEstimate.noise``, one grasp trial), about its first level, and the loop
    was tuned without it.
    """
    from tacdex.perception.contact import ContactConfig
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.slip import SlipConfig

    return OpenCVEstimator(
        contact=ContactConfig(adaptive_floor=False, slip_smooth_sigma_px=None),
        slip=SlipConfig(network="frame"),
    )


class TactileSensing:
    """Per-tick estimation for ``n_palms`` palms in one feedback mode.

    Args:
        mode: one of :data:`FEEDBACK_MODES`.
        size_m: nominal box extents (m) (what the robot believes, not the randomised truth).
        footprint_m: camera footprint (x, y) on the gel (m).
        n_palms: palms in use.
        stiffness_n_per_m: gel press stiffness for the kinematic force estimate (N/m).
        belief: object-state estimator settings.
    """

    def __init__(
        self,
        mode: str,
        size_m: tuple[float, float, float],
        footprint_m: tuple[float, float],
        n_palms: int,
        stiffness_n_per_m: float,
        belief: BeliefConfig | None = None,
    ) -> None:
        if mode not in FEEDBACK_MODES:
            raise ConfigError("feedback", mode, f"one of {FEEDBACK_MODES}")
        self.mode = mode
        self.size_m = size_m
        self.footprint_m = footprint_m
        self.n_palms = n_palms
        self.stiffness = stiffness_n_per_m
        self.belief = ObjectBelief(size_m, footprint_m, n_palms, belief)
        self.counts: Counter[str] = Counter()
        self._estimators = []
        if mode == "tactile":
            self._estimators = [palm_estimator() for _ in range(n_palms)]
        self.last_perception: list[object | None] = [None] * n_palms
        #: stage -> accumulated wall time (s); :func:`execute` shares its stage clock here
        self.clock: dict[str, float] = {"estimate": 0.0, "belief": 0.0}

    def reset(self) -> None:
        """Forget estimator history and beliefs (between executions)."""
        for e in self._estimators:
            e.reset()
        self.belief = ObjectBelief(self.size_m, self.footprint_m, self.n_palms, self.belief.config)

    def set_size(self, size_m: tuple[float, float, float]) -> None:
        """Use ``size_m`` (m) as the box's extents from now on (e.g. measured by touch)."""
        self.size_m = tuple(float(v) for v in size_m)
        self.belief.size_m = self.size_m

    def init_belief(self, palm: int, X_SO: np.ndarray) -> None:
        """Prior belief of the box in palm ``palm``'s sensor frame (4 x 4)."""
        self.belief.init(palm, X_SO)

    def planned(self, X_SO_plan: np.ndarray, normal_force_n: float) -> PlannedContact:
        """The planned contact state of a palm whose plan puts the box at ``X_SO_plan``."""
        a, o, _ = line_of(self.size_m, X_SO_plan, self.footprint_m)
        if not (math.isfinite(a) and math.isfinite(o)):
            a, o = 0.0, 0.0
        return PlannedContact(a, o, normal_force_n)

    def estimate(
        self, palm: int, frame: TactileFrame | None, press_m: float, update_belief: bool
    ) -> ContactEstimate:
        """Contact estimate of palm ``palm`` from its frame (never raises on bad data)."""
        force = max(0.0, press_m) * self.stiffness
        if self.mode == "none":
            return ContactEstimate.lost()
        if frame is None:
            self.counts["sensor_error"] += 1
            return ContactEstimate.lost()
        if self.mode == "oracle":
            X_SO = frame.object_pose_in_sensor
            a, o, _ = line_of(self.size_m, X_SO, self.footprint_m)
            slip = int(frame.slip_state)
            if slip == SLIP_NONE or not math.isfinite(a):
                self.counts["lost_frames"] += 1
                return ContactEstimate(math.nan, math.nan, slip, float(frame.normal_force_n))
            return ContactEstimate(a, o, slip, float(frame.normal_force_n))
        c0 = time.perf_counter()
        try:
            est = self._estimators[palm].estimate(frame)
        except Exception:  # any estimator failure holds the controller, never raises
            self.counts["estimator_error"] += 1
            self.last_perception[palm] = None
            return ContactEstimate.lost()
        finally:
            c1 = time.perf_counter()
            self.clock["estimate"] = self.clock.get("estimate", 0.0) + c1 - c0
        self.last_perception[palm] = est
        if not est.contact.contact:
            self.counts["lost_frames"] += 1
            return ContactEstimate.lost()
        used = 0
        if update_belief:
            rejected = self.belief.rejected[palm]
            used = self.belief.update(palm, est.contact.mask, frame.mm_per_px * 1e-3)
            self.counts["edge_outliers"] += self.belief.rejected[palm] - rejected
            self.clock["belief"] = self.clock.get("belief", 0.0) + time.perf_counter() - c1
        X = self.belief.X_SO[palm]
        if used == 0 or X is None:
            self.counts["no_edge_frames"] += 1
            return ContactEstimate(math.nan, math.nan, max(int(est.slip.state), SLIP_STICK), force)
        a, o, _ = line_of(self.size_m, X, self.footprint_m)
        return ContactEstimate(a, o, max(int(est.slip.state), SLIP_STICK), force)

    def object_pose(
        self, X_WS: list[np.ndarray], truth: np.ndarray, nominal: np.ndarray
    ) -> np.ndarray:
        """The controller's box pose X_WO: belief (tactile), truth (oracle), plan (none)."""
        if self.mode == "oracle":
            return truth
        if self.mode == "none":
            return nominal
        est = self.belief.world(X_WS)
        return nominal if est is None else est


def calibrate_edge_bias(sensor_config, options, seed: int = 0) -> float:
    """Skirt bias (m) of a sensor: how far the estimated imprint edge lies outside a true edge.

    Presses a flat box face with a straight edge 10 mm from the image centre (the
    calibration press a lab does with a known object), estimates the contact region with
    the OpenCV estimator and fits the imprint's outer boundary along the edge
    (:func:`~tacdex.control.object_belief.boundary_fit`); returns its mean outward offset.
    """
    from tacdex.control.object_belief import boundary_fit, region_points_m
    from tacdex.sim.sensor_model import GelSlimModel
    from tacdex.sim.shapes import Box

    size = (0.06, 0.06, 0.03)
    model = GelSlimModel(sensor_config, options, seed=seed)
    est = palm_estimator()
    biases = []
    for yaw in (0.0, math.radians(7.0)):
        X = np.eye(4)
        c, s = math.cos(yaw), math.sin(yaw)
        X[:2, :2] = [[c, -s], [s, c]]
        X[:3, 3] = [0.010 - 0.03 * c, -0.03 * s, 0.015 - 0.0005]
        model.reset()
        est.reset()
        frame = model.render(Box(size), X, normal_force_n=3.0)
        mask = est.estimate(frame).contact.mask
        pts = region_points_m(mask, sensor_config.m_per_px)
        fp = sensor_config.footprint_m
        for seg, inward in visible_edges(size, X, fp):
            t = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
            fit = boundary_fit(pts, seg[0], t, seg, inward)
            if fit is not None:
                biases.append(float((seg[0] - fit[0]) @ inward))
    if not biases:
        raise ConfigError("sensor_config", sensor_config.name, "a sensor that shows an edge")
    return float(np.mean(biases))
