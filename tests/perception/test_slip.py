"""Slip state against the simulator's ground truth (brush model with stick/slip memory)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.perception.estimator import OpenCVEstimator
from tacdex.perception.slip import SlipConfig, fit_rigid_2d
from tacdex.sim import ImageOptions, ScriptedPress, SlipState, gelslim3, render_scripted


def _run(scenario: ScriptedPress, config=None, seed: int = 1):
    frames = render_scripted(scenario, config or gelslim3(), ImageOptions.noisy(), seed=seed)
    est = OpenCVEstimator()
    pred = np.array([int(est.estimate(f).slip.state) for f in frames])
    truth = np.array([f.slip_state for f in frames])
    return pred, truth, est


def test_rigid_fit_recovers_a_known_motion():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 100, (20, 2))
    a = 0.3
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    dst = src @ r.T + [4.0, -2.5]
    r_fit, t_fit = fit_rigid_2d(src, dst)
    assert np.allclose(r_fit, r, atol=1e-12) and np.allclose(t_fit, [4.0, -2.5], atol=1e-10)


def test_pressing_without_sliding_is_stick():
    sc = ScriptedPress(
        "box",
        (30.0, 20.0, 20.0),
        (math.pi / 4, 0.0, 0.5),
        press_m=0.5e-3,
        frames=24,
        approach_frames=6,
    )
    pred, truth, _ = _run(sc)
    assert np.all(truth <= SlipState.STICK)
    assert not np.any(pred >= SlipState.PARTIAL)
    assert np.mean(pred == truth) >= 0.9  # the first, faintest touch may read as none


def test_sliding_sphere_goes_partial_then_gross():
    sc = ScriptedPress(
        "sphere",
        (20.0,),
        (0.0, 0.0, 0.0),
        press_m=0.8e-3,
        slide_m=(0.004, 0.0),
        frames=30,
        approach_frames=6,
    )
    pred, truth, _ = _run(sc)
    onset = int(np.argmax(truth == SlipState.GROSS))
    assert onset > 0
    first_partial = np.flatnonzero(pred == SlipState.PARTIAL)
    assert len(first_partial) and first_partial[0] < onset  # flagged before gross slip
    assert np.mean(pred[-10:] == SlipState.GROSS) >= 0.8
    assert not np.any(pred[:6] >= SlipState.PARTIAL)  # nothing slips while pressing in


def test_edge_sliding_along_its_normal_is_detected_as_slip():
    sc = ScriptedPress(
        "box",
        (25.0, 20.0, 20.0),
        (math.pi / 4, 0.0, 0.5),
        press_m=0.6e-3,
        slide_m=(0.0, 0.004),
        frames=30,
        approach_frames=6,
    )
    pred, truth, _ = _run(sc)
    slipping = truth >= SlipState.PARTIAL
    assert np.mean(pred[slipping] >= SlipState.PARTIAL) >= 0.8
    assert np.mean(pred[~slipping] <= SlipState.STICK) >= 0.8


def test_no_contact_is_none_and_gel_without_markers_has_zero_confidence():
    cfg = gelslim3().with_(marker_darkness=0.0)
    sc = ScriptedPress(
        "sphere",
        (20.0,),
        (0.0, 0.0, 0.0),
        press_m=0.8e-3,
        slide_m=(0.002, 0.0),
        frames=8,
        approach_frames=2,
    )
    frames = render_scripted(sc, cfg, ImageOptions(), seed=0)
    est = OpenCVEstimator()
    first = est.estimate(frames[0].rgb_ref, frames[0].rgb_ref, frames[0].mm_per_px)
    assert first.slip.state == SlipState.NONE and not first.contact.contact
    for f in frames[2:]:
        e = est.estimate(f)
        assert e.markers is None
        assert e.slip.state == SlipState.STICK and e.slip.confidence == 0.0


@pytest.mark.parametrize("field", ["window", "gross_ratio", "residual_px"])
def test_config_is_validated(field):
    bad = {"window": 0, "gross_ratio": 1.5, "residual_px": -1.0}[field]
    with pytest.raises(ValueError, match=field):
        SlipConfig(**{field: bad})


def _runs(states: np.ndarray) -> list[tuple[int, int]]:
    """(state, length) of the runs of equal consecutive states."""
    out: list[tuple[int, int]] = []
    for s in states:
        if out and out[-1][0] == s:
            out[-1] = (s, out[-1][1] + 1)
        else:
            out.append((int(s), 1))
    return out


def test_confirmation_removes_one_frame_flicker_and_keeps_the_truth():
    """With ``confirm_frames`` = 2 no stick/partial/gross state is reported for a single
    frame between two others; every reported state is the per-frame decision of this or
    the previous frame (at most one frame of lag), and the sequence still follows the
    simulator's truth, partial slip flagged before gross slip."""
    sc = ScriptedPress(
        "sphere",
        (20.0,),
        (0.0, 0.0, 0.0),
        press_m=0.6e-3,
        slide_m=(0.003, -0.0015),
        friction=0.5,
        frames=30,
        approach_frames=6,
    )
    frames = render_scripted(sc, gelslim3(), ImageOptions.noisy(), seed=4)
    truth = np.array([f.slip_state for f in frames])
    preds = {}
    for k in (1, 2):  # every per-frame decision; two frames to confirm a change
        est = OpenCVEstimator(slip=SlipConfig(confirm_frames=k))
        preds[k] = np.array([int(est.estimate(f).slip.state) for f in frames])
    runs = _runs(preds[2])
    inner = [n for s, n in runs[1:-1] if s != SlipState.NONE]
    assert all(n >= 2 for n in inner)
    raw, shown = preds[1], preds[2]
    assert np.all((shown == raw) | (shown == np.r_[raw[:1], raw[:-1]]))
    assert np.mean(shown == truth) >= 0.85
    onset = int(np.argmax(truth == SlipState.GROSS))
    assert onset > 0 and np.any(shown[:onset] == SlipState.PARTIAL)


