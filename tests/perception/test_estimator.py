"""The estimator interface: images only, never ground truth; JSON-able results."""

from __future__ import annotations

import json
import math

import numpy as np
from perc_helpers import box_edge_frame

from tacdex.perception.contact import ContactDetector
from tacdex.perception.estimator import Estimator, OpenCVEstimator, estimate_frame
from tacdex.perception.object_state import box_pose_from_contact


def test_frame_ground_truth_is_never_read():
    f = box_edge_frame()
    a = OpenCVEstimator().estimate(f).to_json()
    f.markers_px = np.full_like(f.markers_px, 1e6)  # true markers: must not be used
    f.contact_mask = ~f.contact_mask
    f.contact_line = np.array([1.0, 1.0, 1.0])
    b = OpenCVEstimator().estimate(f).to_json()
    a.pop("latency_ms")
    b.pop("latency_ms")
    assert a == b


def test_estimate_frame_is_plain_json():
    f = box_edge_frame()
    d = estimate_frame(f.rgb, f.rgb_ref, f.mm_per_px)
    text = json.dumps(d)
    assert json.loads(text)["type"] == "line"
    assert isinstance(OpenCVEstimator(), Estimator)
    for key in ("contact", "centroid_px", "area_px", "area_mm2", "type", "line", "ellipse"):
        assert key in d


def test_box_pose_from_the_contact_line():
    for yaw, roll, off in [
        (0.5, math.pi / 4, (0.001, 0.002)),
        (-0.3, math.radians(35), (-0.002, 0.001)),
    ]:
        f = box_edge_frame(yaw=yaw, roll=roll, offset_m=off)
        c = ContactDetector().estimate(f.rgb, f.rgb_ref, f.mm_per_px)
        est = box_pose_from_contact(c, (0.03, 0.02, 0.02), 0.5e-3, roll, f.mm_per_px)
        x_true = f.object_pose_in_sensor
        assert np.linalg.norm(est.X_SO[:3, 3] - x_true[:3, 3]) < 0.3e-3
        assert np.abs(est.X_SO[:3, :3] - x_true[:3, :3]).max() < math.radians(0.5)
        sd = np.sqrt(np.diag(est.covariance))
        assert np.all(sd > 0) and sd[2] < math.radians(1.0)
        assert est.to_json()["along_line_observed"]
