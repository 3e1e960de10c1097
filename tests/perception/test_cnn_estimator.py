"""CNN estimator with the shipped weights: interface, offline loading, equivariance, accuracy."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn import load_estimator
from tacdex.perception.cnn.checkpoint import read_metadata
from tacdex.perception.cnn.estimator import SHIPPED, CNNEstimator
from tacdex.perception.estimator import Estimate, OpenCVEstimator
from tacdex.sim.frame import SlipState


@pytest.fixture(scope="module")
def cnn(request):
    mp = pytest.MonkeyPatch()

    def no_network(*args, **kwargs):
        raise AssertionError("the CNN estimator tried to open a network connection")

    mp.setattr(socket.socket, "connect", no_network)
    mp.setattr(socket, "create_connection", no_network)
    try:
        est = CNNEstimator()  # the shipped weights, loaded with the network cut off
    finally:
        mp.undo()
    return est


def test_shipped_weights_are_small_plain_checkpoints():
    for kind, path in SHIPPED.items():
        assert path.is_file() and path.stat().st_size <= 5 * 1024 * 1024
        meta = read_metadata(path)
        assert meta["kind"] == kind and meta["training"]["epochs_run"] >= 1


def test_load_estimator_by_name():
    assert isinstance(load_estimator("opencv"), OpenCVEstimator)
    assert isinstance(load_estimator("cnn"), CNNEstimator)
    with pytest.raises(ConfigError, match="estimator"):
        load_estimator("resnet")


def test_estimate_interface_and_truth(cnn, box_edge_slide):
    _, frames = box_edge_slide
    cnn.reset()
    estimates = [cnn.estimate(f) for f in frames[:8]]
    e = estimates[-1]
    assert isinstance(e, Estimate)
    out = e.to_json()
    assert out["contact"] is True and out["type"] == "line"
    assert e.contact.mask.shape == frames[0].shape and e.contact.mask.dtype == bool
    truth = frames[7].contact_line
    da = (e.contact.line.angle_rad - truth[0] + math.pi / 2) % math.pi - math.pi / 2
    assert abs(math.degrees(da)) < 3.0
    assert abs(e.contact.line.offset_m - truth[1]) < 0.5e-3
    assert e.contact.line.angle_std_rad > 0 and e.contact.line.offset_std_m > 0
    assert all(
        x.slip.state in (SlipState.STICK, SlipState.PARTIAL, SlipState.GROSS) for x in estimates
    )
    assert set(e.latency_ms) == {"markers", "contact", "slip"}
    # batched contact path agrees with the per-frame one
    batch = cnn.estimate_contacts(
        [f.rgb for f in frames[:8]], frames[0].rgb_ref, frames[0].mm_per_px
    )
    assert abs(batch[-1].line.angle_rad - e.contact.line.angle_rad) < 1e-4


def test_sequence_path_matches_frame_by_frame(cnn, box_edge_slide):
    _, frames = box_edge_slide
    part = frames[:14]
    cnn.reset()
    one = [cnn.estimate(f) for f in part]
    seq = cnn.estimate_sequence(
        [f.rgb for f in part], part[0].rgb_ref, part[0].mm_per_px, [f.t_s for f in part]
    )
    assert [e.slip.state for e in seq] == [e.slip.state for e in one]
    assert [e.t_s for e in seq] == [f.t_s for f in part]
    for a, b in zip(seq, one, strict=True):
        assert a.contact.contact == b.contact.contact
        # the same slip model inputs (image and tracked marker flow) on both paths
        if b.slip.probabilities is not None:
            assert np.allclose(a.slip.probabilities, b.slip.probabilities, atol=1e-5)
        if b.contact.line is not None:
            assert abs(a.contact.line.angle_rad - b.contact.line.angle_rad) < 1e-4
            assert abs(a.contact.line.offset_m - b.contact.line.offset_m) < 1e-6
    with pytest.raises(ConfigError, match="slip_switch"):
        CNNEstimator(slip_switch=0.0)
    with pytest.raises(ConfigError, match="slip_class_weights"):
        CNNEstimator(slip_class_weights=(1.0, 1.0, -1.0, 1.0))
    # the slip filter (sequence path and frame path alike)
    smooth = CNNEstimator(slip_switch=0.2)
    smooth.reset()
    one = [smooth.estimate(f).slip.state for f in part]
    seq = smooth.estimate_sequence([f.rgb for f in part], part[0].rgb_ref, part[0].mm_per_px)
    assert [e.slip.state for e in seq] == one


@pytest.mark.parametrize("refine", [False, True])
def test_rotating_the_image_rotates_the_line(cnn, box_edge_slide, refine):
    _, frames = box_edge_slide
    f = frames[15]
    if not refine:  # the network's own line, without the image refinement
        cnn = CNNEstimator(refine=False)
    cnn.reset()
    a0 = cnn.estimate(f).contact.line
    for k in (1, 2, 3):
        cnn.reset()
        rot = cnn.estimate_images(
            np.rot90(f.rgb, k).copy(), np.rot90(f.rgb_ref, k).copy(), f.mm_per_px
        )
        assert rot.contact.line is not None
        # np.rot90 by k maps sensor (x, y) -> (y, -x) k times: the line turns by -k * 90 deg
        expected = (a0.angle_rad - k * math.pi / 2 + math.pi / 2) % math.pi - math.pi / 2
        da = (rot.contact.line.angle_rad - expected + math.pi / 2) % math.pi - math.pi / 2
        assert abs(math.degrees(da)) < 3.0
        if refine:  # the distance of the line from the centre is kept
            assert abs(abs(rot.contact.line.offset_m) - abs(a0.offset_m)) < 0.4e-3


def test_bad_input_to_the_estimator(cnn, box_edge_slide):
    _, frames = box_edge_slide
    f = frames[0]
    with pytest.raises(InputError, match="non-finite"):
        cnn.estimate_images(np.full(f.rgb.shape, np.nan), f.rgb_ref, f.mm_per_px)
    with pytest.raises(InputError, match="same sensor"):
        cnn.estimate_images(f.rgb[:200], f.rgb_ref, f.mm_per_px)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        cnn.estimate_images(f.rgb[:, :, :2], f.rgb_ref[:, :, :2], f.mm_per_px)
    with pytest.raises(InputError, match="mm_per_px"):
        cnn.estimate_images(f.rgb, f.rgb_ref, float("nan"))
    with pytest.raises(InputError, match=r"expected a .contact. model"):
        CNNEstimator(contact_path=SHIPPED["slip"])


@pytest.fixture(scope="module")
def held_out_scores(cnn):
    """The shipped CNNs on fresh held-out episodes (the eval scenarios of seed 90210, default
    resolution): line errors, per-frame slip accuracy, gross-slip events flagged early."""
    from tacdex.perception.evaluation import line_errors, slip_event
    from tacdex.perception.scenarios import render_case, sample_cases

    ang, off, correct, total, events, early = [], [], 0, 0, 0, 0
    for case in sample_cases(seed=90210, n=12):
        frames = render_case(case)
        cnn.reset()
        pred = []
        for f in frames:
            e = cnn.estimate(f)
            t = f.contact_line
            if np.all(np.isfinite(t)) and e.contact.line is not None:
                da, do = line_errors(e.contact.line.angle_rad, e.contact.line.offset_m, t[0], t[1])
                ang.append(math.degrees(da))
                off.append(do * 1e3)
            pred.append(int(e.slip.state))
            correct += int(e.slip.state) == int(f.slip_state)
            total += 1
        event = slip_event([int(f.slip_state) for f in frames], pred)
        if event is not None:
            events += 1
            early += event.early
    return {
        "angle_deg": np.array(ang),
        "offset_mm": np.array(off),
        "slip_accuracy": correct / total,
        "flagged_early": 1.0 if events == 0 else early / events,
    }


@pytest.mark.slow
def test_shipped_weights_meet_the_line_goals(held_out_scores):
    """Issue 7's line goals, which the shipped CNNs meet on held-out episodes."""
    ang, off = held_out_scores["angle_deg"], held_out_scores["offset_mm"]
    assert np.median(ang) <= 0.5 and np.percentile(ang, 95) <= 2.0
    assert np.median(off) <= 0.1 and np.percentile(off, 95) <= 0.4


