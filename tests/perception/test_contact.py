"""Contact region and geometry: equivariance, no-contact, simulator truth, stress cases."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from perc_helpers import box_edge_frame, box_face_frame, draw_markers, grid_points, sphere_frame

from tacdex.errors import ConfigError
from tacdex.perception.cnn.augment import harden_frames
from tacdex.perception.contact import ContactConfig, ContactDetector
from tacdex.perception.evaluation import iou, line_errors
from tacdex.perception.scenarios import render_case, render_clear, sample_cases
from tacdex.sim import ImageOptions

MM = 0.106


def _line_image(angle: float, offset_px: float, width: float = 6.0) -> np.ndarray:
    """Grey gel with markers and a two-coloured shaded band (a synthetic edge contact)."""
    yy, xx = np.mgrid[0:320, 0:427].astype(np.float32)
    ca, sa = math.cos(angle), math.sin(angle)
    t = (xx - 213) * ca + (yy - 159.5) * sa
    d = -(xx - 213) * sa + (yy - 159.5) * ca - offset_px
    prof = np.exp(-0.5 * (d / width) ** 2) / (1 + np.exp(np.minimum((np.abs(t) - 75) / 2, 50)))
    img = draw_markers(grid_points()).astype(np.float32)
    img[:, :, 0] += 40 * prof * np.tanh(d / 4)
    img[:, :, 2] -= 40 * prof * np.tanh(d / 4)
    img[:, :, 1] += 20 * prof
    return np.clip(img, 0, 255).astype(np.uint8)


REF = draw_markers(grid_points())


@pytest.mark.parametrize("angle", [-1.3, -0.4, 0.0, 0.7, 1.5])
@pytest.mark.parametrize("offset_px", [-30.0, 0.0, 25.0])
def test_equivariance_on_synthetic_lines(angle, offset_px):
    est = ContactDetector().estimate(_line_image(angle, offset_px), REF, MM)
    assert est.type == "line"
    da, do = line_errors(est.line.angle_rad, est.line.offset_m, angle, offset_px * MM * 1e-3)
    assert math.degrees(da) < 0.5
    assert do < 0.1e-3
    assert abs(est.line.length_m - 150 * MM * 1e-3) < 3e-3


def _plain_line_image(angle: float, offset_px: float, w: int) -> tuple[np.ndarray, np.ndarray]:
    """A shaded band on plain grey gel (no markers), ``w`` px wide, and its reference."""
    h = 320
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ca, sa = math.cos(angle), math.sin(angle)
    cx, cy = (w - 1) / 2, (h - 1) / 2
    t = (xx - cx) * ca + (yy - cy) * sa
    d = -(xx - cx) * sa + (yy - cy) * ca - offset_px
    prof = np.exp(-0.5 * (d / 5.0) ** 2) / (1 + np.exp(np.minimum((np.abs(t) - 75) / 2, 50)))
    ref = np.full((h, w, 3), 120.0, np.float32)
    img = ref.copy()
    img[:, :, 0] += 40 * prof * np.tanh(d / 4)
    img[:, :, 2] -= 40 * prof * np.tanh(d / 4)
    img[:, :, 1] += 20 * prof
    return np.rint(img).astype(np.uint8), np.rint(ref).astype(np.uint8)


def test_the_reduced_grid_is_whole_blocks_on_odd_sized_images():
    """Reduced pixel (i, j) is the mean of full-resolution block (s i.., s j..), whatever
    the image size: the geometry maps it back to the block's centre."""
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (321, 427, 3), dtype=np.uint8)
    for s in (2, 3):
        det = ContactDetector(ContactConfig(scale=s))
        small = det._reduce(img).astype(np.float64)
        h, w = 321 // s, 427 // s
        blocks = img[: h * s, : w * s].astype(np.float64).reshape(h, s, w, s, 3).mean(axis=(1, 3))
        assert small.shape == blocks.shape
        assert np.abs(small - blocks).max() <= 0.5 + 1e-9  # rounded to uint8


@pytest.mark.parametrize("angle", [0.7, -1.2])
def test_no_subpixel_bias_on_an_odd_image_width(angle):
    """Oblique lines on a 427 px wide image (GelSlim's width): the offset is unbiased. A
    resize of the whole odd-sized image to half its size (213 columns) drifts by up to a
    full-resolution pixel across it, half a pixel at the centre: 0.32 / 0.47 px of offset
    bias at these angles."""
    errors = []
    for offset_px in (-30.3, -10.0, 0.0, 0.25, 12.5, 25.0):
        img, ref = _plain_line_image(angle, offset_px, 427)
        est = ContactDetector().estimate(img, ref, MM)
        flip = math.cos(est.line.angle_rad - angle) < 0
        got = (-1 if flip else 1) * est.line.offset_m / (MM * 1e-3)
        errors.append(got - offset_px)
    assert abs(np.mean(errors)) < 0.05
    assert np.abs(errors).max() < 0.1


