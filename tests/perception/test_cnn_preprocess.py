"""CNN preprocessing: shapes and dtypes, label geometry under rotation, augmentation, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn.augment import AugmentConfig, draw_augment
from tacdex.perception.cnn.data import contact_targets, rotate_slip_tensor, rotate_targets
from tacdex.perception.cnn.preprocess import (
    CLIP,
    CONTACT_CHANNELS,
    CONTACT_SIZE,
    SLIP_IMAGE_CHANNELS,
    SLIP_SIZE,
    canvas_to_m,
    contact_input,
    decode_line,
    halve,
    line_labels,
    slip_frame_features,
    slip_input,
)


def _line_through(p: np.ndarray, q: np.ndarray, shape: tuple[int, int], m_per_px: float):
    """(angle, offset) of the line through pixel points p, q (u, v) by the frame contract."""
    H, W = shape
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    a_xy, b_xy = (p - c) * m_per_px, (q - c) * m_per_px
    d = b_xy - a_xy
    ang = (math.atan2(d[1], d[0]) + math.pi / 2) % math.pi - math.pi / 2
    n = np.array([-math.sin(ang), math.cos(ang)])
    return ang, float(n @ a_xy)


@pytest.mark.parametrize("shape", [(320, 427), (240, 320), (427, 320), (61, 93)])
def test_contact_input_shape_dtype_any_resolution(shape):
    rng = np.random.default_rng(0)
    ref = rng.integers(0, 255, (*shape, 3), dtype=np.uint8)
    x = contact_input(ref, ref)
    assert x.shape == (CONTACT_CHANNELS, CONTACT_SIZE, CONTACT_SIZE)
    assert x.dtype == np.float32
    # identical images: zero difference everywhere, the validity channel covers the image
    assert np.abs(x[:3]).max() == 0.0
    scale = CONTACT_SIZE / max(shape)
    assert abs(x[3].sum() - shape[0] * shape[1] * scale**2) / x[3].sum() < 0.05


def test_rot90_labels_match_geometry():
    shape, m_per_px = (320, 427), 1e-4
    rng = np.random.default_rng(3)
    for _ in range(20):
        p, q = rng.uniform([20, 20], [400, 300], (2, 2))
        ang, off = _line_through(p, q, shape, m_per_px)
        lab = line_labels(np.array([ang, off, 0.01]), shape, m_per_px * 1e3, CONTACT_SIZE)
        a0, o0 = decode_line(*lab[:4])
        assert (
            abs(a0 - ang) < 1e-6
            and abs(float(canvas_to_m(o0, shape, CONTACT_SIZE, 0.1)) - off) < 1e-9
        )
        for k in (1, 2, 3):
            # np.rot90(img, k): new[i, j] = old[j, W-1-i] per quarter turn, so old pixel
            # (u, v) lands at (v, W-1-u)
            pk, qk, sh = p.copy(), q.copy(), shape
            for _ in range(k):
                pk, qk = np.array([pk[1], sh[1] - 1 - pk[0]]), np.array([qk[1], sh[1] - 1 - qk[0]])
                sh = (sh[1], sh[0])
            ang_k, off_k = _line_through(pk, qk, sh, m_per_px)
            rot = rotate_targets(np.concatenate([lab, np.zeros(3, np.float32)]), k)[:5]
            a_r, o_r = decode_line(*rot[:4])
            da = (a_r - ang_k + math.pi / 2) % math.pi - math.pi / 2
            assert abs(da) < 1e-5
            # offsets compare along the same normal (they flip with the angle's wrap)
            sign = 1.0 if abs(a_r - ang_k) < math.pi / 2 else -1.0
            got = sign * float(canvas_to_m(o_r, sh, CONTACT_SIZE, 0.1))
            assert abs(got - off_k) < 1e-8


def test_contact_targets_from_ground_truth(box_edge_slide):
    _, frames = box_edge_slide
    from tacdex.sim import stack_frames

    ep = stack_frames(frames)
    t = contact_targets(ep, 20)
    assert t["present"] == 1.0 and t["type"] == 2  # a box edge is a line contact
    a, off = decode_line(*t["reg"][:4])
    truth = frames[20].contact_line
    assert abs(a - truth[0]) < 1e-6
    assert (
        abs(
            float(canvas_to_m(off, frames[20].shape, CONTACT_SIZE, frames[20].mm_per_px)) - truth[1]
        )
        < 1e-9
    )


def test_slip_input_and_rotation(box_edge_slide):
    _, frames = box_edge_slide
    f, g = frames[30], frames[29]
    feats = slip_frame_features(f.rgb, f.rgb_ref)
    assert feats.shape == (2, SLIP_SIZE, SLIP_SIZE) and feats.dtype == np.float32
    x = slip_input([feats] * (CLIP - 1))  # short history is padded: no change yet
    # the image channels alone (the flow channels: tests/perception/test_cnn_flow.py)
    assert x.shape == (SLIP_IMAGE_CHANNELS, SLIP_SIZE, SLIP_SIZE) and x.dtype == np.float32
    assert np.abs(x[1:-1]).max() == 0.0
    # the sliding box moves the markers and the imprint: the newest change channel sees it,
    # inside the contact and not far from it
    y = slip_input([slip_frame_features(g.rgb, g.rgb_ref), feats])
    near = np.abs(x[0]) > 0.05
    assert np.abs(y[1][near]).mean() > 3 * np.abs(y[1][~near]).mean()
    # the half-resolution image (the estimator's path) gives the same features
    assert np.allclose(slip_frame_features(halve(f.rgb), halve(f.rgb_ref)), feats, atol=1e-5)
    # a quarter turn of the images turns the features (up to resampling at the border)
    r = slip_frame_features(np.rot90(f.rgb).copy(), np.rot90(f.rgb_ref).copy())
    rot = rotate_slip_tensor(y[None], 1)[0]
    assert np.array_equal(rot[0], np.rot90(y[0]))
    assert np.corrcoef(r[0].ravel(), np.rot90(feats[0]).ravel())[0, 1] > 0.9


def test_augment_is_seeded_and_bounded(box_edge_slide):
    _, frames = box_edge_slide
    img = frames[10].rgb
    a = draw_augment(np.random.default_rng(5)).apply(img)
    b = draw_augment(np.random.default_rng(5)).apply(img)
    c = draw_augment(np.random.default_rng(6)).apply(img)
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ConfigError, match="jpeg_quality_min"):
        AugmentConfig(jpeg_quality_min=0)


def test_hard_prob_draws_the_eval_hard_look():
    from dataclasses import asdict

    from tacdex.perception.cnn.augment import HARD_HIDE_FRACTION, hard_augment

    def look(seed: int, cfg: AugmentConfig | None) -> dict:
        a = asdict(draw_augment(np.random.default_rng(seed), cfg))
        return {k: v for k, v in a.items() if k not in ("rng", "_bank", "_illum")}

    hard = asdict(hard_augment(np.random.default_rng(0)))
    for seed in range(8):
        # always hard: the evaluation's fixed corruption, with its missing markers
        h = look(seed, AugmentConfig(hard_prob=1.0))
        for k in ("gradient", "vignetting", "blur_sigma", "jpeg_quality", "noise_std", "zoom"):
            assert h[k] == hard[k], k
        assert h["hide_fraction"] == HARD_HIDE_FRACTION and h["marker_op"] == 0
        # off: the very looks of the default configuration (no extra draw)
        off, default = look(seed, AugmentConfig(hard_prob=0.0)), look(seed, AugmentConfig())
        assert all(np.array_equal(off[k], default[k]) for k in off)
    with pytest.raises(ConfigError, match="hard_prob"):
        AugmentConfig(hard_prob=-0.1)


def test_clear_samples_are_the_sensor_without_contact(box_edge_slide):
    from dataclasses import replace

    from tacdex.perception.cnn.data import EpisodeSamples, ListEpisodes
    from tacdex.sim import stack_frames

    _, frames = box_edge_slide
    src = ListEpisodes([stack_frames(frames)])
    cfg = AugmentConfig()
    pressed = EpisodeSamples(src, [0], "contact", 0, replace(cfg, clear_prob=0.0), 8)[0]
    clear = EpisodeSamples(src, [0], "contact", 0, replace(cfg, clear_prob=1.0), 8)[0]
    # the frames drawn from the pressing episode mostly show contact; the clear samples
    # never do, and their difference from the reference is only the look's noise
    assert pressed["present"].sum() >= 4 and clear["present"].sum() == 0
    assert clear["have"].sum() == 0 and (clear["type"] == 0).all()
    on = pressed["present"] > 0
    signal = pressed["x"][on, :3].abs().amax(dim=(1, 2, 3))
    noise = clear["x"][:, :3].abs().amax(dim=(1, 2, 3))
    assert float(noise.median()) < 0.5 * float(signal.median())
    with pytest.raises(ConfigError, match="clear_prob"):
        AugmentConfig(clear_prob=1.5)


@pytest.mark.parametrize("sigma", [12.0, 24.0])
def test_frame_noise_level_closed_form(sigma):
    """A flat grey sensor (160 x 160 px: each canvas cell the mean of 2 x 2 px, rounded)
    and a frame with Gaussian noise of ``sigma`` grey levels on each channel (rounded): the
    grey difference's noise is sqrt(((sigma^2 + 1/12) / 4 + 1/12) / 3) / (b + 16) (each
    rounding's uniform noise, the 2 x 2 mean, the mean of 3 channels, the normalisation by
    the reference brightness b + 16). A contact's smooth shading barely changes it."""
    from tacdex.perception.cnn.preprocess import Preprocessor

    b = 100.0
    ref = np.full((160, 160, 3), b, np.uint8)
    rng = np.random.default_rng(3)
    frame = np.clip(np.rint(b + sigma * rng.standard_normal(ref.shape)), 0, 255)
    pre = Preprocessor(80)
    pre.set_reference(ref)
    truth = math.sqrt(((sigma**2 + 1 / 12) / 4 + 1 / 12) / 3) / (b + 16)
    assert pre.noise(pre.inputs(frame.astype(np.uint8))[1]) == pytest.approx(truth, rel=0.05)
    yy, xx = np.mgrid[0:160, 0:160]
    blob = 40.0 * np.exp(-((xx - 80.0) ** 2 + (yy - 70.0) ** 2) / (2 * 15.0**2))
    pressed = np.clip(frame - blob[:, :, None], 0, 255).astype(np.uint8)
    assert pre.noise(pre.inputs(pressed)[1]) == pytest.approx(truth, rel=0.1)
    assert pre.noise(pre.inputs(ref)[1]) == 0.0


def test_bad_images_raise_clear_errors():
    ref = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(InputError, match="non-finite"):
        contact_input(np.full((64, 64, 3), np.nan, np.float32), ref)
    with pytest.raises(InputError, match=r"\(H, W, 3\)"):
        contact_input(np.zeros((64, 64, 4), np.uint8), np.zeros((64, 64, 4), np.uint8))
    with pytest.raises(InputError, match="same sensor"):
        contact_input(np.zeros((64, 80, 3), np.uint8), ref)
    with pytest.raises(InputError, match="too small"):
        contact_input(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InputError, match="at least one"):
        slip_input([])
