"""Line refinement: a perturbed line is pulled back to the simulator's true line."""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np
import pytest

from tacdex.errors import ConfigError
from tacdex.perception.cnn.augment import harden_episode
from tacdex.perception.cnn.refine import LineRefiner, RefineConfig
from tacdex.perception.contact import LineEstimate
from tacdex.perception.evaluation import line_errors
from tacdex.perception.scenarios import render_clear, sample_cases
from tacdex.sim import ImageOptions


@pytest.mark.parametrize("pool", [1, 2])
def test_refiner_recovers_the_true_line(box_edge_slide, pool):
    _, frames = box_edge_slide
    rng = np.random.default_rng(11)
    refiner = LineRefiner(RefineConfig(along_pool=pool))
    before, after = [], []
    for f in frames[5::5]:
        t = f.contact_line
        guess = LineEstimate(
            t[0] + math.radians(rng.choice([-1, 1]) * 2.0),
            t[1] + rng.choice([-1, 1]) * 0.4e-3,
            t[2],
            math.radians(2.0),
            0.4e-3,
        )
        got = refiner.refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, 1.5e-3)
        before.append(line_errors(guess.angle_rad, guess.offset_m, t[0], t[1]))
        after.append(line_errors(got.angle_rad, got.offset_m, t[0], t[1]))
    a = np.degrees(np.array(after)[:, 0])
    o = np.array(after)[:, 1] * 1e3
    assert np.median(a) < 0.5 and a.max() < 1.0
    assert np.median(o) < 0.1 and o.max() < 0.2
    assert np.all(np.array(after)[:, 0] < np.array(before)[:, 0])


def test_refiner_does_not_confirm_a_line_the_image_does_not_show(box_edge_slide):
    _, frames = box_edge_slide
    f = frames[0]
    guess = LineEstimate(0.3, 1e-3, 0.02, 0.01, 1e-4)
    # no contact at all: nothing in the band
    assert LineRefiner().refine(f.rgb_ref, f.rgb_ref, f.mm_per_px, guess, 1e-3) is None
    # a real edge, but the guess crosses it at 60 deg: the refit would turn past the
    # second chance's 30 deg, however unsure the guess
    f = frames[-1]
    t = f.contact_line
    crossing = LineEstimate(t[0] + math.radians(60.0), t[1], t[2], math.radians(30.0), 0.2e-3)
    assert LineRefiner().refine(f.rgb, f.rgb_ref, f.mm_per_px, crossing, 1.5e-3) is None
    with pytest.raises(ConfigError, match="iterations"):
        RefineConfig(iterations=0)
    with pytest.raises(ConfigError, match="along_pool"):
        RefineConfig(along_pool=0)


@pytest.mark.parametrize("turn_deg", [-15.0, 12.0, 20.0])
def test_a_guess_off_by_more_than_the_turn_limit_gets_a_second_chance(box_edge_slide, turn_deg):
    # the refit turns past max_turn_deg (8) from the guess: without the second chance the
    # line is withheld; with it, the strip around the refit confirms the simulator's line,
    # for a guess that is unsure of its angle (10 deg, 1 sigma), not for a confident one
    _, frames = box_edge_slide
    f = frames[-1]
    t = f.contact_line

    def guess(std_deg: float) -> LineEstimate:
        return LineEstimate(t[0] + math.radians(turn_deg), t[1], t[2], math.radians(std_deg), 4e-4)

    once = LineRefiner(RefineConfig(rescue_turn_deg=8.0))
    assert once.refine(f.rgb, f.rgb_ref, f.mm_per_px, guess(10.0), 1.5e-3) is None
    got = LineRefiner().refine(f.rgb, f.rgb_ref, f.mm_per_px, guess(10.0), 1.5e-3)
    da, do = line_errors(got.angle_rad, got.offset_m, t[0], t[1])
    assert math.degrees(da) < 0.5 and do < 0.1e-3
    # a turn of more than 3 sigmas from a confident guess, or a guess without uncertainty
    for confident in (guess(abs(turn_deg) / 4), guess(math.nan)):
        assert LineRefiner().refine(f.rgb, f.rgb_ref, f.mm_per_px, confident, 1.5e-3) is None
    with pytest.raises(ConfigError, match="rescue_agree_deg"):
        RefineConfig(rescue_agree_deg=10.0)