def test_no_contact_gives_none():
    rng = np.random.default_rng(0)
    noisy = lambda: np.clip(REF + rng.normal(0, 3, REF.shape), 0, 255).astype(np.uint8)  # noqa: E731
    est = ContactDetector().estimate(noisy(), noisy(), MM)
    assert not est.contact and est.type == "none" and est.line is None and est.ellipse is None
    assert est.to_json()["centroid_px"] is None


def test_no_contact_under_strong_noise_and_vignetting():
    # The camera's noise is the same in grey levels all over the image, so normalising the
    # difference by the reference brightness amplifies it in the dark corners: the noise
    # floor has to follow it there. Held-out eval sensors with the object held clear of
    # the gel, under the --hard look (noise std 12, vignetting 0.5, JPEG 30, ...).
    adaptive, uniform = ContactDetector(), ContactDetector(ContactConfig(adaptive_floor=False))
    false_uniform = 0
    for i, case in enumerate(sample_cases(3000, 6)):
        clear = render_clear(case, 4)
        assert not any(f.contact_mask.any() for f in clear)  # the simulator's truth
        radius_px = case.sensor.marker_radius_mm / clear[0].mm_per_px
        for f in harden_frames(clear, radius_px, np.random.default_rng([3000, i])):
            assert not adaptive.estimate(f.rgb, f.rgb_ref, f.mm_per_px).contact
            false_uniform += uniform.estimate(f.rgb, f.rgb_ref, f.mm_per_px).contact
    assert false_uniform >= 3  # one floor for the whole image sees contacts in the corners
    with pytest.raises(ConfigError, match="frames"):
        render_clear(case, -1)


def test_clear_frames_are_the_episode_sensor_without_contact():
    case = sample_cases(3001, 1)[0]
    first = render_case(case)[0]
    clear = render_clear(case, 3)
    again = render_clear(case, 3)
    for f, g in zip(clear, again, strict=True):  # deterministic, byte for byte
        assert np.array_equal(f.rgb, g.rgb)
    for f in clear:
        assert np.array_equal(f.rgb_ref, first.rgb_ref)  # the same sensor
        assert not f.contact_mask.any() and f.normal_force_n == 0.0
        assert int(f.slip_state) == 0 and np.all(f.depth_mm == 0)
        # only the camera's noise tells the frame from the reference: two independent
        # N(0, s^2) draws differ by |N(0, 2 s^2)|, whose mean is 2 s / sqrt(pi)
        d = np.abs(f.rgb.astype(np.int16) - f.rgb_ref.astype(np.int16))
        expected = 2 * case.options.noise_std / math.sqrt(math.pi)
        assert abs(d.mean() / expected - 1) < 0.05


def test_simulated_box_edge_matches_truth_and_moves_with_the_object():
    det = ContactDetector()
    results = []
    for yaw, off in [(0.5, (0.001, 0.002)), (0.5 + 0.6, (0.001, 0.002)), (0.5, (-0.003, 0.004))]:
        f = box_edge_frame(yaw=yaw, offset_m=off)
        est = det.estimate(f.rgb, f.rgb_ref, f.mm_per_px)
        assert est.type == "line"
        da, do = line_errors(est.line.angle_rad, est.line.offset_m, *f.contact_line[:2])
        assert math.degrees(da) < 0.5 and do < 0.1e-3
        assert abs(est.line.length_m - f.contact_line[2]) < 2e-3
        assert iou(est.mask, f.contact_mask) > 0.2
        results.append(est)
    # rotating the object by 0.6 rad rotates the estimate by 0.6 rad
    turn = (results[1].line.angle_rad - results[0].line.angle_rad) % math.pi
    assert abs(turn - 0.6) < math.radians(0.5)


def test_point_patch_and_line_are_told_apart():
    det = ContactDetector()
    for frame, kind in [
        (sphere_frame(), "point"),
        (box_face_frame(), "patch"),
        (box_edge_frame(), "line"),
    ]:
        est = det.estimate(frame.rgb, frame.rgb_ref, frame.mm_per_px)
        assert est.type == kind
        cu, cv_ = est.centroid_px
        vv, uu = np.nonzero(frame.contact_mask)
        assert abs(cu - uu.mean()) < 3 and abs(cv_ - vv.mean()) < 3


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    _, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, quality])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1].copy()


