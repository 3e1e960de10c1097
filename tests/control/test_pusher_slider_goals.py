"""The issue's closed-loop goals on the pybullet plant (slow: run with ``-m slow``).

Tracking goals are asserted; solve-time goals depend on the machine and its load, so they
are measured and reported by ``benchmarks/bench_push.py`` instead of asserted here.
"""

from __future__ import annotations

import pytest

from tacdex.control.pusher_slider.runner import Task, run_task

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("controller", ["fom", "miqp"])
def test_straight_line_converges_within_3_s(controller: str) -> None:
    _, met = run_task(Task(controller, "line", plant="pybullet"))
    # the goal: lateral error <= 2 mm after 3 s
    assert met["lateral_err_at_3s_mm"] <= 2.0
    assert met["max_lateral_err_after_3s_mm"] <= 2.0
    assert met["events"]["fallback_stop"] == 0


@pytest.mark.parametrize("controller", ["fom", "lms", "miqp"])
def test_eight_track_rms_within_3_mm(controller: str) -> None:
    _, met = run_task(Task(controller, "eight", plant="pybullet"))
    assert met["rms_err_mm"] <= 3.0
    assert met["events"]["fallback_stop"] == 0
    if controller == "lms":
        assert met["mode_agreement_samples"] > 0


def test_eight_track_scip_miqp_first_lap_segment() -> None:
    """The exact SCIP MIQP over the first 8 s of the 8-track (a full lap takes ~20 min)."""
    _, met = run_task(Task("miqp", "eight", plant="pybullet", duration_s=8.0, miqp_backend="scip"))
    assert met["rms_err_mm"] <= 3.0


def test_train_lms_pipeline_small() -> None:
    from tacdex.control.pusher_slider.lms import train_lms

    m = train_lms(16, seed=3)
    assert m.heldout_y.size == 4 and 0.0 <= m.heldout_accuracy() <= 1.0