# Issue 7's slip accuracy goal, not met on this set: strict, so meeting it turns the test
# red (and the marker must then go).
@pytest.mark.slow
@pytest.mark.xfail(
    strict=True, reason="issue 7 open: CNN slip accuracy 0.76-0.84 on the bench sets, goal 0.97"
)
def test_shipped_weights_meet_the_slip_accuracy_goal(held_out_scores):
    assert held_out_scores["slip_accuracy"] >= 0.97


@pytest.mark.slow
def test_shipped_weights_meet_the_flagging_goal(held_out_scores):
    """Partial slip flagged before gross slip in >= 95 % of this set's events (7 of 7 with
    the nineteenth session's slip model; the goal is not met on every set yet)."""
    assert held_out_scores["flagged_early"] >= 0.95


def test_type_bias_shifts_the_contact_type_decision(box_edge_slide):
    _, frames = box_edge_slide
    f = frames[7]
    assert CNNEstimator().estimate(f).contact.type == "line"
    patchy = CNNEstimator(type_bias=(0.0, 0.0, 0.0, 100.0)).estimate(f).contact
    assert patchy.contact and patchy.type == "patch" and patchy.line is None
    with pytest.raises(ConfigError, match="type_bias"):
        CNNEstimator(type_bias=(0.0, 1.0))
    with pytest.raises(ConfigError, match="type_bias"):
        CNNEstimator(type_bias=(0.0, 0.0, math.nan, 0.0))
    with pytest.raises(ConfigError, match="type_bias"):
        CNNEstimator(type_bias=((0.0,) * 4, (0.0,) * 4, (0.0,) * 4))


