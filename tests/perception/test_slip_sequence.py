"""The recurrent slip classifier: numpy inference against torch's GRU, learning a state
that only the history reveals, determinism, its filter, and its file format."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from tacdex.errors import ConfigError
from tacdex.perception.slip_fit import fit_gru
from tacdex.perception.slip_learned import FEATURES
from tacdex.perception.slip_sequence import GRU_MODEL_PATH, SlipGRU
from tacdex.sim.frame import SlipState

F = len(FEATURES)


def _history_task(seed: int, contacts: int = 60, length: int = 24):
    """Sequences whose state is set by the running sum of feature 0 (the load so far):
    stick below 3, partial below 6, gross above. One frame's features cannot tell."""
    rng = np.random.default_rng(seed)
    xs, ys, ids = [], [], []
    for c in range(contacts):
        x = rng.normal(0.0, 1.0, (length, F))
        x[:, 0] = rng.uniform(0.0, 0.6, length)
        load = np.cumsum(x[:, 0])
        xs.append(x)
        ys.append(1 + (load >= 3.0) + (load >= 6.0))
        ids.append(np.full(length, c))
    return np.concatenate(xs), np.concatenate(ys).astype(np.int64), np.concatenate(ids)


@pytest.fixture(scope="module")
def small_gru() -> SlipGRU:
    x, y, ids = _history_task(0)
    return fit_gru(x, y, ids, hidden=8, iterations=300, seed=0, batch=32, lr=1e-2)


def test_numpy_step_equals_torch_gru(small_gru):
    m = small_gru
    h = m.hidden
    inp = torch.nn.Linear(F, h, dtype=torch.float64)
    gru = torch.nn.GRU(h, h, batch_first=True, dtype=torch.float64)
    out = torch.nn.Linear(2 * h, 3, dtype=torch.float64)
    with torch.no_grad():
        inp.weight.copy_(torch.from_numpy(m.w_in))
        inp.bias.copy_(torch.from_numpy(m.b_in))
        gru.weight_ih_l0.copy_(torch.from_numpy(m.w_ih))
        gru.bias_ih_l0.copy_(torch.from_numpy(m.b_ih))
        gru.weight_hh_l0.copy_(torch.from_numpy(m.w_hh))
        gru.bias_hh_l0.copy_(torch.from_numpy(m.b_hh))
        out.weight.copy_(torch.from_numpy(m.w_out))
        out.bias.copy_(torch.from_numpy(m.b_out))
        xs = np.random.default_rng(5).normal(size=(17, F))
        u = torch.tanh(inp(torch.from_numpy((xs - m.mean) / m.std)[None]))
        z, _ = gru(u)
        want = torch.softmax(out(torch.cat([z, u], -1)), -1)[0].numpy()
    np.testing.assert_allclose(m.probabilities(xs), want, atol=1e-12)


def test_gru_learns_a_state_that_only_the_history_reveals(small_gru):
    x, y, ids = _history_task(1)  # fresh sequences
    acc = np.mean(
        [
            np.mean(small_gru.probabilities(x[ids == c]).argmax(1) + 1 == y[ids == c])
            for c in np.unique(ids)
        ]
    )
    # a per-frame rule on feature 0 alone is right only for the majority class's share
    best_static = max(np.mean(y == k) for k in (1, 2, 3))
    assert acc > 0.9 > best_static + 0.2


def test_fit_is_deterministic():
    x, y, ids = _history_task(2, contacts=10, length=8)
    a = fit_gru(x, y, ids, hidden=4, iterations=5, seed=3)
    b = fit_gru(x, y, ids, hidden=4, iterations=5, seed=3)
    c = fit_gru(x, y, ids, hidden=4, iterations=5, seed=4)
    np.testing.assert_array_equal(a.w_hh, b.w_hh)
    assert not np.array_equal(a.w_hh, c.w_hh)


def _constant(cls: int) -> SlipGRU:
    """A network that gives class ``cls`` (0 stick, 1 partial, 2 gross) on every frame."""
    h = 2
    z = np.zeros
    b_out = np.zeros(3)
    b_out[cls] = 10.0
    return SlipGRU(
        z(F), np.ones(F), z((h, F)), z(h), z((3 * h, h)), z(3 * h), z((3 * h, h)), z(3 * h),
        z((3, 2 * h)), b_out,
    )  # fmt: skip


