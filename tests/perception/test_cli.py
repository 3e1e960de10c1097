"""The perception CLI: estimate (image, sequence), calibrate, eval; flags and JSON fields."""

from __future__ import annotations

import json

import numpy as np
import pytest
from perc_helpers import box_edge_frame, run_cli

from tacdex.errors import TacdexError
from tacdex.perception.evaluation import CLEAR_FRAMES
from tacdex.perception.io import write_image
from tacdex.sim import ImageOptions, ScriptedPress, gelslim3, render_scripted


def test_estimate_image_json(tmp_path, capsys):
    f = box_edge_frame()
    write_image(tmp_path / "img.png", f.rgb)
    write_image(tmp_path / "ref.png", f.rgb_ref)
    code, out = run_cli(
        [
            "estimate",
            str(tmp_path / "img.png"),
            "--reference",
            str(tmp_path / "ref.png"),
            "--mm-per-px",
            "0.106",
            "--json",
        ],
        capsys,
    )
    d = json.loads(out)
    assert code == 0 and d["contact"] is True and d["type"] == "line"
    assert set(d["line"]) == {"angle_deg", "offset_mm", "length_mm"}
    assert set(d["ellipse"]) == {"center_px", "axes_px", "angle_deg"}
    assert abs(d["line"]["angle_deg"] - 28.6479) < 0.5
    assert len(d["centroid_px"]) == 2 and d["area_mm2"] > 0


def test_estimate_sequence_and_calibration(tmp_path, capsys):
    sc = ScriptedPress(
        "sphere",
        (20.0,),
        (0.0, 0.0, 0.0),
        press_m=0.8e-3,
        slide_m=(0.003, 0.0),
        frames=6,
        approach_frames=2,
    )
    frames = render_scripted(sc, gelslim3(), ImageOptions(), seed=0)
    seq = tmp_path / "seq"
    seq.mkdir()
    for i, f in enumerate(frames):
        write_image(seq / f"{i:03d}.png", f.rgb)
    write_image(tmp_path / "ref.png", frames[0].rgb_ref)
    code, out = run_cli(
        [
            "calibrate",
            str(tmp_path / "ref.png"),
            "--pitch-mm",
            "1.6",
            "--json",
            "--out",
            str(tmp_path / "cal.json"),
        ],
        capsys,
    )
    cal = json.loads(out)
    assert code == 0 and cal["markers"] > 500 and len(cal["grid"]) == 2
    assert abs(cal["mm_per_px"] - 0.106) < 0.001 and len(cal["homography"]) == 3
    code, out = run_cli(
        [
            "estimate",
            "--sequence",
            str(seq),
            "--reference",
            str(tmp_path / "ref.png"),
            "--calibration",
            str(tmp_path / "cal.json"),
            "--json",
        ],
        capsys,
    )
    rows = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(rows) == len(frames)
    assert rows[-1]["contact"] and rows[-1]["slip"] in {"stick", "partial", "gross"}
    assert rows[-1]["flow"]["found"] > 500
    # the slip share, from the default (marker-reading) slip network: a share on every
    # contact frame, null without contact
    for r in rows:
        if r["contact"]:
            assert 0.0 <= r["slip_fraction"] <= 1.0
        else:
            assert r["slip_fraction"] is None
    # --slip-network frame: the network over the frame features, which gives no share
    args = ["estimate", "--sequence", str(seq), "--reference", str(tmp_path / "ref.png")]
    code, out = run_cli([*args, "--json", "--slip-network", "frame"], capsys)
    rows = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and len(rows) == len(frames)
    assert all(r["slip_fraction"] is None for r in rows)
    with pytest.raises(TacdexError, match="slip-network"):
        run_cli([*args, "--estimator", "cnn", "--slip-network", "markers"], capsys)