def test_the_type_bias_follows_the_image_noise(cnn, box_edge_slide):
    from tacdex.perception.cnn.estimator import (
        CONTACT_TYPE_BIAS,
        CONTACT_TYPE_BIAS_NOISY,
        PRESENCE_NOISE,
    )
    from tacdex.perception.cnn.models import CONTACT_OUTPUTS

    n0, n1 = PRESENCE_NOISE
    np.testing.assert_array_equal(cnn.type_bias(0.0), CONTACT_TYPE_BIAS)
    np.testing.assert_array_equal(cnn.type_bias(1.0), CONTACT_TYPE_BIAS_NOISY)
    mid = 0.5 * (np.array(CONTACT_TYPE_BIAS) + np.array(CONTACT_TYPE_BIAS_NOISY))
    np.testing.assert_allclose(cnn.type_bias(0.5 * (n0 + n1)), mid)
    # an output row whose line logit trails its patch logit by 0.5 more than the clean
    # bias makes up: a patch on a clean image, a line on a noisy one (where the noisy
    # bias, raised by 1, covers it)
    _, frames = box_edge_slide
    f = frames[7]
    est = CNNEstimator(type_bias=(CONTACT_TYPE_BIAS, (0.0, 0.0, CONTACT_TYPE_BIAS[2] + 1, 0.0)))
    row = np.zeros(CONTACT_OUTPUTS, np.float32)
    row[0] = 5.0  # present at every noise level
    row[1 + 3] = CONTACT_TYPE_BIAS[2] + 0.5  # patch logit; the line logit stays 0
    assert est.decode_contact(row, f.shape, f.mm_per_px, noise=0.0).type == "patch"
    assert est.decode_contact(row, f.shape, f.mm_per_px, noise=1.0).type == "line"
    # one bias for every noise level, as four numbers
    flat = CNNEstimator(type_bias=CONTACT_TYPE_BIAS)
    np.testing.assert_array_equal(flat.type_bias(1.0), CONTACT_TYPE_BIAS)
    assert flat.decode_contact(row, f.shape, f.mm_per_px, noise=1.0).type == "patch"


def test_the_presence_threshold_follows_the_image_noise(cnn, box_edge_slide):
    from tacdex.perception.cnn.estimator import PRESENCE_LOGITS, PRESENCE_NOISE
    from tacdex.perception.cnn.models import CONTACT_OUTPUTS

    lo, hi = PRESENCE_LOGITS
    n0, n1 = PRESENCE_NOISE
    assert cnn.presence_threshold(0.0) == lo and cnn.presence_threshold(1.0) == hi
    assert cnn.presence_threshold(0.5 * (n0 + n1)) == pytest.approx(0.5 * (lo + hi))
    # an output row whose presence logit lies between the two thresholds: contact on a
    # clean image, none on a noisy one
    _, frames = box_edge_slide
    f = frames[7]
    row = np.zeros(CONTACT_OUTPUTS, np.float32)
    row[0] = 0.5 * (lo + hi)
    assert cnn.decode_contact(row, f.shape, f.mm_per_px, noise=0.0).contact
    assert not cnn.decode_contact(row, f.shape, f.mm_per_px, noise=1.0).contact
    # equal thresholds: one bar at every noise level
    never = CNNEstimator(presence_logits=(50.0, 50.0))
    assert not any(never.estimate(g).contact.contact for g in frames[6:10])
    with pytest.raises(ConfigError, match="presence_logits"):
        CNNEstimator(presence_logits=(0.0, math.inf))


