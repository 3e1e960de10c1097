"""``--estimator opencv|cnn`` and ``--hard`` on ``tacdex estimate`` and ``tacdex eval``."""

from __future__ import annotations

import json
import math

import cv2
import pytest

from tacdex.cli import main
from tacdex.sim import ScriptedPress, render_scripted


@pytest.fixture(scope="module")
def edge_pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    f = render_scripted(ScriptedPress(rpy_rad=(math.pi / 4, 0.0, math.radians(25.0)), frames=1))[0]
    cv2.imwrite(str(d / "img.png"), f.rgb[..., ::-1])
    cv2.imwrite(str(d / "ref.png"), f.rgb_ref[..., ::-1])
    return d / "img.png", d / "ref.png"


@pytest.mark.parametrize("family", ["opencv", "cnn"])
def test_estimate_with_either_family_finds_the_edge(edge_pair, capsys, family):
    img, ref = edge_pair
    assert (
        main(["estimate", str(img), "--reference", str(ref), "--estimator", family, "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["contact"] is True
    assert out["line"]["angle_deg"] == pytest.approx(25.0, abs=1.0)


def test_eval_hard_cnn_reports_the_same_fields(capsys):
    assert (
        main(
            [
                "eval",
                "--seed",
                "5",
                "--n",
                "1",
                "--frames",
                "4",
                "--estimator",
                "cnn",
                "--hard",
                "--json",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["estimator"] == "cnn" and out["hard"] is True
    for key in (
        "line_angle_err_deg",
        "line_offset_err_mm",
        "contact_iou",
        "slip_accuracy",
        "slip_f1_partial",
        "slip_lead_ms",
        "latency_ms",
    ):
        assert key in out
    assert 0.0 <= out["slip_accuracy"] <= 1.0


def _in_fresh_interpreter(code: str) -> str:
    """What ``code`` prints when run by a new Python process (stripped)."""
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return run.stdout.strip()


def test_the_opencv_family_does_not_import_torch():
    """``tacdex estimate`` and every ``dataset process`` worker of the OpenCV family start
    without torch (its import costs more than the OpenCV estimator's own start-up)."""
    code = (
        "import contextlib, io, sys\n"
        "from tacdex.cli import main\n"
        "from tacdex.datasets.estimators import EstimatorFamily\n"
        "from tacdex.perception import load_estimator\n"
        "EstimatorFamily('opencv')(); load_estimator('opencv', 'frame')\n"
        "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "    main(['estimate', '--help'])  # the CLI's parsers, every subcommand's\n"
        "print('torch' in sys.modules)\n"
    )
    assert _in_fresh_interpreter(code) == "False"


def test_choosing_a_family_loads_no_estimator():
    """The process that hands an estimator choice on to ``dataset process`` workers checks
    it without loading any estimator (OpenCV, numba's compiled loops, torch): importing
    them there cost about 1.5 s of every call (twenty-first session)."""
    code = (
        "import sys\n"
        "import tacdex.datasets.process\n"
        "from tacdex.datasets.estimators import EstimatorFamily\n"
        "from tacdex.perception.families import check_slip_network\n"
        "for family in ('opencv', 'cnn'):\n"
        "    f = EstimatorFamily(family, slip_network='frame')\n"
        "    f.slip_network_used\n"
        "check_slip_network('opencv', 'markers', '--slip-network')\n"
        "print(sorted(m for m in ('cv2', 'numba', 'torch', 'onnxruntime') if m in sys.modules))\n"
    )
    assert _in_fresh_interpreter(code) == "[]"
    from tacdex.errors import ConfigError
    from tacdex.perception.families import check_slip_network

    with pytest.raises(ConfigError, match="only with --estimator opencv"):
        check_slip_network("cnn", "markers", "--slip-network")
    with pytest.raises(ConfigError, match="one of"):
        check_slip_network("opencv", "gru", "--slip-network")


def test_eval_runs_an_estimator_given_as_an_instance():
    """``evaluate(estimator=...)`` takes an estimator (other checkpoints, other settings) and
    scores it as the family of that name is scored."""
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.evaluation import evaluate
    from tacdex.perception.slip import SlipConfig

    kw = dict(seed=5, n=1, frames=6)
    by_name = evaluate(**kw, estimator="opencv", slip_network="frame")
    given = evaluate(**kw, estimator=OpenCVEstimator(slip=SlipConfig(network="frame")))
    assert given["estimator"] == "opencv" and given["slip_network"] == "frame"
    for key in ("line_angle_err_deg", "line_offset_err_mm", "slip_accuracy", "slip_confusion"):
        assert given[key] == by_name[key], key