@pytest.mark.parametrize(
    "stress",
    ["noisy", "blur", "jpeg", "no_markers"],
)
def test_line_under_image_stress(stress):
    if stress == "noisy":
        f = box_edge_frame(options=ImageOptions(noise_std=6, vignetting=0.4, light_gradient=0.2))
    else:
        f = box_edge_frame(markers=stress != "no_markers")
    img, ref = f.rgb, f.rgb_ref
    if stress == "blur":
        img, ref = (cv2.GaussianBlur(a, (0, 0), 1.5) for a in (img, ref))
    elif stress == "jpeg":
        img, ref = _jpeg(img, 70), _jpeg(ref, 70)
    est = ContactDetector().estimate(img, ref, f.mm_per_px)
    assert est.type == "line"
    da, do = line_errors(est.line.angle_rad, est.line.offset_m, *f.contact_line[:2])
    assert math.degrees(da) < 1.0 and do < 0.2e-3


def test_estimates_degrade_smoothly_with_noise():
    """The scatter of the line estimate over noise draws grows with the noise level, and
    even heavy noise leaves the line found and close: degradation, not collapse."""
    spreads = []
    for sigma in (3.0, 10.0, 25.0):
        angles, offsets = [], []
        for seed in range(5):
            f = box_edge_frame(options=ImageOptions(noise_std=sigma), seed=seed)
            est = ContactDetector().estimate(f.rgb, f.rgb_ref, f.mm_per_px)
            assert est.type == "line"
            da, do = line_errors(est.line.angle_rad, est.line.offset_m, *f.contact_line[:2])
            assert math.degrees(da) < 2.0 and do < 0.4e-3
            angles.append(est.line.angle_rad)
            offsets.append(est.line.offset_m)
        spreads.append(np.std(angles) * 1e3 + np.std(offsets) * 1e5)
    assert spreads == sorted(spreads)


def _full_scale_difference(det: ContactDetector, rgb, ref, marker_mask) -> np.ndarray:
    """The difference image by its definition: normalised convolution at sigma and 3 sigma
    on the reduced grid, both blurs at that grid's full resolution."""
    r = det._reference(ref)
    ref_s, gain, valid_ref = r.reduced, r.gain, r.valid
    valid = det._valid(marker_mask, rgb) * valid_ref
    s = max(det.config.smooth_sigma_px, 0.5)
    fv = (det._reduce(rgb).astype(np.float32) - ref_s.astype(np.float32)) * valid[:, :, None]
    d = cv2.GaussianBlur(fv, (0, 0), s) + 0.05 * cv2.GaussianBlur(fv, (0, 0), 3 * s)
    w = cv2.GaussianBlur(valid, (0, 0), s) + 0.05 * cv2.GaussianBlur(valid, (0, 0), 3 * s)
    d *= (gain / np.maximum(w, 1e-3))[:, :, None]
    return np.abs(d).sum(axis=2)


@pytest.mark.parametrize("yaw", [-0.9, 0.5])
def test_pyramid_coarse_fill_matches_the_full_scale_definition(yaw):
    """The coarse (3 sigma) fill runs on a pyrDown level for speed; the region and the
    line it gives must agree with the full-resolution definition and with the truth."""
    f = box_edge_frame(yaw=yaw, options=ImageOptions.noisy(), seed=3)
    from tacdex.perception.markers import detect_markers_with_mask

    mask = detect_markers_with_mask(f.rgb).mask
    det = ContactDetector()
    fast = det.difference(f.rgb, f.rgb_ref, mask)
    slow = _full_scale_difference(det, f.rgb, f.rgb_ref, mask)
    peak = float(slow.max())
    assert np.max(np.abs(fast - slow)) <= 0.01 * peak
    region_fast, _ = det.region(fast)
    region_slow, _ = det.region(slow)
    assert iou(region_fast > 0, region_slow > 0) >= 0.95
    est = det.estimate(f.rgb, f.rgb_ref, f.mm_per_px, mask)
    da, do = line_errors(est.line.angle_rad, est.line.offset_m, *f.contact_line[:2])
    assert math.degrees(da) <= 1.0 and do <= 0.2e-3


def test_a_speck_of_a_few_cells_is_no_contact_even_where_it_spans_the_min_area():
    # A coarse sensor (the palms' half-resolution GelSlim, 0.212 mm/px): one reduced cell
    # covers 0.18 mm^2, so a noise speck of a handful of cells passes ``min_area_mm2``.
    mm = 0.212
    img = REF.copy()
    cv2.circle(img, (200, 160), 2, (200, 115, 60), -1)
    loose = ContactDetector(ContactConfig(min_cells=1)).estimate(img, REF, mm)
    cells = loose.area_px / ContactConfig().scale ** 2
    assert loose.contact and loose.area_mm2 >= ContactConfig().min_area_mm2
    assert cells < ContactConfig().min_cells
    assert not ContactDetector().estimate(img, REF, mm).contact
    # the same speck on a fine sensor is tiny in mm^2: the area rule rejects it there
    assert not ContactDetector(ContactConfig(min_cells=1)).estimate(img, REF, MM).contact
