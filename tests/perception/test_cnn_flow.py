"""The slip CNN's marker-flow channels: a known marker motion gives its field on the canvas."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tacdex.perception.cnn.data import mirror_slip_tensor, rotate_slip_tensor
from tacdex.perception.cnn.flow import FLOW_FEATURES, MarkerFlow
from tacdex.perception.cnn.preprocess import (
    FLOW_GAIN,
    FLOW_RATE_GAIN,
    LAGS,
    SLIP_FLOW_INPUT_CHANNELS,
    SLIP_IMAGE_CHANNELS,
    SLIP_SIZE,
    Preprocessor,
    slip_input,
)

PITCH = 15.0  # px, GelSlim-like
#: the marker detector's sub-pixel error on the drawn dots (px; 0.06 at most measured)
TOL_PX = 0.08
SHAPE = (320, 427)


def _dots(shift: tuple[float, float] = (0.0, 0.0), keep: np.ndarray | None = None) -> np.ndarray:
    """A grey gel with dark markers on a square grid, every marker moved by ``shift`` (px)."""
    H, W = SHAPE
    us, vs = np.meshgrid(np.arange(12.0, W - 8, PITCH), np.arange(10.0, H - 8, PITCH))
    pts = np.stack([us.ravel(), vs.ravel()], 1) + np.asarray(shift)
    if keep is not None:
        pts = pts[keep]
    img = np.full((H * 4, W * 4), 190, np.uint8)  # drawn at 4x, averaged down
    for u, v in pts:  # centres in 1/16 px of the 4x image (shift=4), anti-aliased
        c = (round(16 * (4 * float(u) + 1.5)), round(16 * (4 * float(v) + 1.5)))
        cv2.circle(img, c, 10 * 16, 40, -1, cv2.LINE_AA, 4)
    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    return np.repeat(img[:, :, None], 3, axis=2)


def _flow(ref: np.ndarray) -> tuple[MarkerFlow, Preprocessor]:
    pre = Preprocessor(SLIP_SIZE)
    pre.set_reference(ref)
    flow = MarkerFlow(SLIP_SIZE)
    flow.set_reference(ref, pre.canvas_points)
    return flow, pre


def _clip(flow: MarkerFlow, pre: Preprocessor, frames: list[np.ndarray]) -> np.ndarray:
    feats = [np.concatenate([pre.inputs(f)[1], flow.features(f)]) for f in frames]
    return slip_input(feats)


@pytest.fixture(scope="module")
def translated():
    """A reference and a clip whose markers move by (0.6, -0.3) px a frame, 9 frames."""
    ref = _dots()
    frames = [_dots((0.6 * k, -0.3 * k)) for k in range(9)]
    return ref, frames


def test_a_translation_gives_a_uniform_field_in_pitches(translated):
    ref, frames = translated
    flow, pre = _flow(ref)
    assert flow.active
    x = _clip(flow, pre, frames)
    assert x.shape == (SLIP_FLOW_INPUT_CHANNELS, SLIP_SIZE, SLIP_SIZE) and x.dtype == np.float32
    k = SLIP_IMAGE_CHANNELS
    covered = x[-1] > 0.99  # every marker found there
    assert covered.mean() > 0.4  # the gel's part of the canvas (60 of 80 rows)
    # displacement after 8 frames: (4.8, -2.4) px = (0.32, -0.16) pitch, to the detector's
    # sub-pixel precision on these dots (TOL_PX)
    tol = FLOW_GAIN * TOL_PX / PITCH
    assert np.allclose(np.median(x[k][covered]), FLOW_GAIN * 4.8 / PITCH, atol=tol)
    assert np.allclose(np.median(x[k + 1][covered]), -FLOW_GAIN * 2.4 / PITCH, atol=tol)
    # its change per frame over each lag: (0.6, -0.3) px a frame
    for i, lag in enumerate(LAGS, start=1):
        du, dv = x[k + 2 * i][covered], x[k + 2 * i + 1][covered]
        tol = FLOW_RATE_GAIN * 2 * TOL_PX / PITCH / lag
        assert np.allclose(np.median(du), FLOW_RATE_GAIN * 0.6 / PITCH, atol=tol)
        assert np.allclose(np.median(dv), -FLOW_RATE_GAIN * 0.3 / PITCH, atol=tol)
    # beyond the marker grid (the canvas margin above and below the image) the field is 0
    assert np.abs(x[k:, :5]).max() == 0.0 and np.abs(x[k:, -5:]).max() == 0.0


def test_the_flow_turns_and_mirrors_with_the_image(translated):
    ref, frames = translated
    x = _clip(*_flow(ref), frames)
    for name, op, tensor_op in (
        ("quarter turn", lambda im: np.rot90(im).copy(), lambda t: rotate_slip_tensor(t, 1)),
        ("mirror", lambda im: im[:, ::-1].copy(), mirror_slip_tensor),
    ):
        seen = _clip(*_flow(op(ref)), [op(f) for f in frames])
        turned = tensor_op(x[None])[0]
        k = SLIP_IMAGE_CHANNELS
        both = (seen[-1] > 0.99) & (turned[-1] > 0.99)
        assert both.mean() > 0.3, name
        for c in range(k, SLIP_FLOW_INPUT_CHANNELS - 1):  # every vector component, every lag
            err = np.median(np.abs(seen[c][both] - turned[c][both]))
            assert err < 0.02, (name, c, err)
            # and not trivially: the component is there in one of the two orientations
        assert np.abs(np.median(turned[k][both])) + np.abs(np.median(turned[k + 1][both])) > 0.2


def test_lost_markers_lower_the_found_share_and_specks_give_no_flow(translated):
    ref, _ = translated
    flow, _ = _flow(ref)
    n = len(np.arange(12.0, SHAPE[1] - 8, PITCH)) * len(np.arange(10.0, SHAPE[0] - 8, PITCH))
    keep = np.ones(n, bool)
    keep[::3] = False  # a third of the markers hidden
    f = flow.features(_dots((0.5, 0.0), keep))
    assert f.shape == (len(FLOW_FEATURES), SLIP_SIZE, SLIP_SIZE)
    inside = f[2] > 0
    assert 0.5 < np.median(f[2][inside]) < 0.8
    # the hidden markers' motion is inferred from their neighbours: the field stays uniform
    assert np.allclose(np.median(f[0][inside]), 0.5 / PITCH, atol=TOL_PX / PITCH)
    # a reference of scattered specks (markers the detector barely sees) is not a grid
    rng = np.random.default_rng(0)
    specks = _dots(keep=rng.random(n) < 0.06)
    flow2, _ = _flow(specks)
    assert not flow2.active
    assert np.abs(flow2.features(specks)).max() == 0.0


def test_fork_tracks_from_the_reference_without_touching_the_original(translated):
    ref, frames = translated
    flow, _ = _flow(ref)
    for f in frames[:5]:
        flow.features(f)
    forked = flow.fork()
    a = forked.features(frames[1])
    fresh, _ = _flow(ref)
    assert np.array_equal(a, fresh.features(frames[1]))
    # the original goes on from its own last frame
    again, _ = _flow(ref)
    for f in frames[:5]:
        again.features(f)
    assert np.array_equal(flow.features(frames[5]), again.features(frames[5]))