def test_filter_reports_partial_before_gross_in_every_contact():
    filt = _constant(2).filter()
    states = [filt.update(np.zeros(F))[0] for _ in range(4)]
    assert states == [2, 3, 3, 3]
    filt.reset()
    assert filt.update(np.zeros(F))[0] == 2
    stick = _constant(0).filter()
    assert [stick.update(np.zeros(F))[0] for _ in range(3)] == [1, 1, 1]
    state, belief, p = _constant(1).filter().update(np.full(F, np.nan))  # no evidence
    assert state == 2 and 0.99 < belief <= 1.0 and np.isclose(p.sum(), 1.0)
    assert all(b - a <= 1 for a, b in itertools.pairwise(states))


def test_the_partial_weight_can_hold_only_while_sticking():
    from tacdex.perception.slip_sequence import decide

    p = np.array([0.30, 0.25, 0.45])  # gross slip most probable, partial slip close behind
    w = np.array([1.0, 4.0, 1.0])
    # from stick, weighted: partial (incipient slip flagged); gross would be partial anyway
    assert decide(p, w, 1)[0] == 2 and decide(p, np.ones(3), 1)[0] == 2
    # once slipping, the same weights hold gross back as partial; plain weights let it through
    assert decide(p, w, 2)[0] == 2
    assert decide(p, w, 2, np.ones(3)) == (3, 0.45)
    # the slipping weights never apply from stick
    assert decide(np.array([0.6, 0.3, 0.1]), w, 1, np.ones(3))[0] == 2
    assert decide(np.array([0.6, 0.3, 0.1]), w, 2, np.ones(3))[0] == 1
    # and through the filter, on a network that gives p on every frame: the static weights
    # hold the contact at partial slip, the slipping weights let it on to gross slip
    h, z = 2, np.zeros
    net = SlipGRU(
        z(F), np.ones(F), z((h, F)), z(h), z((3 * h, h)), z(3 * h), z((3 * h, h)), z(3 * h),
        z((3, 2 * h)), np.log(p),
    )  # fmt: skip
    held = net.filter(tuple(w))
    assert [held.update(np.zeros(F))[0] for _ in range(3)] == [2, 2, 2]
    released = net.filter(tuple(w), (1.0, 1.0, 1.0))
    assert [released.update(np.zeros(F))[0] for _ in range(3)] == [2, 3, 3]
    with pytest.raises(ConfigError, match="slipping_weights"):
        net.filter(None, (1.0, 0.0, 1.0))


def test_file_round_trip_and_bad_files(tmp_path, small_gru):
    small_gru.save(tmp_path / "g.npz")
    back = SlipGRU.load(tmp_path / "g.npz")
    xs = np.random.default_rng(7).normal(size=(9, F))
    np.testing.assert_array_equal(back.probabilities(xs), small_gru.probabilities(xs))
    with np.load(tmp_path / "g.npz") as z:
        arrays = dict(z)
    np.savez(tmp_path / "old.npz", **{**arrays, "format": np.int64(0)})
    with pytest.raises(ConfigError, match="format"):
        SlipGRU.load(tmp_path / "old.npz")
    np.savez(tmp_path / "short.npz", **{k: v for k, v in arrays.items() if k != "w_hh"})
    with pytest.raises(ConfigError, match="w_hh"):
        SlipGRU.load(tmp_path / "short.npz")
    np.savez(tmp_path / "shape.npz", **{**arrays, "w_out": np.zeros((3, 5))})
    with pytest.raises(ConfigError, match="w_out"):
        SlipGRU.load(tmp_path / "shape.npz")


def test_shipped_grus_are_plain_arrays_and_the_marker_reading_one_is_the_default():
    from tacdex.perception.slip import default_model
    from tacdex.perception.slip_sequence import GRU_MARKERS_PATH

    for path in (GRU_MODEL_PATH, GRU_MARKERS_PATH):
        assert path.is_file() and path.stat().st_size < 100_000
        with np.load(path, allow_pickle=False) as z:
            assert all(z[k].dtype != object for k in z.files)
    assert isinstance(default_model("frame"), SlipGRU) and not default_model("frame").uses_markers
    assert default_model().uses_markers


