"""Slip state from the marker displacement field: none / stick / partial / gross.

By default (``SlipConfig.method = "learned"``) the evidence of the tests below, and of the
growth test, is read frame by frame by a small recurrent classifier fitted on simulated
episodes (:mod:`~tacdex.perception.slip_sequence`, a GRU over the features of
:mod:`~tacdex.perception.slip_learned`, fitted by :mod:`~tacdex.perception.slip_fit`); on
the held-out seeds 0-5 of ``tacdex eval`` it is right on 0.91-0.95 of the frames (mean
0.923), against 0.87-0.90 (seeds 0-2) for the per-frame logistic model with its forward
filter (still loadable as a :class:`~tacdex.perception.slip_learned.SlipModel`) and ~0.75
for the hand-set thresholds, which ``method = "rules"`` keeps. ``SlipConfig(network=
"markers")`` reads every contact marker's motion too (:mod:`~tacdex.perception.slip_markers`)
and estimates the slipping share of the contact; see :class:`SlipConfig`.

The rule-based tests, over a short window of frames (DESIGN.md §4):

* **Rate test** (does the gel follow the object?): the contact region's rigid motion over
  the window (centroid shift, and for a line its rotation) predicts how each marker inside
  the contact should move if it sticks. A marker *follows* when it covers at least
  ``follow_ratio`` of its predicted motion. All or most markers following is stick, a
  part of them is partial (incipient) slip, almost none is gross slip: the gel stays
  behind while the object moves on.
* **Rigid-fit residual test** (Dong et al., ICRA 2019): fit a 2-D rigid transform to the
  window's displacement of the markers in the eroded contact (the presumed stick region)
  and predict every contact marker with it; markers deviating by more than ``residual_px``
  show a slipping rim. It flags partial slip when the object's motion is too small or
  unobservable for the rate test (e.g. sliding along a line that leaves the image).

Two optional refinements (off by default; measured on simulated episodes of seeds
1000-1004, disjoint from the held-out evaluation seeds, see :class:`SlipConfig`):
``confirm_frames`` > 1 reports a change of state only once the per-frame tests have
agreed on it that many frames in a row (no one-frame flicker), and ``growth_stick``
overrules a partial-slip call while the contact markers' displacements all keep growing
in proportion (:func:`~tacdex.perception.marker_growth.growth_fraction`), the mark of a
contact that still sticks.

:class:`SlipDetector` keeps the short history a sequence needs; call :meth:`reset`
between episodes. Without markers (a gel without a marker grid) the state is stick with
zero confidence whenever there is contact.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.contact import ContactEstimate
from tacdex.perception.families import DEFAULT_SLIP_NETWORK, SLIP_NETWORKS
from tacdex.perception.marker_growth import growth_fraction
from tacdex.perception.markers import MarkerTrack, grid_pitch_px
from tacdex.perception.order_stats import median
from tacdex.perception.slip_learned import (
    FEATURE_INDEX,
    FEATURES,
    MODEL_PATH,
    SlipFilter,
    SlipModel,
    frame_features,
)
from tacdex.perception.slip_markers import marker_features
from tacdex.perception.slip_rigid import entering_fraction, fit_rigid_2d, robust_rigid
from tacdex.perception.slip_rigid import rot as rot_matrix
from tacdex.perception.slip_sequence import (
    GRU_MARKERS_PATH,
    GRU_MODEL_PATH,
    SlipGRU,
    SlipGRUFilter,
)
from tacdex.sim.frame import SlipState

__all__ = [
    "DEFAULT_SLIP_NETWORK",
    "SlipConfig",
    "SlipDetector",
    "SlipEstimate",
    "default_model",
    "fit_rigid_2d",
]

#: a fitted slip classifier: the recurrent one or the logistic one with its forward filter
SlipClassifier = SlipGRU | SlipModel
_MODELS: dict[str, SlipClassifier | None] = {}


def default_model(network: str = DEFAULT_SLIP_NETWORK) -> SlipClassifier | None:
    """A shipped slip classifier (loaded once): ``markers`` (the default) the recurrent
    :class:`SlipGRU` that also reads every contact marker (``slip_gru_markers.npz``);
    ``frame`` the one over the frame features only (``slip_gru.npz``), else the logistic
    :class:`SlipModel`, or None when neither file is there."""
    if network not in SLIP_NETWORKS:
        raise ConfigError("network", network, f"one of {list(SLIP_NETWORKS)}")
    if network not in _MODELS:
        model: SlipClassifier | None = None
        if network == "markers":
            model = SlipGRU.load(GRU_MARKERS_PATH).expect(FEATURES)
        elif GRU_MODEL_PATH.is_file():
            model = SlipGRU.load(GRU_MODEL_PATH).expect(FEATURES)
        elif MODEL_PATH.is_file():
            model = SlipModel.load(MODEL_PATH)
        _MODELS[network] = model
    return _MODELS[network]


@dataclass(frozen=True)
class SlipConfig:
    """Slip-test settings (pixels, frames).

    Attributes:
        window: frames between the two compared states.
        max_window: longest window (frames), used while the contact moves slowly.
        min_motion_px: contact motion over the window below which the object counts as at
            rest in the image plane.
        gross_ratio: the gel's motion under this fraction of the contact's motion is gross
            slip (the gel stays behind the object).
        stick_fraction: at least this fraction of core markers moving rigidly is stick.
        residual_px: smallest rigid-fit residual that marks a marker as lagging.
        follow_tolerance: the lag threshold as a fraction of the gel's motion (px / px).
        min_residual_markers: lagging markers needed to call partial slip.
        min_shear_px: the gel must have sheared this much (px) before gross slip.
        erode_px: erosion (px) of the contact region that gives the presumed stick region.
        hold_slip: keep a detected slip (as partial) while the contact keeps moving.
        confirm_frames: a change between stick, partial and gross is reported once the
            per-frame test has given the new state this many frames in a row (1 reports
            every change at once; contact made or lost is always reported at once). On
            seeds 1000-1004, 2 raises per-frame accuracy from 0.800 to 0.808 but flags
            partial before gross slip in 45 instead of 47 of 52 events.
        increment_fraction: partial slip when fewer core markers than this fraction kept up
            with the fastest ones over the window (0 disables this test).
        entering_fraction: while sliding, a larger share of fresh gel entering the contact
            per frame keeps a stick region (partial slip); below it slip is gross.
        min_markers: fewest contact markers for a confident estimate.
        growth_stick: the residual and increment tests' partial slip is overruled (stick)
            while at least this share of the displaced contact markers keeps growing with
            the most displaced ones (None: never overruled, the default). On simulated
            episodes (seeds 1000-1004) 1.0 raises per-frame accuracy from 0.80 to 0.83 but
            flags partial slip before gross slip in 0.79 instead of 0.90 of the events:
            the early flags it removes are the premature ones.
        growth_ratio: a marker keeps growing when its relative displacement growth over
            the window is at least this fraction of the reference markers'.
        growth_min_px: markers displaced less than this (px) are left out of that test.
        method: ``learned`` (default): the state from the shipped classifier over the
            tests' evidence, causal over the frames of a contact (the GRU of
            :mod:`~tacdex.perception.slip_sequence`, or a given
            :class:`~tacdex.perception.slip_learned.SlipModel` with its forward filter);
            ``rules``: the hand-set thresholds above. The learned path reads ``window``,
            ``residual_px``, ``follow_tolerance`` and ``confirm_frames``; the others apply to
            ``rules``.
        network: which shipped network the learned path uses: ``markers`` (default),
            which also reads every contact marker and estimates the slipping share
            (:attr:`SlipEstimate.slip_fraction`), or ``frame``, over the frame features
            only. ``markers`` is the more accurate on ``tacdex eval``: development seeds
            300-304 mean 0.953 against 0.932 (twenty-seventh session's refit on seeds
            100-299; 0.938 for the network it replaced). The tactile loop keeps ``frame``
            (:func:`tacdex.control.tactile_loop.palm_estimator`): it was tuned with it,
            and ``markers`` made its pivot worse (0.74 against 0.79 success over 100
            trials, seventh session).
    """

    window: int = 3
    max_window: int = 8
    min_motion_px: float = 1.5
    gross_ratio: float = 0.35
    stick_fraction: float = 0.8
    residual_px: float = 0.4
    follow_tolerance: float = 0.3
    min_residual_markers: int = 2
    min_shear_px: float = 1.0
    entering_fraction: float = 0.1
    erode_px: float = 4.0
    increment_fraction: float = 0.5
    hold_slip: bool = True
    min_markers: int = 4
    confirm_frames: int = 1
    growth_stick: float | None = None
    growth_ratio: float = 0.7
    growth_min_px: float = 1.0
    method: str = "learned"
    network: str = DEFAULT_SLIP_NETWORK

    def __post_init__(self) -> None:
        if self.method not in ("learned", "rules"):
            raise ConfigError("method", self.method, "'learned' or 'rules'")
        if self.network not in SLIP_NETWORKS:
            raise ConfigError("network", self.network, f"one of {list(SLIP_NETWORKS)}")
        if not (isinstance(self.window, int) and 1 <= self.window <= 30):
            raise ConfigError("window", self.window, "an integer in [1, 30]")
        if not (isinstance(self.max_window, int) and self.window <= self.max_window <= 60):
            raise ConfigError("max_window", self.max_window, f"an integer in [{self.window}, 60]")
        for name in ("min_motion_px", "residual_px", "min_shear_px", "erode_px", "growth_min_px"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, v, "a finite number >= 0 (px)")
        for name in ("gross_ratio", "stick_fraction", "follow_tolerance", "entering_fraction"):
            v = getattr(self, name)
            if not (0 < v < 1):
                raise ConfigError(name, v, "a fraction in (0, 1)")
        for name in ("growth_stick", "growth_ratio"):
            v = getattr(self, name)
            if v is None and name == "growth_stick":
                continue
            if not (isinstance(v, int | float) and 0 < v <= 1):
                raise ConfigError(
                    name, v, "a fraction in (0, 1]" + (" or None" if name == "growth_stick" else "")
                )
        for name in ("min_residual_markers", "min_markers", "confirm_frames"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(name, v, "an integer >= 1")


@dataclass
class SlipEstimate:
    """Slip state of one frame with its evidence.

    Attributes:
        state: the :class:`SlipState`.
        confidence: in [0, 1]; 0 when the evidence is missing (no markers, first frame).
        n_contact_markers: markers inside the contact region.
        follow_fraction: fraction of them following the contact's motion (NaN if untested).
        contact_motion_px: (du, dv) contact imprint motion over the window.
        marker_motion_px: (du, dv) median motion of the contact markers over the window.
        residual_px: largest rigid-fit residual of the contact markers (px).
        follow_ratio: the stuck markers' motion over the imprint's motion (1 stick, 0 gross).
        entering_fraction: share of the contact swept anew per frame while sliding.
        n_residual: contact markers above the residual threshold.
        growth_fraction: share of the displaced contact markers whose displacement keeps
            growing with the most displaced ones' over ``window`` frames (NaN if untested).
        flow_mean_px, flow_max_px: mean and largest marker displacement from the reference
            over the contact markers (px).
        displacement_px: M x 2 marker displacement field from the reference (px), or None.
        features: the learned classifier's input features of this frame, or None.
        probabilities: the classifier's p(stick, partial, gross) of this frame before its
            decision rule, or None (no contact, or the rule-based tests).
        slip_fraction: the classifier's estimate of the share of the contact area that
            slips (0-1; NaN when the classifier has no such read-out).
    """

    state: SlipState
    confidence: float
    n_contact_markers: int = 0
    follow_fraction: float = float("nan")
    contact_motion_px: tuple[float, float] = (0.0, 0.0)
    marker_motion_px: tuple[float, float] = (0.0, 0.0)
    residual_px: float = 0.0
    n_residual: int = 0
    follow_ratio: float = float("nan")
    entering_fraction: float = float("nan")
    growth_fraction: float = float("nan")
    flow_mean_px: float = 0.0
    flow_max_px: float = 0.0
    displacement_px: np.ndarray | None = field(default=None, repr=False)
    features: np.ndarray | None = field(default=None, repr=False)
    probabilities: tuple[float, float, float] | None = None
    slip_fraction: float = float("nan")

    def to_json(self) -> dict[str, object]:
        """Plain JSON values (the displacement field is summarised, not listed)."""
        ff = self.follow_fraction
        return {
            "state": self.state.name.lower(),
            "state_id": int(self.state),
            "confidence": float(self.confidence),
            "n_contact_markers": int(self.n_contact_markers),
            "follow_fraction": None if not math.isfinite(ff) else float(ff),
            "contact_motion_px": [float(v) for v in self.contact_motion_px],
            "marker_motion_px": [float(v) for v in self.marker_motion_px],
            "residual_px": float(self.residual_px),
            "follow_ratio": None
            if not math.isfinite(self.follow_ratio)
            else float(self.follow_ratio),
            "n_residual": int(self.n_residual),
            "flow_mean_px": float(self.flow_mean_px),
            "flow_max_px": float(self.flow_max_px),
            "probabilities": None
            if self.probabilities is None
            else {
                "stick": float(self.probabilities[0]),
                "partial": float(self.probabilities[1]),
                "gross": float(self.probabilities[2]),
            },
            "slip_fraction": None
            if not math.isfinite(self.slip_fraction)
            else float(self.slip_fraction),
        }


@dataclass
class _Snapshot:
    centroid: np.ndarray
    angle: float | None
    markers: np.ndarray | None


class SlipDetector:
    """Per-frame slip state for a sequence (keeps ``window`` frames of history)."""

    def __init__(
        self, config: SlipConfig | None = None, model: SlipClassifier | None = None
    ) -> None:
        self.config = config or SlipConfig()
        self._hist: deque[_Snapshot] = deque(maxlen=self.config.max_window + 1)
        self._last = SlipState.NONE
        self._shown = SlipState.NONE
        self._pending = SlipState.NONE
        self._count = 0
        if self.config.method == "learned":
            model = model or default_model(self.config.network)
        if isinstance(model, SlipGRU):
            model.expect(FEATURES)
        self._filter = model.filter() if model is not None else None
        self._contact_start: list[np.ndarray] = []
        self._moving = 0
        self._prev_follow: float | None = None
        self._pitch_key: tuple[tuple[int, ...], bytes] | None = None
        self._pitch = 1.0

    def reset(self) -> None:
        """Forget the history (a new episode)."""
        self._hist.clear()
        self._last = SlipState.NONE
        self._shown = SlipState.NONE
        self._pending = SlipState.NONE
        self._count = 0
        self._forget_contact()

    def use_filter(self, filt: SlipFilter | SlipGRUFilter | None) -> None:
        """Decide with ``filt`` (anything with ``reset()`` and ``update(features)`` returning
        (state, belief, probabilities)), e.g. a recorder while fitting; None: the rules.
        A filter whose ``uses_markers`` is true is called ``update(features, rows)`` with the
        contact markers' rows (:func:`~tacdex.perception.slip_markers.marker_features`)."""
        self._filter = filt

    def _forget_contact(self) -> None:
        self._contact_start = []
        self._moving = 0
        self._prev_follow = None
        if self._filter is not None:
            self._filter.reset()

    def update(
        self,
        contact: ContactEstimate,
        track: MarkerTrack | None,
        contact_motion_px: np.ndarray | None = None,
    ) -> SlipEstimate:
        """Slip state of the current frame from its contact and tracked markers.

        ``contact_motion_px`` is the image motion (du, dv) of the contact's imprint over the
        last ``window`` frames, when measured elsewhere; without it the region centroid's
        shift is used. On a noisy image the state is read from the contact's coarser
        region (:attr:`ContactEstimate.steady <tacdex.perception.contact.ContactEstimate>`,
        when the contact detector gives one): it takes in more of the contact's markers,
        and fewer of them change with the noise.
        """
        if contact.steady is not None:
            contact = contact.steady
        est = self._update(contact, track, contact_motion_px)
        self._last = est.state
        est.state = self._confirm(est.state)
        return est

    def _confirm(self, raw: SlipState) -> SlipState:
        """Hysteresis: report a new state once the raw test has held it ``confirm_frames``
        frames in a row (flicker between partial and gross, or a one-frame outlier, is not
        reported); contact made or lost (NONE) is reported at once."""
        if raw == self._shown or SlipState.NONE in (raw, self._shown):
            self._shown, self._count = raw, 0
            return raw
        self._count = self._count + 1 if raw == self._pending else 1
        self._pending = raw
        if self._count >= self.config.confirm_frames:
            self._shown, self._count = raw, 0
        return self._shown

    def _update(
        self,
        contact: ContactEstimate,
        track: MarkerTrack | None,
        contact_motion_px: np.ndarray | None,
    ) -> SlipEstimate:
        cfg = self.config
        disp = None if track is None else track.displacement_px
        if not contact.contact or contact.centroid_px is None:
            self._hist.clear()
            self._forget_contact()
            return SlipEstimate(SlipState.NONE, 1.0, displacement_px=disp)
        angle = contact.line.angle_rad if contact.line is not None else None
        cur = np.asarray(contact.centroid_px, np.float64)
        snap = _Snapshot(cur, angle, None if track is None else track.markers_px.astype(np.float64))
        self._hist.append(snap)
        if track is None:
            return SlipEstimate(SlipState.STICK, 0.0)
        inside = contact.mask_at(track.markers_px)
        n_in = int(inside.sum())
        flow = np.linalg.norm(disp[inside], axis=1) if n_in else np.zeros(0)
        est = SlipEstimate(
            SlipState.STICK,
            0.0,
            n_contact_markers=n_in,
            flow_mean_px=float(flow.mean()) if n_in else 0.0,
            flow_max_px=float(flow.max()) if n_in else 0.0,
            displacement_px=disp,
        )
        if self._filter is not None:
            return self._learned(self._filter, est, contact, track, inside)
        if len(self._hist) < 2 or n_in < 2:
            return est
        # the window: ``window`` frames back, longer (up to ``max_window``) while the
        # contact has moved too little to tell stick from slip
        back = min(cfg.window, len(self._hist) - 1)
        while (
            back < len(self._hist) - 1
            and back < cfg.max_window
            and np.hypot(*(cur - self._hist[-1 - back].centroid)) < cfg.min_motion_px
        ):
            back += 1
        old = self._hist[-1 - back]
        est.growth_fraction = growth_fraction(
            track,
            inside,
            self._hist[-1 - min(cfg.window, len(self._hist) - 1)].markers,
            cfg.growth_ratio,
            cfg.growth_min_px,
            cfg.min_markers,
        )
        if old.markers is None or old.markers.shape != snap.markers.shape:
            return est
        # presumed stick region: the region eroded past the shaded skirt (a face's flat
        # interior), else the strongest part of the signal (a narrow edge or tip)
        core = contact.mask_at(track.markers_px, erode_px=cfg.erode_px) & inside
        if core.sum() < cfg.min_markers:
            core = contact.mask_at(track.markers_px, core=True) & inside
        if core.sum() < 3:
            core = inside
        if core.sum() < 3:
            return est
        ref = track.ref_px[core].astype(np.float64)
        p0 = old.markers[core]
        p1 = snap.markers[core]
        # Dong et al. against the reference: a rigid fit to the markers that stick (seeded
        # by the most displaced ones, the presumed stick region), residuals over the core.
        following, res, gel_shift = robust_rigid(ref, p1, cfg)
        est.residual_px = float(res.max())
        est.n_residual = int((~following).sum())
        frac = float(following.mean())
        est.follow_fraction = frac
        # rate test over the window: does the gel keep up with the imprint?
        rot = 0.0
        if angle is not None and old.angle is not None:
            rot = (angle - old.angle + math.pi / 2) % math.pi - math.pi / 2
        if contact_motion_px is None:
            contact_motion = cur - old.centroid
        else:
            contact_motion = np.asarray(contact_motion_px, np.float64).reshape(2)
        pred = (p0 - old.centroid) @ rot_matrix(rot).T + old.centroid + contact_motion - p0
        est.contact_motion_px = (float(contact_motion[0]), float(contact_motion[1]))
        delta = p1 - p0
        est.marker_motion_px = (median(delta[:, 0]), median(delta[:, 1]))
        obj_motion = median(np.linalg.norm(pred, axis=1))
        speed = np.linalg.norm(delta, axis=1)
        gel_motion = median(speed[speed >= median(speed)])
        # over the window, markers moving much less than the fastest (stuck) ones slip
        top = float(np.percentile(speed, 90))
        inc_frac = float(np.mean(speed >= 0.6 * top)) if top > 0 else 1.0
        ratio = gel_motion / max(obj_motion, 1e-9)
        est.follow_ratio = ratio
        quality = min(1.0, len(ref) / cfg.min_markers)
        if gel_shift < cfg.min_shear_px and obj_motion < cfg.min_motion_px:
            est.confidence = 0.5 * quality  # nothing has moved yet: stick (or at rest)
            return est
        if (
            obj_motion >= cfg.min_motion_px
            and ratio < cfg.gross_ratio
            and gel_shift >= cfg.min_shear_px
        ):
            # the gel stays behind: sliding. Fresh gel entering the contact at the leading
            # edge sticks for a moment; while that share is large a stick region remains.
            frames = max(back, 1)
            est.entering_fraction = entering_fraction(contact, contact_motion / frames)
            if est.entering_fraction < cfg.entering_fraction:
                est.state = SlipState.GROSS
            else:
                est.state = SlipState.PARTIAL
            margin = 1.0 - ratio / cfg.gross_ratio
        elif (
            (frac < cfg.stick_fraction and est.n_residual >= cfg.min_residual_markers)
            or (top >= cfg.min_motion_px and inc_frac < cfg.increment_fraction)
        ) and not (cfg.growth_stick is not None and est.growth_fraction >= cfg.growth_stick):
            est.state = SlipState.PARTIAL
            margin = 1.0 - frac / cfg.stick_fraction
        elif cfg.hold_slip and self._last >= SlipState.PARTIAL and obj_motion >= cfg.min_motion_px:
            # slip that has begun persists while the contact keeps moving: the gel does
            # not re-stick everywhere under a continuing slide
            est.state = SlipState.PARTIAL
            margin = 0.0
        else:
            margin = (frac - cfg.stick_fraction) / (1.0 - cfg.stick_fraction)
        est.confidence = float(np.clip(0.5 + 0.5 * margin, 0.0, 1.0) * quality)
        return est

    def _learned_features(
        self,
        est: SlipEstimate,
        contact: ContactEstimate,
        track: MarkerTrack,
        inside: np.ndarray,
        with_markers: bool = False,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """This frame's :data:`FEATURES` and, when ``with_markers``, its contact markers'
        rows (:func:`~tacdex.perception.slip_markers.marker_features`; else None)."""
        cfg = self.config
        cur = self._hist[-1].centroid
        if len(self._contact_start) < 4:
            self._contact_start.append(cur)
        w = min(cfg.window, len(self._hist) - 1)
        ref = track.ref_px[inside].astype(np.float64)
        now = self._hist[-1].markers[inside]
        old = prev = None
        imprint = 0.0
        if w >= 1:
            old_snap = self._hist[-1 - w]
            prev_snap = self._hist[-2]
            shape = track.markers_px.shape
            if (
                old_snap.markers is not None
                and prev_snap.markers is not None
                and old_snap.markers.shape == shape
                and prev_snap.markers.shape == shape
            ):
                old = old_snap.markers[inside]
                prev = prev_snap.markers[inside]
                motion = cur - old_snap.centroid
                imprint = float(math.hypot(motion[0], motion[1]))
                est.contact_motion_px = (float(motion[0]), float(motion[1]))
                if len(now):
                    d = now - old
                    est.marker_motion_px = (median(d[:, 0]), median(d[:, 1]))
        net = cur - self._contact_start[-1]
        x, fol, res, growth = frame_features(
            ref,
            now,
            old,
            prev,
            max(w, 1),
            imprint,
            float(math.hypot(net[0], net[1])),
            contact.line is not None,
            self._moving,
            self._prev_follow,
            cfg.residual_px,
            cfg.follow_tolerance,
        )
        if math.isfinite(fol):
            self._prev_follow = fol
            est.follow_fraction = fol
            est.residual_px = res
        if x[FEATURE_INDEX["moving"]] > 0:
            self._moving += 1
        est.growth_fraction = growth
        if old is not None and imprint > 0:
            est.follow_ratio = float(x[FEATURE_INDEX["top_r"]])
        rows = None
        if with_markers:
            rows = marker_features(ref, now, prev, old, max(w, 1), self._pitch_px(track))
        return x, rows

    def _pitch_px(self, track: MarkerTrack) -> float:
        """The reference grid's pitch (px), measured once per reference (a track holds a
        fresh copy of it every frame, so the reference is recognised by its values)."""
        ref = track.ref_px
        key = (ref.shape, ref[:: max(1, len(ref) // 16)].tobytes())
        if key != self._pitch_key:
            self._pitch = grid_pitch_px(ref) if len(ref) >= 2 else 1.0
            self._pitch_key = key
        return self._pitch

    def _learned(
        self,
        filt: SlipFilter | SlipGRUFilter,
        est: SlipEstimate,
        contact: ContactEstimate,
        track: MarkerTrack,
        inside: np.ndarray,
    ) -> SlipEstimate:
        """State from the fitted classifier over this frame's evidence, filtered causally."""
        wants = bool(getattr(filt, "uses_markers", False))
        x, rows = self._learned_features(est, contact, track, inside, wants)
        state, belief, p = filt.update(x, rows) if wants else filt.update(x)
        est.slip_fraction = float(getattr(filt, "slip_fraction", math.nan))
        est.state = SlipState(state)
        quality = min(1.0, est.n_contact_markers / self.config.min_markers)
        est.confidence = float(belief * quality)
        est.features = x
        est.probabilities = (float(p[0]), float(p[1]), float(p[2]))
        return est
