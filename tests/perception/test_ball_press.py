"""Ball presses found in images (no ground truth given), checked against the simulator's
contact and depth; a photometric model calibrated on them alone; the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from perc_helpers import run_cli

from tacdex.errors import ConfigError, InputError, TacdexError
from tacdex.perception.ball_press import calibrate_indentation, find_ball_press
from tacdex.perception.indentation import (
    BALL_SPOTS,
    FLAT_SLOPE,
    GradientModel,
    IndentationEstimator,
    ball_press_frames,
    fit_gradient_model,
)
from tacdex.perception.io import write_image
from tacdex.sim.config import ImageOptions, gelslim3
from tacdex.sim.scripted import ScriptedPress
from tacdex.sim.sensor_model import GelSlimModel

BALL_MM = 5.0
SEED = 3


@pytest.fixture(scope="module")
def ball_frames():
    """A simulated calibration session: one 5 mm ball at four spots, one noisy sensor."""
    return ball_press_frames(BALL_MM, seed=SEED, spots=BALL_SPOTS[:4])


@pytest.fixture(scope="module")
def sensor():
    """A press renderer on the same sensor (the same reference image)."""
    model = GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=SEED)

    def press(sc: ScriptedPress):
        model.reset()  # the gel at rest between presses
        return model.render(sc.shape, sc.poses()[-1], sc.friction)

    return model, press


@pytest.fixture(scope="module")
def cylinder(sensor):
    _, press = sensor
    return press(
        ScriptedPress("cylinder", (10.0, 40.0), (0.0, 0.0, 0.4), offset_m=(1e-3, 0), press_m=6e-4)
    )


def test_the_press_is_found_where_the_simulator_put_it(ball_frames):
    for f in ball_frames:
        p = find_ball_press(f.rgb, f.rgb_ref, f.mm_per_px, BALL_MM)
        rows, cols = np.nonzero(f.contact_mask)
        assert math.hypot(p.centre_px[0] - cols.mean(), p.centre_px[1] - rows.mean()) < 1.0
        # the steepest change lies at or just inside the true contact's edge
        true_radius = math.sqrt(len(rows) / math.pi)
        assert 0.7 * true_radius <= p.radius_px <= true_radius
        # the pixels given a slope lie in the true contact; their slopes are the gel's
        assert f.contact_mask[p.inside].mean() > 0.99
        dv, du = np.gradient(f.depth_mm.astype(np.float64))
        du, dv = du / f.mm_per_px, dv / f.mm_per_px
        err = np.hypot(p.du - du, p.dv - dv)[p.inside]
        # near the centre the cap's slope grows by 1 / R per px, so a centre 1 px off (the
        # bound above) tilts it by up to 1 / R (0.042 for this ball)
        assert np.sqrt(np.mean(err**2)) < 1.0 / (0.5 * BALL_MM / f.mm_per_px)
        assert np.abs(np.hypot(du, dv)[p.inside]).max() > 0.3  # steep slopes are covered
        # the pixels taken as flat are flat (the skirt's tail has faded there)
        flat = p.known & ~p.inside
        assert flat.sum() > 0.5 * f.contact_mask.size
        assert np.hypot(du, dv)[flat].max() < FLAT_SLOPE


def test_the_press_is_found_on_hard_images(ball_frames):
    # the eval's hardest corruption: strong noise, uneven light, blur, JPEG, hidden markers
    from tacdex.perception.cnn.augment import harden_frames

    radius_px = 0.3 / ball_frames[0].mm_per_px
    hard = harden_frames(ball_frames, radius_px, np.random.default_rng(SEED))
    for f, h in zip(ball_frames, hard, strict=True):
        p = find_ball_press(h.rgb, h.rgb_ref, h.mm_per_px, BALL_MM)
        rows, cols = np.nonzero(f.contact_mask)
        assert math.hypot(p.centre_px[0] - cols.mean(), p.centre_px[1] - rows.mean()) < 2.0
        assert 0.6 * math.sqrt(len(rows) / math.pi) <= p.radius_px
        assert f.contact_mask[p.inside].mean() > 0.99


def test_a_model_fitted_on_ball_images_alone_reconstructs_a_cylinder(ball_frames, cylinder):
    f0 = ball_frames[0]
    est, presses = calibrate_indentation(
        [f.rgb for f in ball_frames], f0.rgb_ref, f0.mm_per_px, BALL_MM
    )
    assert len(presses) == len(ball_frames)
    truth = IndentationEstimator(fit_gradient_model(ball_frames))  # with the true depths
    true = cylinder.depth_mm
    got = est.estimate(cylinder.rgb, cylinder.rgb_ref, cylinder.mm_per_px)
    ref = truth.estimate(cylinder.rgb, cylinder.rgb_ref, cylinder.mm_per_px)
    corr = np.corrcoef(got.ravel(), true.ravel())[0, 1]
    assert corr > 0.99
    assert corr > np.corrcoef(ref.ravel(), true.ravel())[0, 1] - 0.01
    assert abs(got.max() - true.max()) < 0.1 * true.max()


def test_bad_presses_are_refused_with_the_reason(ball_frames, sensor):
    f = ball_frames[0]
    with pytest.raises(InputError, match="does not differ"):
        find_ball_press(f.rgb_ref, f.rgb_ref, f.mm_per_px, BALL_MM)
    with pytest.raises(InputError, match=r"wider than a 1\.0 mm ball"):
        find_ball_press(f.rgb, f.rgb_ref, f.mm_per_px, 1.0)
    for bad in (0.0, -2.0, math.nan):
        with pytest.raises(ConfigError, match="diameter_mm"):
            find_ball_press(f.rgb, f.rgb_ref, f.mm_per_px, bad)
    _, press = sensor
    edge = press(ScriptedPress("sphere", (BALL_MM,), offset_m=(0.0, 16.5e-3), press_m=8e-4))
    with pytest.raises(InputError, match="border"):
        find_ball_press(edge.rgb, edge.rgb_ref, edge.mm_per_px, BALL_MM)
    with pytest.raises(InputError, match="at least one"):
        calibrate_indentation([], f.rgb_ref, f.mm_per_px, BALL_MM)


def test_cli_calibrates_from_ball_images_and_estimates_the_indentation(
    tmp_path, capsys, ball_frames, cylinder
):
    ref = tmp_path / "ref.png"
    write_image(ref, ball_frames[0].rgb_ref)
    balls = []
    for i, f in enumerate(ball_frames):
        balls.append(str(tmp_path / f"ball{i}.png"))
        write_image(balls[-1], f.rgb)
    model = tmp_path / "gel.npz"
    argv = ["calibrate-indentation", *balls, "--reference", str(ref)]
    code, out = run_cli([*argv, "--ball-diameter-mm", "5", "--out", str(model), "--json"], capsys)
    assert code == 0
    fit = json.loads(out)
    assert [p["image"] for p in fit["presses"]] == balls
    assert fit["ball_diameter_mm"] == 5.0 and fit["rms_slope_error"] < 0.05
    assert GradientModel.load(model).coef.shape == (10, 2)
    img, depth = tmp_path / "cyl.png", tmp_path / "cyl.npy"
    write_image(img, cylinder.rgb)
    est = ["estimate", str(img), "--reference", str(ref)]
    indent = ["--indentation", str(model), "--depth-out", str(depth)]
    code, out = run_cli([*est, *indent, "--json"], capsys)
    assert code == 0
    summary = json.loads(out)["indentation"]
    written = np.load(depth, allow_pickle=False)
    assert written.shape == cylinder.depth_mm.shape
    assert summary["max_mm"] == pytest.approx(float(written.max()), abs=1e-4)
    assert summary["max_mm"] == pytest.approx(float(cylinder.depth_mm.max()), rel=0.1)
    # bad arguments name the problem; nothing is written
    with pytest.raises(TacdexError, match="needs --indentation"):
        run_cli([*est, "--depth-out", "x.npy"], capsys)
    with pytest.raises(TacdexError, match="not a --sequence"):
        seq = ["estimate", "--sequence", str(tmp_path), "--reference", str(ref)]
        run_cli([*seq, "--indentation", str(model)], capsys)
    with pytest.raises(TacdexError, match=r"ref\.png: no ball press found"):
        bad = [*argv[:1], balls[0], str(ref), "--reference", str(ref), "--ball-diameter-mm", "5"]
        run_cli([*bad, "--out", str(tmp_path / "bad.npz")], capsys)
    assert not (tmp_path / "bad.npz").exists()
    with pytest.raises(TacdexError, match="ball-diameter-mm"):
        run_cli([*argv, "--ball-diameter-mm", "0", "--out", str(model)], capsys)
