"""The scoring rules shared by ``tacdex eval`` and the processing report."""

import math

import numpy as np

from tacdex.datasets.estimators import CONTACT_TYPES as RESULT_CODES
from tacdex.datasets.report import true_contact_types
from tacdex.perception.evaluation import true_contact_type
from tacdex.perception.scoring import contact_types, error_stats, line_errors
from tacdex.sim.frame import SlipState


def test_line_errors_treat_a_line_and_its_reverse_alike():
    # the same line drawn the other way: angle + pi, the normal and so the offset flipped
    rng = np.random.default_rng(3)
    a = rng.uniform(-math.pi / 2, math.pi / 2, 50)
    off = rng.uniform(-5e-3, 5e-3, 50)
    da, do = line_errors(a - np.sign(a) * math.pi, -off, a, off)
    np.testing.assert_allclose(da, 0.0, atol=1e-12)
    np.testing.assert_allclose(do, 0.0, atol=1e-12)
    # small errors come out as themselves, across the +-pi/2 wrap too
    da, do = line_errors(math.pi / 2 - 0.01, 0.002, -math.pi / 2 + 0.02, -0.0015)
    assert math.isclose(float(da), 0.03, abs_tol=1e-12)
    assert math.isclose(float(do), 0.0005, abs_tol=1e-12)


def test_line_errors_of_arrays_are_those_of_each_element():
    rng = np.random.default_rng(4)
    est = rng.uniform(-math.pi / 2, math.pi / 2, (20, 2)) * [1.0, 4e-3]
    gt = rng.uniform(-math.pi / 2, math.pi / 2, (20, 2)) * [1.0, 4e-3]
    da, do = line_errors(est[:, 0], est[:, 1], gt[:, 0], gt[:, 1])
    one = [line_errors(*e, *g) for e, g in zip(est, gt, strict=True)]
    np.testing.assert_array_equal(da, [float(x) for x, _ in one])
    np.testing.assert_array_equal(do, [float(y) for _, y in one])
    assert np.all((da >= 0) & (da <= math.pi / 2))


def test_contact_types_rule_and_broadcasting():
    assert str(contact_types(False, True, True)) == "none"
    assert str(contact_types(True, True, True)) == "line"
    assert str(contact_types(True, False, True)) == "point"
    assert str(contact_types(True, False, False)) == "patch"
    got = contact_types(np.array([True, True, False]), np.array([False, True, False]), False)
    assert got.tolist() == ["patch", "line", "none"]


def test_eval_and_processing_report_type_the_same_frames_alike(box_edge_slide):
    # the eval's per-frame rule on simulated frames against the report's on their columns
    _, frames = box_edge_slide
    truth = {
        "slip_state": np.array([int(f.slip_state) for f in frames], np.uint8),
        "contact_line": np.stack([np.asarray(f.contact_line) for f in frames]),
        "object_kind": np.zeros(len(frames), np.int64),  # a box
    }
    assert all((f.slip_state == SlipState.NONE) == (not f.contact_mask.any()) for f in frames), (
        "the report tells contact by the slip state, the eval by the contact mask"
    )
    report = [RESULT_CODES[c] for c in true_contact_types(truth)]
    assert report == [true_contact_type(f, tip=False) for f in frames]
    assert "line" in report


def test_error_stats_are_the_median_and_the_interpolated_95th_percentile():
    # order statistics of 1, 2, 3, 4: the median halfway between 2 and 3; the 95th
    # percentile at position 0.95 x 3 = 2.85, i.e. 3 + 0.85 (4 - 3)
    got = error_stats([4.0, 1.0, 3.0, 2.0])
    assert got["median"] == 2.5
    assert abs(got["p95"] - 3.85) < 1e-12
    assert error_stats([]) == {"median": None, "p95": None}
