"""Slip features against closed forms, and the fitted classifier's filter and file format."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tacdex.perception.slip import SlipConfig, default_model
from tacdex.perception.slip_learned import (
    FEATURE_INDEX,
    FEATURES,
    SlipFilter,
    SlipModel,
    expand,
    frame_features,
    quantile,
    rigid_follow,
)


@pytest.mark.parametrize("n", [1, 2, 7, 100])
def test_quantile_equals_numpy_percentile(n):
    v = np.random.default_rng(n).normal(size=n)
    for q in (0.0, 0.3, 0.5, 0.9, 1.0):
        assert quantile(v, q) == pytest.approx(float(np.percentile(v, 100 * q)))
    assert quantile(np.zeros(0), 0.5) == 0.0


def test_rigid_follow_recovers_a_rotation_and_flags_lagging_markers():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 100, (40, 2))
    a = math.radians(3.0)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    cur = (ref - 50) @ r.T + 50 + [5.0, -3.0]
    lag = np.arange(40) < 6
    cur[lag] = ref[lag]  # slipping: left behind at rest
    following, res, shift = rigid_follow(ref, cur, 0.4, 0.3)
    np.testing.assert_array_equal(following, ~lag)
    assert res[~lag].max() < 1e-9
    moved = np.linalg.norm(((ref - 50) @ r.T + 50 + [5.0, -3.0]) - ref, axis=1)
    assert shift == pytest.approx(float(np.median(moved[~lag])), rel=0.2)


def _features(ref, now, old, prev, imprint=3.0):
    return frame_features(ref, now, old, prev, 3, imprint, 10.0, False, 5, None)


def test_sticking_markers_grow_in_proportion_and_frozen_ones_do_not():
    """Stick: every marker at alpha_i x D(t) (any smoothing alpha_i); the growth features are
    1 and the markers keep up with the imprint. Freezing a quarter of them (a friction
    limit) lowers the growth share to 0.75 and leaves the rigid fit explaining the rest."""
    rng = np.random.default_rng(1)
    ref = rng.uniform(50, 250, (40, 2))
    alpha = rng.uniform(0.5, 1.0, (40, 1))
    direction = np.array([[1.0, 0.0]])
    at = lambda t: ref + alpha * t * direction  # noqa: E731
    x, _, _, growth = _features(ref, at(6.0), at(3.0), at(5.0))
    assert growth == 1.0 and x[FEATURE_INDEX["growth1"]] == 1.0
    t1 = float(np.percentile(alpha, 90))  # last-frame speeds are alpha_i px
    assert x[FEATURE_INDEX["incfrac1"]] == pytest.approx(float(np.mean(alpha >= 0.6 * t1)))
    # the most displaced markers move with the imprint: 1 px per frame
    assert x[FEATURE_INDEX["dgrow_r"]] == pytest.approx(
        float(np.median(alpha[alpha >= 0.85])), abs=0.1
    )
    now = at(6.0)
    frozen = np.arange(40) < 10
    now[frozen] = at(3.0)[frozen]
    x, _fol, _res, growth = _features(ref, now, at(3.0), at(5.0))
    assert growth == pytest.approx(0.75)
    assert x[FEATURE_INDEX["growth"]] == pytest.approx(0.75)


def test_first_contact_frame_has_neutral_evidence():
    ref = np.random.default_rng(2).uniform(0, 100, (10, 2))
    x, fol, _res, growth = frame_features(ref, ref, None, None, 1, 0.0, 0.0, True, 0, None)
    assert x.shape == (len(FEATURES),) and math.isnan(fol) and math.isnan(growth)
    assert x[FEATURE_INDEX["follow"]] == 1.0 and x[FEATURE_INDEX["isline"]] == 1.0


def _toy_model(p_of_class: int | None = None) -> SlipModel:
    """A model whose per-frame probabilities follow the first feature (or one fixed class)."""
    d = expand(np.zeros(len(FEATURES))).size
    w = np.zeros((d + 1, 3))
    if p_of_class is not None:
        w[-1, p_of_class] = 10.0
    return SlipModel(np.zeros(d), np.ones(d), w, np.array([0.5, 0.3, 0.2]))


def test_filter_goes_through_partial_before_gross():
    filt = SlipFilter(_toy_model(p_of_class=2))  # every frame looks like gross slip
    states = [filt.update(np.zeros(len(FEATURES)))[0] for _ in range(6)]
    # the touch itself is stick; then one step at a time
    assert states[:3] == [1, 2, 3] and states[-1] == 3
    assert all(b - a <= 1 for a, b in itertools.pairwise(states))
    filt.reset()
    assert [filt.update(np.zeros(len(FEATURES)))[0] for _ in range(2)] == [1, 2]


def test_model_file_round_trip(tmp_path):
    m = _toy_model(1)
    m.save(tmp_path / "m.npz")
    back = SlipModel.load(tmp_path / "m.npz")
    x = np.random.default_rng(3).normal(size=len(FEATURES))
    np.testing.assert_allclose(back.probabilities(x), m.probabilities(x))
    assert back.stay == m.stay and back.stick_belief == m.stick_belief


def test_shipped_model_loads_and_gives_probabilities():
    model = default_model("frame")
    assert model is not None
    p = model.probabilities(np.zeros((4, len(FEATURES))))
    assert p.shape == (4, 3) and np.allclose(p.sum(axis=1), 1.0)


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="method"):
        SlipConfig(method="magic")
    d = expand(np.zeros(len(FEATURES))).size
    with pytest.raises(ValueError, match="weights"):
        SlipModel(np.zeros(d), np.ones(d), np.zeros((d, 3)), np.ones(3) / 3)
    with pytest.raises(ValueError, match="stay"):
        SlipModel(np.zeros(d), np.ones(d), np.zeros((d + 1, 3)), np.ones(3) / 3, stay=1.0)