def test_estimate_from_a_live_camera(monkeypatch, capsys):
    # a stand-in for the sensor's camera: three untouched frames, then a press (BGR, as
    # OpenCV delivers), then it stops
    import cv2
    import numpy as np

    f = box_edge_frame()
    images = [f.rgb_ref] * 3 + [f.rgb] * 4

    class Camera:
        def __init__(self, index):
            assert index == 2

        def isOpened(self):
            return True

        def read(self):
            if not images:
                return False, None
            return True, np.ascontiguousarray(images.pop(0)[:, :, ::-1])

        def get(self, prop):
            return 0.0

        def release(self):
            pass

    monkeypatch.setattr(cv2, "VideoCapture", Camera)
    argv = ["estimate", "--camera", "2", "--reference-frames", "3", "--max-frames", "3"]
    code, out = run_cli([*argv, "--json"], capsys)
    rows = [json.loads(line) for line in out.splitlines()]
    assert code == 0 and [r["frame"] for r in rows] == [0, 1, 2]
    assert all(r["contact"] for r in rows) and len(images) == 1  # stopped after three
    with pytest.raises(TacdexError, match="exactly one"):
        run_cli(["estimate", "--camera", "0", "--sequence", "x"], capsys)
    with pytest.raises(TacdexError, match="--reference REF_IMAGE is required"):
        run_cli(["estimate", "--sequence", "x"], capsys)


def test_estimate_bad_input(tmp_path, capsys):
    (tmp_path / "x.png").write_bytes(b"garbage")
    with pytest.raises(TacdexError, match="cannot decode"):
        bad = str(tmp_path / "x.png")
        run_cli(["estimate", bad, "--reference", bad], capsys)
    with pytest.raises(TacdexError, match="exactly one"):
        run_cli(["estimate", "--reference", str(tmp_path / "x.png")], capsys)


def test_eval_json(capsys, tmp_path):
    code, out = run_cli(
        [
            "eval",
            "--seed",
            "5",
            "--n",
            "2",
            "--frames",
            "8",
            "--json",
            "--report",
            str(tmp_path / "r.png"),
        ],
        capsys,
    )
    d = json.loads(out)
    assert code == 0
    for key in (
        "line_angle_err_deg",
        "line_offset_err_mm",
        "contact_iou",
        "slip_accuracy",
        "slip_f1_partial",
        "slip_lead_ms",
        "latency_ms",
    ):
        assert key in d
    assert set(d["line_angle_err_deg"]) == {"median", "p95"}
    lead = d["slip_lead_ms"]
    assert "fraction_detected_before_gross" in lead
    assert 0 <= lead["events_with_partial_phase"] <= lead["events"]
    assert "fraction_detected_before_gross_with_partial_phase" in lead
    assert set(d["latency_ms"]) == {"markers", "contact", "slip"}
    # the contact type: every rendered frame counted once, truth by rows
    types = d["contact_type_confusion"]
    assert types["labels"] == ["none", "point", "line", "patch"]
    counts = np.array(types["rows_truth_cols_estimate"])
    assert counts.sum() == d["frames"]
    in_contact = counts[1:]
    assert d["contact_type_accuracy"] == pytest.approx(
        np.trace(in_contact[:, 1:]) / in_contact.sum()
    )
    # each episode's sensor with the object held clear of the gel: no contact to report
    assert d["no_contact"] == {"frames": 2 * CLEAR_FRAMES, "false_contact_rate": 0.0}
    assert (tmp_path / "r.png").stat().st_size > 1000
    assert d["slip_network"] == "markers"  # the default
    # the same set with the slip network over the frame features only: same frames and lines
    code, out = run_cli(
        ["eval", "--seed", "5", "--n", "2", "--frames", "8", "--json", "--slip-network", "frame"],
        capsys,
    )
    m = json.loads(out)
    assert code == 0 and m["slip_network"] == "frame" and m["frames"] == d["frames"]
    assert m["line_angle_err_deg"] == d["line_angle_err_deg"]
    with pytest.raises(TacdexError, match="slip-network"):
        run_cli(["eval", "--estimator", "cnn", "--slip-network", "markers"], capsys)


def test_an_error_is_one_line_naming_the_problem(tmp_path):
    # a fresh interpreter, as a user runs it: pybullet's import banner must not precede the
    # message (nor reach stdout, where JSON goes)
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "tacdex.cli", "estimate", str(tmp_path / "a.png")]
    cmd += ["--reference", str(tmp_path / "missing.png"), "--json"]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert run.returncode == 2
    assert run.stdout == ""
    assert run.stderr.splitlines() == [
        f"tacdex estimate: error: image file not found: {tmp_path / 'missing.png'}"
    ]
