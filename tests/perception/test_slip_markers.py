"""Per-marker slip evidence and the slip classifier that reads it: invariance of the rows,
their closed form for a rigid slide, numpy inference against torch, learning a state that
only the markers reveal, the file format, and the slip share against the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tacdex.errors import ConfigError
from tacdex.perception.slip_fit import SlipSamples, _Recorder, fit_marker_gru, true_slip_fraction
from tacdex.perception.slip_learned import FEATURES
from tacdex.perception.slip_markers import MARKER_FEATURES, MAX_MARKERS, marker_features
from tacdex.perception.slip_sequence import GRU_FORMAT, SlipGRU

F, M = len(FEATURES), len(MARKER_FEATURES)
PITCH = 15.0  # px, as on a GelSlim 3.0 frame


def _contact(rng: np.random.Generator, n: int = 40):
    """Reference, current, previous and old marker positions (px) of a contact."""
    ref = rng.uniform(100.0, 200.0, (n, 2))
    old = ref + rng.normal(0.0, 1.0, (n, 2))
    prev = old + rng.normal(0.0, 0.5, (n, 2))
    now = prev + rng.normal(0.0, 0.5, (n, 2))
    return ref, now, prev, old


def test_rows_do_not_change_when_the_contact_is_rotated_or_moved():
    ref, now, prev, old = _contact(np.random.default_rng(0))
    a = marker_features(ref, now, prev, old, 3, PITCH)
    t = math.radians(37.0)
    R = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    shift = np.array([-41.0, 17.5])
    b = marker_features(*(p @ R.T + shift for p in (ref, now, prev, old)), 3, PITCH)
    np.testing.assert_allclose(a, b, atol=1e-5)
    perm = np.random.default_rng(1).permutation(len(ref))
    c = marker_features(ref[perm], now[perm], prev[perm], old[perm], 3, PITCH)
    np.testing.assert_allclose(a, c, atol=1e-6)  # rows come most displaced first
    # half the resolution: every length and the pitch halve, the rows stay
    d = marker_features(*(0.5 * p for p in (ref, now, prev, old)), 3, 0.5 * PITCH)
    np.testing.assert_allclose(a, d, atol=1e-5)


def test_rows_of_a_rigid_slide_with_one_marker_left_behind():
    ref = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    d = np.array([3.0, 4.0])  # 5 px along the slide, 1 px in the last frame
    now = ref + d
    prev = ref + 0.8 * d
    now[3] = ref[3] + 0.5 * d  # left behind: half the displacement, no recent motion
    prev[3] = now[3]
    rows = marker_features(ref, now, prev, None, 2, PITCH)
    stuck, behind = rows[:3], rows[3]
    np.testing.assert_allclose(stuck[:, 2], 1.0, atol=1e-6)  # |d| / (pitch / 3) along it
    np.testing.assert_allclose(stuck[:, [3, 5, 7]], 0.0, atol=1e-6)  # nothing across it
    np.testing.assert_allclose(stuck[:, 4], 1.0, atol=1e-6)  # pitch / 15 in the last frame
    np.testing.assert_allclose(stuck[:, 6], 0.0, atol=1e-6)  # no "old" frame: no motion
    np.testing.assert_allclose(behind[[2, 4, 8, 9]], [0.5, 0.0, 0.5, 0.0], atol=1e-3)
    # positions relative to the markers' mean, in units of 3 pitches, in the slide's frame
    a = d / 5.0
    rel = (ref[3] - ref.mean(axis=0)) / (3 * PITCH)
    np.testing.assert_allclose(behind[:2], [rel @ a, rel @ [-a[1], a[0]]], atol=1e-6)


def test_most_displaced_markers_are_kept_and_bad_input_is_named():
    rng = np.random.default_rng(2)
    n = MAX_MARKERS + 30
    ref = rng.uniform(0, 300, (n, 2))
    mags = np.arange(n, dtype=float) / 10.0
    now = ref + np.stack([mags, np.zeros(n)], axis=1)
    rows = marker_features(ref, now, None, None, 1, PITCH)
    assert rows.shape == (MAX_MARKERS, M) and rows.dtype == np.float32
    np.testing.assert_allclose(rows[:, 2] * PITCH / 3, mags[::-1][:MAX_MARKERS], atol=1e-4)
    empty = marker_features(np.zeros((0, 2)), np.zeros((0, 2)), None, None, 1, PITCH)
    assert empty.shape == (0, M)
    with pytest.raises(ConfigError, match="markers"):
        marker_features(ref, now[:5], None, None, 1, PITCH)
    with pytest.raises(ConfigError, match="frames"):
        marker_features(ref, now, None, None, 0, PITCH)
    with pytest.raises(ConfigError, match="pitch_px"):
        marker_features(ref, now, None, None, 1, 0.0)


def _random_marker_gru(seed: int, hidden: int = 5, encoder: int = 6) -> SlipGRU:
    rng = np.random.default_rng(seed)

    def r(*shape: int) -> np.ndarray:
        return rng.normal(0.0, 0.5, shape)

    h, e = hidden, encoder
    return SlipGRU(
        mean=r(F), std=np.abs(r(F)) + 0.5, w_in=r(h, F + 2 * e), b_in=r(h),
        w_ih=r(3 * h, h), b_ih=r(3 * h), w_hh=r(3 * h, h), b_hh=r(3 * h),
        w_out=r(3, 2 * h), b_out=r(3), w_m1=r(e, M), b_m1=r(e), w_m2=r(e, e), b_m2=r(e),
        w_frac=r(2 * h), b_frac=r(1),
    )  # fmt: skip


def test_numpy_inference_equals_torch_with_markers():
    m = _random_marker_gru(3)
    h, e = m.hidden, m.encoder
    enc = torch.nn.Sequential(
        torch.nn.Linear(M, e, dtype=torch.float64),
        torch.nn.ReLU(),
        torch.nn.Linear(e, e, dtype=torch.float64),
        torch.nn.ReLU(),
    )
    inp = torch.nn.Linear(F + 2 * e, h, dtype=torch.float64)
    gru = torch.nn.GRU(h, h, batch_first=True, dtype=torch.float64)
    t = torch.from_numpy
    with torch.no_grad():
        layers = ((enc[0], m.w_m1, m.b_m1), (enc[2], m.w_m2, m.b_m2), (inp, m.w_in, m.b_in))
        for layer, w, b in layers:
            layer.weight.copy_(t(w))
            layer.bias.copy_(t(b))
        for name, w in (("weight_ih_l0", m.w_ih), ("bias_ih_l0", m.b_ih)):
            getattr(gru, name).copy_(t(w))
        for name, w in (("weight_hh_l0", m.w_hh), ("bias_hh_l0", m.b_hh)):
            getattr(gru, name).copy_(t(w))
        rng = np.random.default_rng(4)
        xs = rng.normal(size=(6, F))
        rows = [rng.normal(size=(k, M)) for k in (3, 0, 7, 1, 5, 2)]
        pooled = []
        for r in rows:
            if len(r) == 0:
                pooled.append(torch.zeros(2 * e, dtype=torch.float64))
            else:
                a = enc(t(r))
                pooled.append(torch.cat([a.mean(0), a.amax(0)]))
        z_in = torch.cat([t((xs - m.mean) / m.std), torch.stack(pooled)], dim=1)
        u = torch.tanh(inp(z_in))[None]
        z, _ = gru(u)
        hu = torch.cat([z, u], -1)[0]
        want_p = torch.softmax(hu @ t(m.w_out).T + t(m.b_out), -1).numpy()
        want_share = torch.sigmoid(hu @ t(m.w_frac) + t(m.b_frac)).numpy()
    np.testing.assert_allclose(m.probabilities(xs, rows), want_p, atol=1e-12)
    filt = m.filter()
    shares = []
    for x, r in zip(xs, rows, strict=True):
        filt.update(x, r)
        shares.append(filt.slip_fraction)
    np.testing.assert_allclose(shares, want_share, atol=1e-12)


def _marker_task(seed: int, contacts: int = 48, length: int = 12) -> SlipSamples:
    """Contacts whose state only the markers tell: the frame features are noise, and the
    share of markers that stopped moving in the last frame (d1 = 0) sets the state and is
    the slip share (stick below 0.3, partial below 0.8, gross above)."""
    rng = np.random.default_rng(seed)
    xs, ys, ids, shares, rows, counts = [], [], [], [], [], []
    for c in range(contacts):
        share = 0.0
        for _ in range(length):
            share = min(1.0, share + rng.uniform(0.0, 0.2))
            k = int(rng.integers(10, 30))
            ref = rng.uniform(0, 100, (k, 2))
            stopped = rng.uniform(size=k) < share
            now = ref + 3.0
            prev = now - np.where(stopped[:, None], 0.0, 1.0)
            r = marker_features(ref, now, prev, prev, 1, PITCH)
            xs.append(rng.normal(size=F))
            ys.append(1 + (share >= 0.3) + (share >= 0.8))
            ids.append(c)
            shares.append(float(stopped.mean()))
            rows.append(r)
            counts.append(len(r))
    return SlipSamples(
        np.array(xs), np.array(ys, np.int64), np.array(ids, np.int64), np.array(shares),
        np.concatenate(rows), np.array(counts, np.int64),
    )  # fmt: skip


def test_fit_learns_what_only_the_markers_reveal_and_is_deterministic():
    train = _marker_task(0)
    model = fit_marker_gru(train, hidden=8, encoder=8, iterations=150, batch=16, lr=1e-2)
    test = _marker_task(1, contacts=20)
    rows = test.rows()
    right, errs = 0, []
    for c in np.unique(test.contacts):
        idx = np.flatnonzero(test.contacts == c)
        filt = model.filter()
        for i in idx:
            state, _, _ = filt.update(test.x[i], rows[i])
            right += state == test.y[i]
            errs.append(abs(filt.slip_fraction - test.fraction[i]))
    best_static = max(np.mean(test.y == k) for k in (1, 2, 3))
    assert right / len(test.y) > 0.85 > best_static + 0.2
    assert np.median(errs) < 0.1
    again = fit_marker_gru(train, hidden=8, encoder=8, iterations=5, batch=16, seed=3)
    same = fit_marker_gru(train, hidden=8, encoder=8, iterations=5, batch=16, seed=3)
    np.testing.assert_array_equal(again.w_m1, same.w_m1)
    with pytest.raises(ConfigError, match="samples"):
        fit_marker_gru(SlipSamples(train.x, train.y[:-1], *(train.contacts, train.fraction,
                       train.marker_rows, train.marker_counts)))  # fmt: skip


def test_fit_depends_on_the_order_of_the_contacts_not_their_numbers():
    """Samples joined part by part number their contacts apart (``collect_seeds`` offsets
    each part's); any numbering in the same order gives the same weights."""
    train = _marker_task(0, contacts=12)
    renumbered = SlipSamples(
        train.x, train.y, 3 * train.contacts + 5, train.fraction,
        train.marker_rows, train.marker_counts,
    )  # fmt: skip
    a = fit_marker_gru(train, hidden=4, encoder=4, iterations=4, batch=8, seed=1)
    b = fit_marker_gru(renumbered, hidden=4, encoder=4, iterations=4, batch=8, seed=1)
    for name in ("w_m1", "w_in", "w_hh", "w_out", "w_frac"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    shuffled = SlipSamples(
        train.x, train.y, (train.contacts * 7) % 12, train.fraction,
        train.marker_rows, train.marker_counts,
    )  # fmt: skip
    c = fit_marker_gru(shuffled, hidden=4, encoder=4, iterations=4, batch=8, seed=1)
    assert not np.array_equal(a.w_m1, c.w_m1)  # another order of the contacts: other draws


def test_marker_file_round_trip_and_the_older_format(tmp_path):
    m = _random_marker_gru(5)
    m.save(tmp_path / "m.npz")
    back = SlipGRU.load(tmp_path / "m.npz")
    assert back.uses_markers and back.encoder == m.encoder
    xs = np.random.default_rng(6).normal(size=(4, F))
    rows = [np.random.default_rng(k).normal(size=(5, M)) for k in range(4)]
    np.testing.assert_array_equal(back.probabilities(xs, rows), m.probabilities(xs, rows))
    with np.load(tmp_path / "m.npz") as z:
        arrays = dict(z)
    assert int(arrays["format"]) == GRU_FORMAT
    # a format-1 file (no marker encoder) still loads
    extra = ("w_m1", "b_m1", "w_m2", "b_m2", "w_frac", "b_frac")
    plain = {k: v for k, v in arrays.items() if k not in extra}
    plain["format"] = np.int64(1)
    plain["w_in"] = arrays["w_in"][:, :F]
    np.savez(tmp_path / "v1.npz", **plain)
    v1 = SlipGRU.load(tmp_path / "v1.npz")
    assert not v1.uses_markers and np.isnan(v1.filter().slip_fraction)
    np.savez(tmp_path / "half.npz", **{k: v for k, v in arrays.items() if k != "w_m2"})
    with pytest.raises(ConfigError, match="w_m1"):
        SlipGRU.load(tmp_path / "half.npz")
    np.savez(tmp_path / "wide.npz", **{**arrays, "w_in": arrays["w_in"][:, :F]})
    with pytest.raises(ConfigError, match="w_in"):
        SlipGRU.load(tmp_path / "wide.npz")
    with pytest.raises(ConfigError, match="markers"):
        m.encode_markers(np.zeros((3, M + 1)))


def test_detector_gives_marker_rows_and_the_shipped_slip_share_follows_the_simulator(
    box_edge_slide,
):
    """The detector hands a marker-reading filter each frame's rows; the shipped network's
    slip share tracks the simulator's on a slide it was not fitted on."""
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.slip import SlipConfig, default_model
    from tacdex.perception.slip_sequence import GRU_MARKERS_PATH

    _, frames = box_edge_slide
    est = OpenCVEstimator(slip=SlipConfig(method="rules"))
    rec = _Recorder(uses_markers=True)
    est.slip.use_filter(rec)
    est.reset()
    seen = 0
    for f in frames[:8]:
        rec.rows = None
        est.estimate(f)
        if rec.rows is not None:
            seen += 1
            assert rec.rows.ndim == 2 and rec.rows.shape[1] == M
    assert seen >= 5
    model = default_model("markers")
    assert isinstance(model, SlipGRU) and model.uses_markers
    assert GRU_MARKERS_PATH.stat().st_size < 100_000
    assert default_model() is model  # the default network reads the markers
    assert not default_model("frame").uses_markers  # the other only the frame features
    with pytest.raises(ConfigError, match="network"):
        SlipConfig(network="pixels")
    with pytest.raises(ConfigError, match="network"):
        default_model("pixels")
    est = OpenCVEstimator(slip=SlipConfig(network="markers"))
    est.reset()
    got, want = [], []
    for f in frames:
        e = est.estimate(f)
        if e.contact.contact and f.slip_state > 0:
            got.append(e.slip.slip_fraction)
            want.append(true_slip_fraction(f.contact_mask, f.stick_mask))
    got, want = np.array(got), np.array(want)
    assert np.all((got >= 0) & (got <= 1))
    assert np.mean(np.abs(got - want)) < 0.2
    assert np.corrcoef(got, want)[0, 1] > 0.8


def test_the_marker_pitch_is_measured_once_per_reference(box_edge_slide, monkeypatch):
    """Each frame's track holds a fresh copy of the reference; the pitch is not re-measured."""
    import tacdex.perception.slip as slip_module
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.slip import SlipConfig

    calls = []
    real = slip_module.grid_pitch_px
    monkeypatch.setattr(slip_module, "grid_pitch_px", lambda p: calls.append(1) or real(p))
    _, frames = box_edge_slide
    est = OpenCVEstimator(slip=SlipConfig(network="markers"))
    est.reset()
    for f in frames[:10]:
        est.estimate(f)
    assert len(calls) == 1
