"""Calibration recovers a known perspective warp of a simulated no-contact frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tacdex.errors import EstimationError, InputError
from tacdex.perception.calibration import Calibration, calibrate
from tacdex.sim import GelSlimModel, ImageOptions, gelslim3


@pytest.fixture(scope="module")
def sim_ref():
    model = GelSlimModel(gelslim3(), ImageOptions(noise_std=2.0, vignetting=0.2), seed=0)
    return model.rgb_ref, model.markers_ref_px, gelslim3()


def test_unwarped_frame(sim_ref):
    ref, markers, cfg = sim_ref
    cal = calibrate(ref, cfg.marker_pitch_mm)
    assert cal.markers == len(markers)
    assert abs(cal.mm_per_px - cfg.mm_per_px) / cfg.mm_per_px < 0.002
    assert cal.rms_residual_px < 0.1
    mapped = cal.rectify_points(markers)
    assert np.max(np.abs(mapped - markers)) < 0.5  # already rectified: near identity


def test_recovers_a_perspective_warp(sim_ref, tmp_path):
    ref, markers, cfg = sim_ref
    h, w = ref.shape[:2]
    src = np.float32([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]])
    dst = np.float32([[30, 12], [w - 31, 4], [w - 1, h - 1], [0, h - 1]])  # a trapezoid
    warp = cv2.getPerspectiveTransform(src, dst)
    raw = cv2.warpPerspective(
        ref, warp, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    raw_markers = cv2.perspectiveTransform(markers.reshape(-1, 1, 2).astype(np.float64), warp)
    raw_markers = raw_markers.reshape(-1, 2)
    inside = np.all((raw_markers > 4) & (raw_markers < [w - 5, h - 5]), axis=1)
    cal = calibrate(raw, cfg.marker_pitch_mm)
    assert cal.markers >= 0.95 * inside.sum()
    assert cal.rms_residual_px < 0.15
    # rectified raw markers form the metric grid: a similarity of the true positions at
    # the calibrated scale (the composite map is warp^-1 up to scale and shift)
    rect = cal.rectify_points(raw_markers[inside])
    truth = markers[inside].astype(np.float64)
    scale = cfg.mm_per_px / cal.mm_per_px
    fitted = (truth - truth.mean(0)) * scale + rect.mean(0)
    assert np.sqrt(np.mean(np.sum((rect - fitted) ** 2, axis=1))) < 0.2
    cal.save(tmp_path / "cal.json")
    back = Calibration.load(tmp_path / "cal.json")
    assert np.allclose(back.homography, cal.homography) and back.grid == cal.grid
    assert back.rectify(raw).shape == raw.shape


def test_errors(tmp_path, sim_ref):
    with pytest.raises(EstimationError, match="markers"):
        calibrate(np.full((320, 427, 3), 120, np.uint8), 1.6)
    with pytest.raises(ValueError, match="pitch_mm"):
        calibrate(sim_ref[0], -1.0)
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(InputError, match="cannot read calibration"):
        Calibration.load(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"a": 1}')  # JSON, but not a calibration
    with pytest.raises(InputError, match="no 'homography' field"):
        Calibration.load(tmp_path / "other.json")