def test_lines_the_image_does_not_confirm_are_withheld(box_edge_slide):
    from tacdex.perception.cnn.refine import LineRefiner, RefineConfig

    _, frames = box_edge_slide
    strict = RefineConfig(min_pixels=10**6)  # no band can hold this much signal
    out = {}
    for verify in (True, False):
        est = CNNEstimator(verify_lines=verify)
        est.refiner = LineRefiner(strict)
        raw = CNNEstimator(refine=False)
        est.reset()
        raw.reset()
        out[verify] = [(est.estimate(f), raw.estimate(f)) for f in frames[:10]]
    lines = 0
    for (held, raw), (kept, _) in zip(out[True], out[False], strict=True):
        assert held.contact.type == raw.contact.type == kept.contact.type
        if raw.contact.type == "line":
            lines += 1
            assert held.contact.line is None  # unconfirmed: a line contact without a line
            assert kept.contact.line.angle_rad == raw.contact.line.angle_rad  # the CNN's own
        # the slip state does not depend on whether the line was confirmed
        assert held.slip.state == kept.slip.state == raw.slip.state
    assert lines >= 3


def test_slip_probabilities_replay_to_the_reported_states(cnn, box_edge_slide):
    """The CNN's SlipEstimate carries the temporal head's p(stick, partial, gross) before its
    decision rule; the rule replayed on them (benchmarks/cnn_slip_rule.py) gives the states."""
    from tacdex.perception.cnn.slip_temporal import PARTIAL_WEIGHT, SLIPPING_WEIGHT
    from tacdex.perception.slip_sequence import decide

    _, frames = box_edge_slide
    cnn.reset()
    prev, replayed, reported = 1, [], []
    for f in frames:
        e = cnn.estimate(f)
        p = e.slip.probabilities
        if not e.contact.contact:
            assert p is None
            prev = 1
            continue
        assert p is not None and np.isclose(sum(p), 1.0) and min(p) >= 0.0
        prev = decide(np.array(p), np.array(PARTIAL_WEIGHT), prev, np.array(SLIPPING_WEIGHT))[0]
        replayed.append(prev)
        reported.append(int(e.slip.state))
    assert len(reported) >= 10 and len(set(reported)) >= 2 and replayed == reported


def test_a_marker_flow_slip_checkpoint_tracks_the_markers(cnn, tmp_path, box_edge_slide):
    """A slip model trained with the markers' flow (``train slip --marker-flow``) makes the
    estimator track them; the frame-by-frame and batched paths give it the same inputs. The
    shipped (image-channel) model needs no tracking."""
    import torch

    from tacdex.perception.cnn.checkpoint import save_checkpoint
    from tacdex.perception.cnn.models import SlipCNN

    _, frames = box_edge_slide
    torch.manual_seed(3)
    path = save_checkpoint(SlipCNN(flow=1).eval(), tmp_path / "slip_flow.pt")
    est = CNNEstimator(slip_path=path, temporal=False)
    assert est._flow is not None and cnn._flow is None
    part = frames[18:32]  # into the slide: the markers move
    est.reset()
    one = [est.estimate(f) for f in part]
    assert est._flow.active and np.abs(est._hist[-1][2:4]).max() > 0.05  # pitches moved
    seq = est.estimate_sequence([f.rgb for f in part], part[0].rgb_ref, part[0].mm_per_px)
    assert [e.slip.state for e in seq] == [e.slip.state for e in one]
    for a, b in zip(seq, one, strict=True):
        if b.slip.probabilities is not None:
            assert np.allclose(a.slip.probabilities, b.slip.probabilities, atol=1e-5)
    assert sum(b.slip.probabilities is not None for b in one) >= 10
