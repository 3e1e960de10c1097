"""``tacdex demo``: the live dual-palm loop on the default reorientation task, recorded."""

from __future__ import annotations

import json

import pytest

from tacdex.cli import main


def _columns(path) -> dict[str, set[str]]:
    """Entity path -> component columns logged there (all chunks of an .rrd)."""
    from rerun.chunk import RrdReader

    out: dict[str, set[str]] = {}
    for line in RrdReader(str(path)).stream().collect().summary().splitlines():
        parts = line.split(maxsplit=1)
        if len(parts) == 2 and "cols=[" in parts[1]:
            cols = parts[1].split("cols=[", 1)[1].rstrip("]")
            names = {c.strip(" '") for c in cols.split(",")}
            out.setdefault(parts[0], set()).update(names)
    return out


def test_demo_default_is_the_live_reorientation_loop(tmp_path, capsys):
    # a short preview of the default task: the first 170 sensor frames (the probing touch,
    # then the grasp's approach, touch and press)
    assert main(["demo", "--out", str(tmp_path), "--frames", "170"]) == 0
    summary = json.loads(capsys.readouterr().out)
    rrd = tmp_path / "demo.rrd"
    assert summary["rrd"] == str(rrd) and rrd.stat().st_size > 0
    assert summary["task"]["feedback"] == "tactile"
    assert summary["task"]["start"].endswith("-z") and summary["task"]["goal"].endswith("+x")
    # the planner's chain moves the box to another face: its steps are primitives
    assert summary["plan"]["primitives"] and summary["primitives"]
    assert set(summary["primitives"]) <= {"push", "pull", "pivot", "grasp"}
    assert summary["sensor_frames"] == 170 and summary["complete"] is False
    assert summary["success"] is False  # a preview never counts as reaching the goal
    cols = _columns(rrd)
    # 3D scene: table, true and estimated box, both palms
    for path in ("/world/table", "/world/box/shape", "/world/box_est/shape"):
        assert any(c.startswith("Boxes3D") for c in cols[path]), path
    for path in ("/world/box", "/world/box_est", "/world/palm0", "/world/palm1"):
        assert any(c.startswith("Transform3D") for c in cols[path]), path
    for j in (0, 1):
        # both tactile images with marker flow, estimated vs true contact lines, signals
        assert any(c.startswith("Image") for c in cols[f"/palm{j}/rgb"])
        assert any(c.startswith("Arrows2D") for c in cols[f"/palm{j}/rgb/markers"])
        assert any(c.startswith("LineStrips2D") for c in cols[f"/palm{j}/rgb/est_line"])
        assert any(c.startswith("LineStrips2D") for c in cols[f"/palm{j}/rgb/true_edge"])
        for sig in ("press_mm", "est_force_n", "est_slip"):
            assert any(c.startswith("Scalars") for c in cols[f"/signals/palm{j}/{sig}"])
    assert any(c.startswith("Scalars") for c in cols["/signals/status"])
    from rerun.chunk import RrdReader

    kinds = [e.kind for e in RrdReader(str(rrd)).blueprints()]
    assert kinds == ["blueprint"]


@pytest.mark.slow
def test_demo_full_chain_reaches_the_goal(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["complete"] is True
    assert summary["success"] is True
    assert summary["pos_err_mm"] <= 3.0 and summary["rot_err_deg"] <= 2.0
    assert summary["wall_s"] < 60.0


def test_demo_rejects_a_bad_frame_count(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "0"]) == 2
    assert "frames" in capsys.readouterr().err


def test_demo_viewer_without_a_display_says_how_to_open_the_file(tmp_path, capsys, monkeypatch):
    import subprocess
    import sys

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    spawned = []
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **k: spawned.append(a))
    assert main(["demo", "--out", str(tmp_path), "--frames", "3", "--viewer"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["sensor_frames"] == 3
    assert "no display" in captured.err and str(tmp_path / "demo.rrd") in captured.err
    assert spawned == []  # nothing is spawned where no viewer can open
