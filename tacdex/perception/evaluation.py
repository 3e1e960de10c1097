"""``tacdex eval``: accuracy of the perception estimators on a fresh simulated held-out set.

:func:`evaluate` renders ``n`` random episodes (:mod:`tacdex.perception.scenarios`) with the
simulator, runs the OpenCV estimator on every frame using only the images, the reference and
``mm_per_px``, and compares with the simulator's ground truth: line angle and offset
errors, contact IoU, the contact type (:func:`true_contact_type`), per-frame slip accuracy
over the four states, F1 of partial slip, how early partial slip is flagged before gross
slip, and per-stage latency. Each episode's
sensor also gives a few frames with the object held clear of the gel
(:func:`~tacdex.perception.scenarios.render_clear`, run as a sequence of their own): the
fraction the estimator reports as contact is ``no_contact.false_contact_rate``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tacdex.errors import InputError
from tacdex.perception import load_estimator
from tacdex.perception.contact import CONTACT_TYPES
from tacdex.perception.estimator import Estimator, OpenCVEstimator
from tacdex.perception.families import slip_network_used
from tacdex.perception.scenarios import render_case, render_clear, sample_cases
from tacdex.perception.scoring import contact_types, error_stats, line_errors
from tacdex.sim.frame import SlipState, TactileFrame

#: no-contact frames rendered per episode (the object held clear of the gel)
CLEAR_FRAMES = 4


def true_contact_type(frame: TactileFrame, tip: bool) -> str:
    """The frame's true contact type (one of ``CONTACT_TYPES``), by
    :func:`tacdex.perception.scoring.contact_types`: ``none`` without contact, ``line``
    where the simulator gives a contact line, else ``point`` for a curved tip (``tip``: the
    object is a sphere) and ``patch`` for a face."""
    in_contact = frame.contact_mask is not None and bool(frame.contact_mask.any())
    has_line = bool(np.all(np.isfinite(frame.contact_line)))
    return str(contact_types(in_contact, has_line, tip))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1 when both are empty)."""
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


@dataclass
class _Acc:
    angle: list[float] = field(default_factory=list)
    offset: list[float] = field(default_factory=list)
    line_missed: int = 0
    line_frames: int = 0
    ious: list[float] = field(default_factory=list)
    confusion: np.ndarray = field(default_factory=lambda: np.zeros((4, 4), np.int64))
    types: np.ndarray = field(default_factory=lambda: np.zeros((len(CONTACT_TYPES),) * 2, np.int64))
    leads_ms: list[float] = field(default_factory=list)
    events: int = 0
    early: int = 0
    phase_events: int = 0  # events with a true partial-slip phase
    phase_early: int = 0
    latency: dict[str, list[float]] = field(default_factory=dict)
    worst: list[tuple[float, int, int]] = field(default_factory=list)
    clear_frames: int = 0
    false_contacts: int = 0


def _episode(
    acc: _Acc,
    frames: list[TactileFrame],
    case_idx: int,
    est: Estimator | None = None,
    tip: bool = False,
) -> list[int]:
    est = OpenCVEstimator() if est is None else est
    est.reset()
    pred: list[int] = []
    for k, f in enumerate(frames):
        e = est.estimate(f)  # reads rgb, rgb_ref, mm_per_px, t_s only
        for name, ms in e.latency_ms.items():
            acc.latency.setdefault(name, []).append(ms)
        truth = np.asarray(f.contact_line)
        if np.all(np.isfinite(truth)):
            acc.line_frames += 1
            if e.contact.line is None:
                acc.line_missed += 1
            else:
                da, do = line_errors(
                    e.contact.line.angle_rad, e.contact.line.offset_m, truth[0], truth[1]
                )
                acc.angle.append(math.degrees(da))
                acc.offset.append(do * 1e3)
                acc.worst.append((math.degrees(da), case_idx, k))
        if f.contact_mask is not None and (f.contact_mask.any() or e.contact.contact):
            acc.ious.append(iou(e.contact.mask, f.contact_mask))
        pred.append(int(e.slip.state))
        acc.confusion[int(f.slip_state), int(e.slip.state)] += 1
        truth_type = CONTACT_TYPES.index(true_contact_type(f, tip))
        acc.types[truth_type, CONTACT_TYPES.index(e.contact.type)] += 1
    event = slip_event([int(f.slip_state) for f in frames], pred)
    if event is not None:
        acc.events += 1
        acc.phase_events += event.partial_phase
        if event.early:
            acc.early += 1
            acc.phase_early += event.partial_phase
            acc.leads_ms.append((frames[event.onset].t_s - frames[event.flagged].t_s) * 1e3)
    return pred


def false_contacts(est: Estimator, frames: list[TactileFrame]) -> int:
    """How many of ``frames`` (no contact, one sequence) ``est`` reports as contact."""
    est.reset()
    return sum(bool(est.estimate(f).contact.contact) for f in frames)


@dataclass(frozen=True)
class SlipEvent:
    """One episode's gross-slip event, scored against an estimate (frame indices).

    Attributes:
        onset: the first frame whose true state is gross slip.
        partial_phase: whether a true partial-slip frame comes before the onset. Without
            one the contact went from sticking to gross slip between two frames (a flat face
            under near-uniform pressure reaches its friction limit everywhere at once), so
            no per-frame partial-slip call can be right before it.
        flagged: the first frame before the onset estimated as partial slip, or None.
    """

    onset: int
    partial_phase: bool
    flagged: int | None

    @property
    def early(self) -> bool:
        """Partial slip was flagged before the true onset of gross slip."""
        return self.flagged is not None