def test_refiner_confirms_no_line_in_the_noise_of_dark_borders():
    # Normalising by the reference brightness multiplies the camera's noise (even in grey
    # levels) where the gel is dark: the strip's floor has to follow it there. Held-out
    # sensors with the object clear of the gel, strong noise and vignetting; line guesses
    # along the four borders, where the vignetting darkens the gel most.
    opts = ImageOptions(noise_std=8.0, vignetting=0.6)
    adaptive, uniform = LineRefiner(), LineRefiner(RefineConfig(adaptive_floor=False))
    false_uniform = 0
    for case in sample_cases(3000, 6):
        for f in render_clear(dataclasses.replace(case, options=opts), 4):
            h, w = f.rgb.shape[:2]
            m = f.mm_per_px * 1e-3
            borders = [(0.0, -0.42 * h * m), (0.0, 0.42 * h * m)]
            borders += [(-math.pi / 2, -0.42 * w * m), (-math.pi / 2, 0.42 * w * m)]
            for angle, offset in borders:
                guess = LineEstimate(angle, offset, 0.03, math.radians(1.0), 0.2e-3)
                assert adaptive.refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, 1.5e-3) is None
                got = uniform.refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, 1.5e-3)
                false_uniform += got is not None
    assert false_uniform >= 3  # one floor for the whole strip confirms lines of noise


def test_a_wide_contact_is_refined_onto_its_centre_line():
    # a 22.7 mm cylinder pressed 0.95 mm, its axis near the +-90 deg wrap: 7.5 mm wide in
    # contact, wider than a band capped at 4 mm could hold (the cap before the 24th session)
    from tacdex.sim import ScriptedPress, render_scripted

    yaw = math.radians(-88.0)
    press = ScriptedPress("cylinder", (22.7, 37.9), (0.0, 0.0, yaw), press_m=0.95e-3, frames=8)
    f = render_scripted(press, seed=3)[-1]
    t = f.contact_line
    width_m = f.contact_mask.sum() * (f.mm_per_px * 1e-3) ** 2 / t[2]
    assert width_m > 7e-3

    def refined(config: RefineConfig) -> list[tuple[float, float]]:
        out = []
        for sa, so in ((1, 1), (-1, -1), (1, -1), (-1, 1)):
            guess = LineEstimate(
                t[0] + sa * math.radians(2.0), t[1] + so * 0.4e-3, t[2], math.radians(0.4), 4e-4
            )
            got = LineRefiner(config).refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, width_m)
            out.append(
                (math.inf, math.inf)
                if got is None
                else line_errors(got.angle_rad, got.offset_m, t[0], t[1])
            )
        return out

    for da, do in refined(RefineConfig()):
        assert math.degrees(da) < 0.5 and do < 0.1e-3
    # the band cut to 4 mm sees one flank: lines withheld, turned or shifted off
    capped = refined(RefineConfig(max_band_mm=4.0, iterations=2))
    assert sum(math.degrees(da) > 1.0 or do > 0.5e-3 for da, do in capped) >= 2


def test_settings_from_key_value_overrides():
    cfg = RefineConfig.with_overrides(["max_band_mm=4", "iterations=2", "adaptive_floor=no"])
    assert cfg == dataclasses.replace(
        RefineConfig(), max_band_mm=4.0, iterations=2, adaptive_floor=False
    )
    assert RefineConfig.with_overrides([]) == RefineConfig()
    for bad, named in [
        ("nope=1", "refine"),
        ("with_overrides=1", "refine"),  # a method, not a setting
        ("iterations", "refine"),
        ("iterations=2.5", "iterations"),
        ("adaptive_floor=maybe", "adaptive_floor"),
        ("iterations=0", "iterations"),  # out of the field's own range
    ]:
        with pytest.raises(ConfigError) as info:
            RefineConfig.with_overrides([bad])
        assert info.value.field == named