def test_collect_does_not_depend_on_the_worker_count():
    from tacdex.perception.slip_fit import collect

    one = collect([100, 101], n=1, workers=1)
    two = collect([100, 101], n=1, workers=2)
    for a, b in zip(one, two, strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(np.unique(one[2])) >= 2  # one contact per episode at least


def test_the_fit_can_take_its_regions_with_the_adaptive_floor(monkeypatch):
    """``--adaptive-floor`` records the features on the contact regions the estimators
    compute by default; without it, on regions with one noise floor (the shipped fits)."""
    import tacdex.perception.estimator as estimator_module
    from tacdex.perception.slip_fit import collect

    seen = []
    real = estimator_module.OpenCVEstimator

    def spy(*args, **kwargs):
        seen.append(kwargs["contact"].adaptive_floor)
        return real(*args, **kwargs)

    monkeypatch.setattr(estimator_module, "OpenCVEstimator", spy)
    for flag in (False, True):
        x, y, _ = collect([100], n=1, frames=8, approach_frames=2, adaptive_floor=flag)
        assert len(x) == len(y) > 0 and np.all(np.isfinite(x))
    assert seen == [False, True]


def test_bad_seed_lists_are_named():
    from tacdex.perception.slip_fit import parse_seeds

    assert parse_seeds("3-5,9") == [3, 4, 5, 9]
    for bad in ("abc", "5-3", "1,,2", "-4"):
        with pytest.raises(ConfigError, match="seeds"):
            parse_seeds(bad)


def test_temporal_head_of_the_cnn_path(tmp_path, box_edge_slide):
    """The CNN path's temporal head: its features, the partial-before-gross rule, resets,
    the feature-list check, and the same states on the frame and the batched paths."""
    from tacdex.perception.cnn.estimator import CNNEstimator
    from tacdex.perception.cnn.slip_temporal import (
        CNN_SLIP_FEATURES,
        TemporalSlip,
        temporal_features,
    )
    from tacdex.perception.contact import ContactEstimate

    k = len(CNN_SLIP_FEATURES)
    z = np.zeros
    b_out = np.array([0.0, 0.0, 10.0])  # always gross
    gross = SlipGRU(
        z(k), np.ones(k), z((2, k)), z(2), z((6, 2)), z(6), z((6, 2)), z(6), z((3, 4)), b_out,
        features=CNN_SLIP_FEATURES,
    )  # fmt: skip
    c = ContactEstimate(
        True, "line", (10.0, 20.0), 50.0, 0.5, None, None, z((4, 4), bool), 1, (4, 4)
    )
    moved = ContactEstimate(
        True, "line", (13.0, 24.0), 50.0, 0.5, None, None, z((4, 4), bool), 1, (4, 4)
    )
    x = temporal_features(np.array([0.1, 0.6, 0.2, 0.1]), moved, np.array([10.0, 20.0]), 5)
    np.testing.assert_allclose(x[:4], np.log([0.1, 0.6, 0.2, 0.1]))
    assert x[4] == pytest.approx(np.log1p(0.5)) and x[5] == pytest.approx(5.0)
    # a line contact, even one whose line the image did not confirm (line None)
    assert x[6] == 1.0 and x[7] == pytest.approx(0.5)
    patch = ContactEstimate(
        True, "patch", (13.0, 24.0), 50.0, 0.5, None, None, z((4, 4), bool), 1, (4, 4)
    )
    assert temporal_features(np.array([0.1, 0.6, 0.2, 0.1]), patch, None, 5)[6] == 0.0
    head = TemporalSlip(gross)
    p = np.array([0.0, 0.9, 0.05, 0.05])
    assert [head.step(c, p)[0] for _ in range(3)] == [2, 3, 3]
    head.reset()
    state, q = head.step(c, p)
    assert state == 2 and q[0] == 0.0 and np.isclose(q.sum(), 1.0)
    with pytest.raises(ConfigError, match="features"):
        TemporalSlip(_constant(2))  # fitted for the OpenCV features
    # on an estimator: frame by frame and batched give the same states
    gross.save(tmp_path / "t.npz")
    est = CNNEstimator(temporal=tmp_path / "t.npz")
    _, frames = box_edge_slide
    part = frames[:12]
    est.reset()
    one = [est.estimate(f).slip.state for f in part]
    seq = est.estimate_sequence([f.rgb for f in part], part[0].rgb_ref, part[0].mm_per_px)
    assert [e.slip.state for e in seq] == one
    touching = [s for s in one if s != SlipState.NONE]
    assert touching[:2] == [SlipState.PARTIAL, SlipState.GROSS]
