"""LMS: the shipped classifier file, its agreement with MIQP on held-out states, one QP."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tacdex.control.pusher_slider.fom import default_family
from tacdex.control.pusher_slider.lms import (
    SHIPPED_MODEL,
    LMSController,
    LMSModel,
    features,
    mirror_modes,
    nearest_member,
    train_classifier,
)
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, STICK, UP, MPCConfig
from tacdex.control.pusher_slider.trajectories import make_reference
from tacdex.errors import InputError


def test_shipped_model_is_small_plain_tensors() -> None:
    assert SHIPPED_MODEL.is_file()
    assert SHIPPED_MODEL.stat().st_size < 1_000_000
    state = torch.load(SHIPPED_MODEL, map_location="cpu", weights_only=True)
    assert {"layers", "family", "heldout_x", "heldout_y", "meta_json"} <= set(state)
    m = LMSModel.load()
    assert m.family.shape == (m.n_classes, 35)
    assert np.array_equal(m.family[:3], default_family(35))


def test_numpy_inference_equals_torch() -> None:
    m = LMSModel.load()
    layers = []
    for i, (W, b) in enumerate(m.weights):
        lin = torch.nn.Linear(W.shape[1], W.shape[0], dtype=torch.float64)
        with torch.no_grad():
            lin.weight.copy_(torch.tensor(W))
            lin.bias.copy_(torch.tensor(b))
        layers.append(lin)
        if i < len(m.weights) - 1:
            layers.append(torch.nn.Tanh())
    net = torch.nn.Sequential(*layers)
    x = np.random.default_rng(0).normal(size=(16, 5))
    with torch.no_grad():
        ref = net(torch.tensor(x)).numpy()
    np.testing.assert_allclose(m.logits(x), ref, atol=1e-12)


def test_lms_reproduces_miqp_schedules_on_heldout_states() -> None:
    """The held-out states were labelled by the MIQP at training time (never trained on)."""
    m = LMSModel.load()
    assert m.heldout_y.size >= 50
    acc = m.heldout_accuracy()
    assert acc == pytest.approx(m.meta["heldout_accuracy"])
    majority = np.bincount(m.heldout_y).max() / m.heldout_y.size
    assert acc >= 0.75
    assert acc > majority  # better than always answering the most common schedule


def test_mirror_symmetry_helpers() -> None:
    f, mir = features(np.array([0.001, 0.002, 0.03, -0.004]), -5.0)
    assert mir
    np.testing.assert_allclose(f[:4] * [0.01, 0.01, 0.1, 0.01], [0.001, -0.002, -0.03, 0.004])
    s = np.array([UP, DOWN, STICK])
    assert np.array_equal(mirror_modes(s), [DOWN, UP, STICK])
    fam = default_family(5)
    assert nearest_member(fam, np.array([UP, UP, UP, STICK, STICK])) == 1
    assert nearest_member(fam, np.array([STICK, DOWN, STICK, STICK, STICK])) == 0


def test_training_separates_a_simple_rule() -> None:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 5))
    y = (X[:, 1] > 0).astype(np.int64) + (X[:, 1] > 1).astype(np.int64)
    w = train_classifier(X, y, 3, epochs=150, seed=0)
    m = LMSModel(w, default_family(4), {}, X, y)
    assert m.heldout_accuracy() > 0.95
    w2 = train_classifier(X, y, 3, epochs=150, seed=0)
    for (a, b), (c, d) in zip(w, w2, strict=True):  # deterministic for a seed
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)


def test_lms_controller_solves_one_qp(tmp_path) -> None:
    pm = PusherSliderModel()
    cfg = MPCConfig()
    ref = make_reference("eight", pm, duration_s=1.0)
    ctrl = LMSController(pm, cfg, ref)
    x = pm.state_from_error(np.array([0.001, 0.003, 0.03, 0.0]), ref.x[0])
    st = ctrl.step(0, x)
    assert st.schedule.shape == (35,)
    assert st.info["status"].startswith("solved")
    with pytest.raises(Exception, match="horizon"):
        LMSController(pm, cfg.with_(horizon=10), make_reference("line", pm, horizon=10))
    with pytest.raises(InputError):
        LMSModel.load(tmp_path / "missing.pt")