def slip_event(truth: Sequence[int], estimate: Sequence[int]) -> SlipEvent | None:
    """The gross-slip event of one episode's true per-frame slip states against the
    estimated ones (:class:`~tacdex.sim.frame.SlipState` codes, same length); None when the
    truth never reaches gross slip."""
    y, e = np.asarray(truth), np.asarray(estimate)
    if y.shape != e.shape:
        raise InputError(f"truth and estimate differ in length: {y.shape} vs {e.shape}")
    gross = np.flatnonzero(y == SlipState.GROSS)
    if len(gross) == 0:
        return None
    onset = int(gross[0])
    calls = np.flatnonzero(e[:onset] == SlipState.PARTIAL)
    return SlipEvent(
        onset=onset,
        partial_phase=bool((y[:onset] == SlipState.PARTIAL).any()),
        flagged=int(calls[0]) if len(calls) else None,
    )


def _f1(conf: np.ndarray, cls: int) -> float:
    tp = conf[cls, cls]
    fp = conf[:, cls].sum() - tp
    fn = conf[cls, :].sum() - tp
    return 0.0 if tp == 0 else float(2 * tp / (2 * tp + fp + fn))


def evaluate(
    seed: int = 0,
    n: int = 20,
    frames: int = 30,
    approach_frames: int = 6,
    report: str | Path | None = None,
    estimator: str | Estimator = "opencv",
    hard: bool = False,
    slip_network: str | None = None,
) -> dict[str, object]:
    """Render ``n`` held-out episodes from ``seed``, run the estimators, return the metrics.

    The returned dict holds the ``tacdex eval --json`` fields; ``report`` writes a PNG.
    ``estimator`` picks the family (``opencv`` or ``cnn``), or is an estimator to run
    (e.g. a :class:`~tacdex.perception.cnn.estimator.CNNEstimator` of other checkpoints;
    ``slip_network`` is then the estimator's own); ``hard`` applies the hardest
    image randomisation (strong noise, uneven light, blur, JPEG, painted-out markers) to
    every rendered frame, drawn from the same seed. ``slip_network`` picks the OpenCV
    path's slip network (``markers``, the default, or ``frame``, see
    :class:`~tacdex.perception.slip.SlipConfig`).
    """
    cases = sample_cases(seed, n, frames, approach_frames)
    acc = _Acc()
    if isinstance(estimator, str):
        est = load_estimator(estimator, slip_network)
    else:
        est, estimator = estimator, estimator.name
        slip_cfg = getattr(getattr(est, "slip", None), "config", None)
        slip_network = getattr(slip_cfg, "network", None)
    keep: list[list[TactileFrame]] = []
    for i, case in enumerate(cases):
        fr = render_case(case)
        clear = render_clear(case, CLEAR_FRAMES)
        if hard:
            from tacdex.perception.cnn.augment import harden_eval_episode

            fr, clear = harden_eval_episode(case, seed, i, fr, clear)
        _episode(acc, fr, i, est, tip=case.scenario.object == "sphere")
        acc.clear_frames += len(clear)
        acc.false_contacts += false_contacts(est, clear)
        if report is not None:
            keep.append(fr)
    conf = acc.confusion
    total = int(conf.sum())
    out: dict[str, object] = {
        "estimator": estimator,
        "slip_network": slip_network_used(estimator, slip_network),
        "hard": hard,
        "seed": seed,
        "episodes": n,
        "frames": total,
        "line_angle_err_deg": error_stats(acc.angle),
        "line_offset_err_mm": error_stats(acc.offset),
        "line_frames": acc.line_frames,
        "line_detection_rate": None
        if acc.line_frames == 0
        else 1.0 - acc.line_missed / acc.line_frames,
        "contact_iou": {"median": float(np.median(acc.ious)) if acc.ious else None},
        # over the frames in contact (rows 1-3, see true_contact_type)
        "contact_type_accuracy": float(np.trace(acc.types[1:, 1:]) / acc.types[1:].sum())
        if acc.types[1:].sum()
        else None,
        "contact_type_confusion": {
            "labels": list(CONTACT_TYPES),
            "rows_truth_cols_estimate": acc.types.tolist(),
        },
        "slip_accuracy": float(np.trace(conf) / total) if total else None,
        "slip_f1_partial": _f1(conf, int(SlipState.PARTIAL)),
        "slip_confusion": {
            "labels": [s.name.lower() for s in SlipState],
            "rows_truth_cols_estimate": conf.tolist(),
        },
        "slip_lead_ms": {
            "median": float(np.median(acc.leads_ms)) if acc.leads_ms else None,
            "fraction_detected_before_gross": None if acc.events == 0 else acc.early / acc.events,
            "events": acc.events,
            # the same over the events with a true partial-slip phase (see SlipEvent)
            "events_with_partial_phase": acc.phase_events,
            "fraction_detected_before_gross_with_partial_phase": None
            if acc.phase_events == 0
            else acc.phase_early / acc.phase_events,
        },
        "latency_ms": {k: {"median": float(np.median(v))} for k, v in acc.latency.items()},
        "no_contact": {
            "frames": acc.clear_frames,
            "false_contact_rate": None
            if acc.clear_frames == 0
            else acc.false_contacts / acc.clear_frames,
        },
    }
    if report is not None:
        from tacdex.perception.report import write_report

        write_report(report, out, acc.angle, acc.offset, conf, acc.worst, keep)
    return out
