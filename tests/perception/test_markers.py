"""Marker detection (sub-pixel) and tracking against the reference grid."""

from __future__ import annotations

import numpy as np
from perc_helpers import PITCH_PX, draw_markers, grid_points
from scipy.spatial import cKDTree

from tacdex.perception.markers import MarkerTracker, detect_markers, grid_pitch_px


def _errors(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d, _ = cKDTree(found).query(truth)
    return d


def test_subpixel_centroids_on_a_clean_grid():
    truth = grid_points((0.37, 0.71))
    found = detect_markers(draw_markers(truth))
    assert len(found) == len(truth)
    err = _errors(found, truth)
    assert np.median(err) < 0.08 and err.max() < 0.2
    assert abs(grid_pitch_px(found) - PITCH_PX) < 0.05


def test_detection_degrades_gracefully_with_noise():
    truth = grid_points((0.2, 0.4))
    clean = draw_markers(truth).astype(np.float64)
    rng = np.random.default_rng(3)
    medians = []
    for sigma in (0.0, 4.0, 8.0, 12.0):
        noisy = np.clip(clean + rng.normal(0, sigma, clean.shape), 0, 255).astype(np.uint8)
        found = detect_markers(noisy)
        assert len(found) >= 0.97 * len(truth)  # no collapse
        medians.append(float(np.median(_errors(found, truth))))
    assert medians == sorted(medians)  # monotone degradation
    assert medians[-1] < 0.5


def test_uneven_light_and_vignetting():
    truth = grid_points()
    img = draw_markers(truth).astype(np.float64)
    yy, xx = np.mgrid[0:320, 0:427]
    r2 = ((xx - 213) / 213) ** 2 + ((yy - 160) / 160) ** 2
    light = (1 - 0.2 * r2) * (1 + 0.25 * (xx - 213) / 213)
    found = detect_markers(np.clip(img * light[:, :, None], 0, 255).astype(np.uint8))
    assert len(found) >= 0.98 * len(truth)
    assert np.median(_errors(found, truth)) < 0.1


def test_no_markers_on_a_plain_gel():
    assert len(detect_markers(np.full((320, 427, 3), 118, np.uint8))) == 0


def test_tracking_recovers_shifts_of_several_pitches():
    ref = grid_points()
    tracker = MarkerTracker(detect_markers(draw_markers(ref)))
    rng = np.random.default_rng(1)
    centre = np.array([213.0, 160.0])
    r = np.linalg.norm(ref - centre, axis=1)
    bump = np.exp(-((r / 70.0) ** 2))
    for k in range(1, 31):  # the centre ends 3.5 pitches (53 px) away
        shift = np.array([1.5, -0.9]) * k * bump[:, None]
        cur = ref + shift
        keep = rng.random(len(cur)) > 0.05  # 5 % lost per frame
        res = tracker.track(cur[keep])
    ti = cKDTree(ref).query(tracker.ref_px)[1]  # tracker row -> drawn marker
    err = np.linalg.norm(res.markers_px - cur[ti], axis=1)
    assert np.linalg.norm(shift, axis=1).max() > 3 * PITCH_PX
    assert np.median(err[res.found]) < 0.01
    assert err[res.found].max() < 0.05
    # lost markers are inferred from their neighbours and flagged as such
    assert res.inferred.sum() > 0
    assert np.median(err[res.inferred]) < 0.25 * PITCH_PX


def test_merged_markers_are_not_both_claimed():
    ref = grid_points()
    tracker = MarkerTracker(ref)
    det = ref.copy()
    det = np.delete(det, [100, 101], axis=0)
    det = np.vstack([det, (ref[100] + ref[101]) / 2])  # two markers merged into one blob
    res = tracker.track(det)
    assert not (res.found[100] and res.found[101])
    assert res.found.sum() >= len(ref) - 3
