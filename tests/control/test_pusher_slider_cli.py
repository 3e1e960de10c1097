"""``tacdex push``: flags, JSON fields, CSV references, rerun and PNG outputs, errors."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from tacdex.control.pusher_slider import cli as push_cli
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.trajectories import make_reference, write_reference_csv
from tacdex.errors import TacdexError

FIELDS = (
    "rms_err_mm",
    "max_err_mm",
    "final_err_mm",
    "solve_ms_median",
    "solve_ms_p95",
    "mode_counts",
)


def run_cli(argv: list[str]) -> int:
    """Our own parser with only the push command (independent of other subsystems)."""
    parser = argparse.ArgumentParser(prog="tacdex")
    sub = parser.add_subparsers(dest="command")
    push_cli.register(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except TacdexError as exc:
        print(f"error: {exc}")
        return 2


def test_push_is_registered_in_the_main_cli() -> None:
    from tacdex.cli import COMMAND_MODULES

    assert "tacdex.control.pusher_slider.cli" in COMMAND_MODULES


def test_track_json_on_model_plant(capsys, tmp_path) -> None:
    rrd = tmp_path / "run.rrd"
    png = tmp_path / "run.png"
    rc = run_cli(
        [
            "push",
            "track",
            "--controller",
            "fom",
            "--trajectory",
            "line",
            "--plant",
            "model",
            "--speed",
            "0.05",
            "--duration",
            "0.6",
            "--horizon",
            "10",
            "--dt",
            "0.03",
            "--json",
            "--rrd",
            str(rrd),
            "--plot",
            str(png),
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in FIELDS:
        assert k in out
    assert set(out["mode_counts"]) >= {"stick", "up", "down"}
    assert out["steps"] == 20
    assert rrd.stat().st_size > 1000 and png.stat().st_size > 1000
    assert not list(tmp_path.glob(".*tmp*"))  # temp files renamed away
    from rerun.chunk import RrdReader

    chunks = RrdReader(str(rrd)).stream().collect()
    assert chunks is not None


def test_track_reference_csv_and_task_flags(capsys, tmp_path) -> None:
    m = PusherSliderModel()
    ref = make_reference("circle", m, duration_s=0.9, horizon=8)
    csv = tmp_path / "ref.csv"
    write_reference_csv(csv, ref)
    rc = run_cli(
        [
            "push",
            "track",
            "--controller",
            "fom",
            "--reference",
            str(csv),
            "--plant",
            "model",
            "--slider-mm",
            "90,90",
            "--mass-kg",
            "1.05",
            "--mu-pusher",
            "0.3",
            "--mu-ground",
            "0.35",
            "--dt",
            "0.03",
            "--horizon",
            "8",
            "--x0",
            "0,0.002,2,0",
            "--json",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["trajectory"] == "csv"
    assert 0 < out["max_err_mm"] < 5.0  # starts 2 mm off and converges
    assert np.isfinite(out["rms_err_mm"])


@pytest.mark.parametrize(
    ("flag", "value", "named"),
    [
        ("--mass-kg", "-1", "mass_kg"),
        ("--horizon", "0", "horizon"),
        ("--mu-pusher", "0", "mu_pusher"),
        ("--x0", "1,2,3", "--x0"),
    ],
)
def test_bad_parameters_are_reported(capsys, flag: str, value: str, named: str) -> None:
    track = ["push", "track", "--controller", "fom", "--trajectory", "line", "--plant", "model"]
    rc = run_cli([*track, flag, value, "--json"])
    assert rc == 2
    assert named in capsys.readouterr().out


def test_unknown_trajectory_is_refused() -> None:
    with pytest.raises(SystemExit):
        run_cli(["push", "track", "--controller", "fom", "--trajectory", "zigzag"])


def test_bad_reference_file(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,x_m,y_m,theta_rad\n0,0,0,0\n0,1,0,0\n")
    rc = run_cli(
        [
            "push",
            "track",
            "--controller",
            "fom",
            "--reference",
            str(bad),
            "--plant",
            "model",
            "--json",
        ]
    )
    assert rc == 2
    assert "increasing" in capsys.readouterr().out
