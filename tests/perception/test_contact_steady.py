"""The contact's noise figure and its second, coarser region for the slip state on noisy
images (``ContactEstimate.noise``, ``ContactEstimate.steady``)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from perc_helpers import box_edge_frame

from tacdex.errors import ConfigError
from tacdex.perception.cnn.augment import hard_augment
from tacdex.perception.contact import ContactConfig, ContactDetector
from tacdex.perception.markers import MarkerTracker, detect_markers_with_mask
from tacdex.perception.slip import SlipDetector
from tacdex.sim import GelSlimModel, ImageOptions, Sphere, gelslim3
from tacdex.sim.transforms import pose

H, W = 320, 427


def _noisy_pair(sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat grey gel and its reference, each with its own Gaussian noise of ``sigma``
    grey levels (the same standard-normal draws for every ``sigma``)."""
    rng = np.random.default_rng(0)
    z = rng.standard_normal((2, H, W, 3))
    img, ref = (np.clip(np.rint(128 + sigma * zi), 0, 255).astype(np.uint8) for zi in z)
    return img, ref


def test_the_noise_figure_scales_with_the_images_noise():
    # no contact, no markers: the difference is the noise alone, so its robust standard
    # deviation is proportional to the camera's (up to the rounding to grey levels)
    noise = {}
    for sigma in (2.0, 4.0, 8.0):
        img, ref = _noisy_pair(sigma)
        est = ContactDetector().estimate(img, ref, 0.106, np.zeros((H, W), np.uint8))
        assert not est.contact
        noise[sigma] = est.noise
    assert noise[4.0] / noise[2.0] == pytest.approx(2.0, rel=0.05)
    assert noise[8.0] / noise[4.0] == pytest.approx(2.0, rel=0.05)


def test_a_noisy_image_gets_a_coarser_region_and_a_clean_one_none():
    cfg = ContactConfig()
    f = box_edge_frame(options=ImageOptions.noisy(), seed=2)  # the --noise preset
    clean = ContactDetector().estimate(f.rgb, f.rgb_ref, f.mm_per_px)
    assert clean.noise < cfg.noise_levels[0] and clean.steady is None
    look = hard_augment(np.random.default_rng(1))  # tacdex eval --hard's look
    img, ref = look.apply(f.rgb), look.apply(f.rgb_ref)
    det = ContactDetector()
    noisy = det.estimate(img, ref, f.mm_per_px)
    assert noisy.noise > cfg.noise_levels[1]
    assert noisy.steady is not None and noisy.steady.steady is None
    assert noisy.steady.scale == 2 * cfg.scale and noisy.steady.contact
    # the contact's own geometry is the one a detector without the second region gives
    alone = ContactDetector(ContactConfig(slip_smooth_sigma_px=None)).estimate(
        img, ref, f.mm_per_px
    )
    assert noisy.line.angle_rad == alone.line.angle_rad
    assert noisy.line.offset_m == alone.line.offset_m
    assert np.array_equal(noisy.mask_small, alone.mask_small)
    assert np.array_equal(det.core, noisy.core_small)  # "of the last call": the contact's


@pytest.mark.parametrize(
    ("radius_m", "press_m", "at_m"),
    [
        (0.006, 0.4e-3, (0.0, 0.0)),
        (0.008, 0.6e-3, (0.002, -0.001)),
        (0.005, 0.5e-3, (-0.003, 0.002)),
    ],
)
def test_the_coarser_region_is_centred_on_the_contact(radius_m, press_m, at_m):
    # a sphere's round imprint: the coarser grid's cells map back to full-resolution
    # pixels without drift (a wrong cell centre would shift the centroid by 1 px). At a
    # modest smoothing: the default's wide one spreads the region over the lopsided
    # shading around the imprint, about 1 px off its centre
    model = GelSlimModel(gelslim3(), ImageOptions(noise_std=2.0), seed=0)
    f = model.render(Sphere(radius_m), pose(None, (*at_m, radius_m - press_m)), 0.5)
    always = ContactConfig(slip_smooth_sigma_px=2.0, noise_levels=(0.0, 1e-9))  # any noise
    est = ContactDetector(always).estimate(f.rgb, f.rgb_ref, f.mm_per_px)
    ys, xs = np.nonzero(f.contact_mask)
    assert est.steady is not None and est.steady.type == "point"
    assert math.dist(est.steady.centroid_px, (xs.mean(), ys.mean())) < 0.75


@pytest.mark.parametrize("yaw", [0.5, -0.9])
def test_the_coarser_region_takes_in_more_markers_and_changes_less_with_the_noise(yaw):
    # the same pressed edge under ten draws of --hard's noise: the true markers inside
    # each region, and how many of them change from draw to draw
    f = box_edge_frame(yaw=yaw, press_m=0.5e-3, seed=1)
    look = hard_augment(np.random.default_rng(5))
    ref = look.apply(f.rgb_ref)
    det = ContactDetector()
    fine, coarse = [], []
    for _ in range(10):
        img = look.apply(f.rgb)
        est = det.estimate(img, ref, f.mm_per_px, detect_markers_with_mask(img).mask)
        fine.append(est.mask_at(f.markers_px))
        coarse.append(est.steady.mask_at(f.markers_px))

    def share_changing(sets):
        changes = np.mean([np.sum(a ^ b) for a, b in itertools.combinations(sets, 2)])
        return changes / np.mean([s.sum() for s in sets]), np.mean([s.sum() for s in sets])

    (fine_change, fine_n), (coarse_change, coarse_n) = share_changing(fine), share_changing(coarse)
    assert coarse_n > fine_n and coarse_change < fine_change


def test_the_slip_state_reads_the_coarser_region():
    f = box_edge_frame(seed=3)
    look = hard_augment(np.random.default_rng(2))
    img, ref = look.apply(f.rgb), look.apply(f.rgb_ref)
    est = ContactDetector().estimate(img, ref, f.mm_per_px)
    tracker = MarkerTracker(detect_markers_with_mask(ref).centroids_px)
    track = tracker.track(detect_markers_with_mask(img).centroids_px)
    via = SlipDetector().update(est, track)
    direct = SlipDetector().update(est.steady, track)
    assert via.n_contact_markers == direct.n_contact_markers
    assert via.n_contact_markers == int(est.steady.mask_at(track.markers_px).sum())
    assert via.n_contact_markers != int(est.mask_at(track.markers_px).sum())


def test_the_second_smoothing_follows_the_noise_between_the_levels():
    cfg = ContactConfig(smooth_sigma_px=1.0, slip_smooth_sigma_px=3.0, noise_levels=(6.0, 10.0))
    det = ContactDetector(cfg)
    assert det.slip_smoothing_px(5.0) is None and det.slip_smoothing_px(6.0) is None
    assert det.slip_smoothing_px(8.0) == pytest.approx(2.0)  # half way: 1 + 0.5 (3 - 1)
    assert det.slip_smoothing_px(10.0) == det.slip_smoothing_px(40.0) == pytest.approx(3.0)
    assert det.slip_smoothing_px(math.nan) is None
    assert ContactDetector(ContactConfig(slip_smooth_sigma_px=None)).slip_smoothing_px(40) is None


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("slip_smooth_sigma_px", -1.0),
        ("slip_smooth_sigma_px", math.inf),
        ("noise_levels", (10.0, 6.0)),
        ("noise_levels", (0.0, math.nan)),
        ("noise_levels", (6.0,)),
    ],
)
def test_bad_second_region_settings_are_named(field, value):
    with pytest.raises(ConfigError, match=field):
        ContactConfig(**{field: value})
