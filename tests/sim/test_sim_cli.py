"""The ``tacdex sim render`` and ``tacdex demo`` commands, end to end."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tacdex.cli import main
from tacdex.sim import PER_FRAME_KEYS, STATIC_KEYS
from tacdex.viz.rerun_log import recording_rows


def test_sim_render_npz_and_rrd(tmp_path, capsys):
    out, rrd = tmp_path / "edge.npz", tmp_path / "edge.rrd"
    code = main(
        [
            "sim",
            "render",
            "--object",
            "box",
            "--size-mm",
            "30,20,20",
            "--rpy-deg",
            "45,0,30",
            "--offset-mm",
            "1,-2",
            "--press-mm",
            "0.5",
            "--slide-mm",
            "1,0",
            "--twist-deg",
            "3",
            "--friction",
            "0.6",
            "--frames",
            "8",
            "--noise",
            "--seed",
            "5",
            "--out",
            str(out),
            "--rrd",
            str(rrd),
        ]
    )
    assert code == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["npz"] == str(out) and printed["frames"] == 8
    with np.load(out, allow_pickle=False) as d:
        assert set(d.files) == set(PER_FRAME_KEYS) | set(STATIC_KEYS)
        assert d["rgb"].shape == (8, 320, 427, 3) and d["rgb"].dtype == np.uint8
        assert d["depth_mm"].shape == (8, 320, 427) and d["depth_mm"].dtype == np.float32
        assert d["rgb_ref"].shape == (320, 427, 3)
        assert d["markers_px"].shape[1:] == d["markers_ref_px"].shape
        assert float(d["mm_per_px"]) == pytest.approx(0.106)
        # The first frame's true line is the commanded edge: 30 deg through the offset.
        angle, offset_m, _ = d["contact_line"][0]
        assert math.degrees(angle) == pytest.approx(30.0, abs=1e-6)
        n = np.array([-math.sin(angle), math.cos(angle)])
        assert offset_m == pytest.approx(n @ np.array([1e-3, -2e-3]), abs=1e-7)
    rows = recording_rows(rrd)
    for entity in (
        "/sensor/rgb",
        "/sensor/rgb/markers",
        "/sensor/depth",
        "/sensor/masks",
        "/sensor/rgb/true_line",
    ):
        assert rows.get(entity, 0) == 8, entity
    assert not list(tmp_path.glob(".*tmp*"))


def test_sim_render_gelsight_mini(tmp_path, capsys):
    out = tmp_path / "mini.npz"
    assert (
        main(
            [
                "sim",
                "render",
                "--object",
                "sphere",
                "--size-mm",
                "8",
                "--press-mm",
                "0.3",
                "--sensor",
                "gelsight_mini",
                "--frames",
                "2",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    with np.load(out) as d:
        assert d["rgb"].shape == (2, 240, 320, 3) and d["markers_ref_px"].shape == (63, 2)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--object", "box", "--size-mm", "10,10", "--press-mm", "0.5"], "size_mm"),
        (["--object", "sphere", "--size-mm", "-5", "--press-mm", "0.5"], "size_mm"),
        (["--object", "sphere", "--size-mm", "10", "--press-mm", "4"], "gel thickness"),
        (["--object", "sphere", "--size-mm", "10", "--press-mm", "nan"], "press_m"),
    ],
)
def test_sim_render_bad_input(tmp_path, capsys, argv, message):
    out = tmp_path / "x.npz"
    assert main(["sim", "render", *argv, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_sim_render_refuses_unknown_object(tmp_path):
    with pytest.raises(SystemExit):
        main(
            [
                "sim",
                "render",
                "--object",
                "cone",
                "--size-mm",
                "5",
                "--press-mm",
                "1",
                "--out",
                str(tmp_path / "x.npz"),
            ]
        )


def test_demo_writes_recording_and_sheet(tmp_path, capsys):
    assert main(["demo", "--scene", "press", "--out", str(tmp_path), "--frames", "10"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (tmp_path / "demo.rrd").stat().st_size > 0
    assert (tmp_path / "demo_contact_sheet.png").read_bytes()[:4] == b"\x89PNG"
    assert summary["frames"] == 25
    rows = recording_rows(tmp_path / "demo.rrd")
    assert rows["/sensor/rgb"] == 25 and rows["/sensor/rgb/est_line"] == 25
    # The estimators saw only images, yet the edge they found is the true one.
    assert summary["estimates"]["line_angle_err_deg_median"] < 0.5
    assert summary["estimates"]["line_offset_err_mm_median"] < 0.15


def test_sim_render_png_dir_feeds_tacdex_estimate(tmp_path, capsys):
    out, png = tmp_path / "edge.npz", tmp_path / "edge_png"
    args = ["sim", "render", "--object", "box", "--size-mm", "30,20,20", "--press-mm", "0.5"]
    args += ["--slide-mm", "2,0", "--frames", "6", "--out", str(out), "--png-dir", str(png)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["reference_png"] == str(png / "reference.png")
    assert printed["mm_per_px"] == pytest.approx(0.106)
    from tacdex.perception.io import read_image

    with np.load(out, allow_pickle=False) as d:
        names = sorted(p.name for p in (png / "frames").iterdir())
        assert names == [f"{i:06d}.png" for i in range(6)]
        # PNG is lossless: the files hold the simulator's images exactly
        np.testing.assert_array_equal(read_image(png / "reference.png"), d["rgb_ref"])
        for i, name in enumerate(names):
            np.testing.assert_array_equal(read_image(png / "frames" / name), d["rgb"][i])
    # ... and tacdex estimate reads them as a real sensor's: one JSON line per frame
    ref = str(png / "reference.png")
    assert main(["estimate", "--sequence", str(png / "frames"), "--reference", ref, "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["frame"] for x in lines] == list(range(6))
    with np.load(out, allow_pickle=False) as d:
        edge = np.all(np.isfinite(d["contact_line"]), axis=1)  # the box edge is pressed in
    assert edge[-1] and lines[-1]["contact"] and lines[-1]["type"] == "line"
    # a folder that already holds files is refused before anything is rendered
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("mine")
    args[-1] = str(tmp_path / "busy")
    args[args.index("--out") + 1] = str(tmp_path / "other.npz")
    assert main(args) != 0
    assert "--png-dir" in capsys.readouterr().err
    assert not (tmp_path / "other.npz").exists()
    assert (tmp_path / "busy" / "keep.txt").read_text() == "mine"


def test_a_reference_kept_among_the_frames_is_not_a_frame(tmp_path, capsys):
    from tacdex.datasets.process import process_images
    from tacdex.perception.io import read_image, write_image

    out, png = tmp_path / "edge.npz", tmp_path / "edge_png"
    args = ["sim", "render", "--object", "box", "--size-mm", "30,20,20", "--press-mm", "0.5"]
    assert main([*args, "--frames", "4", "--out", str(out), "--png-dir", str(png)]) == 0
    capsys.readouterr()
    frames = png / "frames"
    # the reference copied in beside the frames, sorting first ("000000.png" > "0.png")
    ref = frames / "0.png"
    write_image(ref, read_image(png / "reference.png"))
    cmd = ["estimate", "--sequence", str(frames), "--reference", str(ref), "--json"]
    assert main(cmd) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert len(lines) == 4
    with np.load(out, allow_pickle=False) as d:
        edge = np.all(np.isfinite(d["contact_line"]), axis=1)
    # frame 0 of the estimates is the sequence's first frame, not the untouched reference
    assert edge[0] and lines[0]["contact"]
    summary = process_images(frames, ref, tmp_path / "r.h5", mm_per_px=0.106)
    assert summary["frames"] == 4
