"""The contact model's shape output: a fitted row that types point against patch contacts."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tacdex.errors import ConfigError
from tacdex.perception.cnn.checkpoint import load_checkpoint, save_checkpoint
from tacdex.perception.cnn.estimator import SHIPPED, CNNEstimator
from tacdex.perception.cnn.layout import CONTACT_OUTPUTS, shape_logit, split_contact
from tacdex.perception.cnn.models import ContactCNN
from tacdex.perception.cnn.shape_fit import fit_logistic, with_shape_row
from tacdex.perception.contact import CONTACT_TYPES


def _model(seed: int = 0) -> ContactCNN:
    torch.manual_seed(seed)
    return ContactCNN(width=4, hidden=8).eval()


def test_the_shape_row_leaves_every_other_output_as_it_was(tmp_path):
    base = _model()
    x = torch.randn(5, 4, 80, 80, generator=torch.Generator().manual_seed(1))
    w, b = np.linspace(-1.0, 1.0, 8), 0.25
    shaped = with_shape_row(base, w, b)
    with torch.no_grad():
        want, got, h = base(x), shaped(x), base.hidden(x)
    assert got.shape == (5, CONTACT_OUTPUTS + 1) and shaped.config["shape"] == 1
    torch.testing.assert_close(got[:, :CONTACT_OUTPUTS], want, rtol=0, atol=0)
    torch.testing.assert_close(got[:, -1], h @ torch.tensor(w, dtype=h.dtype) + b)
    # fields read as before; the extra column is the shape logit, absent from a plain model
    for a, c in zip(split_contact(got.numpy()), split_contact(want.numpy()), strict=True):
        np.testing.assert_array_equal(a, c)
    np.testing.assert_array_equal(shape_logit(got.numpy()), got[:, -1].numpy())
    assert shape_logit(want.numpy()) is None
    # a checkpoint round trip keeps it; refitting replaces the row rather than adding one
    path = save_checkpoint(shaped, tmp_path / "c.pt")
    loaded, meta = load_checkpoint(path, "contact")
    assert meta["config"]["shape"] == 1
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), got)
    again = with_shape_row(loaded, -w, 0.0)
    with torch.no_grad():
        torch.testing.assert_close(again(x)[:, :CONTACT_OUTPUTS], want, rtol=0, atol=0)
        torch.testing.assert_close(again(x)[:, -1], -(h @ torch.tensor(w, dtype=h.dtype)))
    # a plain checkpoint keeps its configuration (no shape key) and 21 outputs
    assert "shape" not in base.config
    with pytest.raises(ConfigError, match="shape"):
        ContactCNN(shape=2)


def test_the_logistic_fit_is_at_its_optimum():
    """The folded weights satisfy the first-order conditions of the standardised,
    L2-penalised cross-entropy (an independent check of the fit and of the folding)."""
    rng = np.random.default_rng(3)
    n = 400
    y = (rng.random(n) < 0.4).astype(np.int64)
    h = rng.normal(size=(n, 5)) * [1.0, 3.0, 0.2, 1.0, 5.0] + [2.0, -1.0, 0.0, 4.0, 1.0]
    h[:, 0] += 1.5 * y  # two informative columns, overlapping classes
    h[:, 2] -= 0.3 * y
    l2 = 1e-2
    w, b = fit_logistic(h, y, l2)
    mu, sd = h.mean(axis=0), h.std(axis=0) + 1e-6
    xs, ws = (h - mu) / sd, w * sd  # the standardised problem's variables
    bs = b + float(mu @ w)
    z = xs @ ws + bs
    np.testing.assert_allclose(z, h @ w + b, atol=1e-9)
    r = 1.0 / (1.0 + np.exp(-z)) - y
    np.testing.assert_allclose(xs.T @ r / n + 2 * l2 * ws, 0.0, atol=1e-6)
    assert abs(r.mean()) < 1e-6
    assert np.mean((z > 0) == (y == 1)) > 0.75  # the informative columns carry it
    w32, b32 = fit_logistic(h.astype(np.float32), y, l2)  # any float features
    np.testing.assert_allclose(h @ w32 + b32, h @ w + b, atol=1e-3)
    with pytest.raises(ConfigError, match="labels"):
        fit_logistic(h, np.zeros(n, np.int64))


@pytest.mark.parametrize(("logit", "want"), [(3.0, "point"), (-3.0, "patch")])
def test_the_shape_output_types_contacts_that_are_not_lines(logit, want):
    est = CNNEstimator(temporal=False)
    row = np.zeros(CONTACT_OUTPUTS + 1, np.float32)
    row[0] = 5.0  # present
    nt = len(CONTACT_TYPES)
    for top in ("point", "patch"):  # whichever of the two the type logits favour
        row[1 : 1 + nt] = 0.0
        row[1 + CONTACT_TYPES.index(top)] = 4.0
        row[-1] = logit
        assert est.decode_contact(row, (320, 427), 0.1).type == want
    row[1 : 1 + nt] = 0.0
    row[1 + CONTACT_TYPES.index("line")] = 4.0  # a line stays a line
    assert est.decode_contact(row, (320, 427), 0.1).type == "line"
    row[0] = -50.0  # and no contact stays none
    assert est.decode_contact(row, (320, 427), 0.1).type == "none"


def test_shipped_contact_model_types_spheres_as_points_and_faces_as_patches():
    """Against the simulator's truth: a sphere pressed in is a point contact, a face-on box
    a patch, on the frames the shipped model does not read as lines."""
    from tacdex.perception.scenarios import EvalCase
    from tacdex.sim.config import ImageOptions, gelslim3
    from tacdex.sim.scripted import ScriptedPress, render_scripted

    meta = load_checkpoint(SHIPPED["contact"], "contact")[1]
    assert meta["config"].get("shape") == 1 and "shape_fit" in meta
    est = CNNEstimator(temporal=False)
    cases = {
        "point": ScriptedPress(object="sphere", size_mm=(20.0,), press_m=0.6e-3, frames=10),
        "patch": ScriptedPress(
            object="box",
            size_mm=(10.0, 12.0, 15.0),
            rpy_rad=(0.0, 0.0, 0.4),
            press_m=0.35e-3,
            slide_m=(1e-3, 0.0),
            frames=10,
        ),
    }
    for want, sc in cases.items():
        case = EvalCase(sc, gelslim3(), ImageOptions(noise_std=2.0), seed=4)
        frames = render_scripted(case.scenario, case.sensor, case.options, seed=case.seed)
        types = [est.estimate(f).contact.type for f in frames if f.contact_mask.any()]
        assert len(types) >= 8
        assert types.count(want) >= 0.8 * len(types), (want, types)


def test_the_fit_command_refuses_bad_arguments_before_rendering(tmp_path, capsys):
    from tacdex.perception.cnn.models import SlipCNN
    from tacdex.perception.cnn.shape_fit import main

    slip = save_checkpoint(SlipCNN(width=4, hidden=8), tmp_path / "slip.pt")
    out = tmp_path / "out.pt"
    for argv, said in (
        (["--contact", str(tmp_path / "none.pt")], "not found"),
        (["--contact", str(slip)], "expected a 'contact' model"),
        (["--l2", "-1"], "--l2"),
        (["--seeds", "x"], "seed"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main([*argv, "--out", str(out)])
        assert exit_info.value.code == 2
        assert said in capsys.readouterr().err
    assert not out.exists()