def test_confirm_frames_is_validated():
    with pytest.raises(ValueError, match="confirm_frames"):
        SlipConfig(confirm_frames=0)


def _growth(scenario: ScriptedPress) -> tuple[np.ndarray, np.ndarray]:
    frames = render_scripted(scenario, gelslim3(), ImageOptions.noisy(), seed=1)
    est = OpenCVEstimator()
    g = np.array([est.estimate(f).slip.growth_fraction for f in frames])
    return g, np.array([f.slip_state for f in frames])


def test_growth_fraction_follows_the_true_stick_region():
    """Sticking markers' displacements grow in proportion (a fixed share of the object's
    motion, whatever the gel's smoothing); once the rim slips, part of them stop."""
    slide = ScriptedPress(
        "sphere",
        (20.0,),
        (0.0, 0.0, 0.0),
        press_m=0.8e-3,
        slide_m=(0.004, 0.0),
        frames=30,
        approach_frames=6,
    )
    g, truth = _growth(slide)
    ok = np.isfinite(g)
    assert np.mean(g[ok & (truth == SlipState.STICK)]) >= 0.95
    assert np.mean(g[ok & (truth >= SlipState.PARTIAL)]) <= 0.9
    # a short slide under high friction: every point sticks, the markers keep growing
    stuck = ScriptedPress(
        "box",
        (30.0, 20.0, 20.0),
        (math.pi / 4, 0.0, 0.5),
        press_m=0.7e-3,
        slide_m=(0.0008, 0.0),
        friction=0.9,
        frames=30,
        approach_frames=6,
    )
    g, truth = _growth(stuck)
    assert np.all(truth <= SlipState.STICK) and np.isfinite(g).sum() >= 10
    assert np.mean(g[np.isfinite(g)]) >= 0.9


@pytest.mark.parametrize("value", [0.0, 1.5, float("nan")])
def test_growth_settings_are_validated(value):
    with pytest.raises(ValueError, match="growth_stick"):
        SlipConfig(growth_stick=value)
    with pytest.raises(ValueError, match="growth_ratio"):
        SlipConfig(growth_ratio=value)


def test_growth_fraction_closed_form():
    """Markers displaced by alpha_i x D(t) (any smoothing factors alpha_i) all grow in
    proportion; markers frozen at their displacement (a friction limit) do not."""
    from tacdex.perception.marker_growth import growth_fraction
    from tacdex.perception.markers import MarkerTrack

    rng = np.random.default_rng(2)
    ref = rng.uniform(50, 250, (40, 2)).astype(np.float32)
    alpha = rng.uniform(0.4, 1.0, (40, 1))
    direction = np.array([[0.8, 0.6]])
    old = ref + alpha * 3.0 * direction
    now = ref + alpha * 4.0 * direction
    frozen = np.arange(40) < 10
    now[frozen] = old[frozen]
    inside = np.ones(40, bool)
    track = MarkerTrack(ref, now.astype(np.float32), np.ones(40, bool))
    assert growth_fraction(track, inside, old.astype(np.float32)) == pytest.approx(0.75)
    stuck = MarkerTrack(ref, (ref + alpha * 4.0 * direction).astype(np.float32), inside)
    assert growth_fraction(stuck, inside, old.astype(np.float32)) == 1.0
    assert math.isnan(growth_fraction(stuck, inside, None))