def test_smoothing_along_the_line_follows_the_image_noise(box_edge_slide):
    # noisy = 0 (or NaN) refines as along_sigma_px alone does; beyond 1 is clipped to 1;
    # a noisy frame's longer smoothing changes the fit, and is fitted again on a strip
    # cut along the first refit: two strips instead of one
    _, frames = box_edge_slide
    hard, _ = harden_episode(frames, [], 4.0, np.random.default_rng(0))
    f = hard[-1]
    t = f.contact_line
    guess = LineEstimate(t[0] + math.radians(2.0), t[1] + 0.4e-3, t[2], math.radians(2.0), 4e-4)

    def refined(config: RefineConfig, noisy: float) -> tuple[float, float]:
        got = LineRefiner(config).refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, 1.5e-3, noisy=noisy)
        return got.angle_rad, got.offset_m

    both = RefineConfig(along_sigma_px=4.0, along_sigma_noisy_px=8.0)
    clean = RefineConfig(along_sigma_px=4.0, along_sigma_noisy_px=4.0)
    assert refined(both, 0.0) == refined(clean, 0.0) == refined(both, math.nan)
    assert refined(both, 1.0) == refined(both, 3.0) != refined(both, 0.0)
    assert refined(clean, 1.0) == refined(clean, 0.0)
    strips = []
    refiner = LineRefiner(both)
    cut = refiner._strip
    refiner._strip = lambda view, line: strips.append(view.along_sigma_px) or cut(view, line)
    refiner.refine(f.rgb, f.rgb_ref, f.mm_per_px, guess, 1.5e-3, noisy=0.5)
    assert strips == [6.0, 6.0]  # halfway: the mean of the two lengths, on two strips
    # and the noisy setting finds the simulator's line on the hardened frames
    refiner = LineRefiner()
    errs = []
    for g in hard[5::3]:
        tt = g.contact_line
        off = LineEstimate(
            tt[0] - math.radians(2.0), tt[1] - 0.4e-3, tt[2], math.radians(2.0), 4e-4
        )
        got = refiner.refine(g.rgb, g.rgb_ref, g.mm_per_px, off, 1.5e-3, noisy=1.0)
        errs.append(line_errors(got.angle_rad, got.offset_m, tt[0], tt[1]))
    e = np.array(errs)
    assert np.median(np.degrees(e[:, 0])) < 0.5 and np.median(e[:, 1]) < 0.1e-3
    with pytest.raises(ConfigError, match="along_sigma_noisy_px"):
        RefineConfig(along_sigma_noisy_px=0.1)


def test_the_refinement_replay_gives_the_estimators_own_lines(monkeypatch):
    # benchmarks/cnn_line_replay.py re-runs only the refinement on the network's cached,
    # decoded contacts; its lines must be the ones the estimator reports frame by frame
    import importlib.util
    from pathlib import Path

    from tacdex.perception.cnn.estimator import CNNEstimator

    path = Path(__file__).parents[2] / "benchmarks" / "cnn_line_replay.py"
    spec = importlib.util.spec_from_file_location("cnn_line_replay", path)
    replay = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "cnn_line_replay", replay)  # for its dataclass
    spec.loader.exec_module(replay)
    cnn = CNNEstimator()
    for hard in (False, True):
        episodes = replay.rendered(3001, 2, hard)
        lines = [
            lf
            for i, fr in enumerate(episodes)
            for lf in replay.network_lines(cnn, 3001, i, fr, None)
        ]
        got = [e for e, _ in replay.replay(cnn, lines)]
        want = []
        for frames in episodes:
            cnn.reset()
            for f in frames:
                line = cnn.estimate(f).contact.line
                if np.all(np.isfinite(f.contact_line)):
                    want.append(replay.errors(line, np.asarray(f.contact_line)))
        assert len(got) == len(want) > 20
        assert got == want
        assert sum(e is not None for e in got) > 20
