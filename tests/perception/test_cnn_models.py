"""CNN models and checkpoints: shapes, dtypes, input checks, plain tensors, kinds, versions."""

from __future__ import annotations

import json
import pickle

import pytest
import torch

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn import checkpoint
from tacdex.perception.cnn.checkpoint import load_checkpoint, read_metadata, save_checkpoint
from tacdex.perception.cnn.models import (
    CONTACT_OUTPUTS,
    SLIP_CLASSES,
    ContactCNN,
    SlipCNN,
    build_model,
    n_parameters,
)
from tacdex.perception.cnn.preprocess import SLIP_CHANNELS, SLIP_FLOW_INPUT_CHANNELS


@pytest.mark.parametrize(
    ("cls", "outputs"), [(ContactCNN, CONTACT_OUTPUTS), (SlipCNN, SLIP_CLASSES)]
)
def test_shapes_dtypes_and_size(cls, outputs):
    torch.manual_seed(0)
    model = cls().eval()
    x = torch.zeros(3, cls.channels, cls.size, cls.size)
    with torch.inference_mode():
        y = model(x)
    assert y.shape == (3, outputs) and y.dtype == torch.float32
    assert 100_000 <= n_parameters(model) <= 600_000  # "a few hundred thousand"
    with torch.inference_mode():  # float64 input is accepted and computed in float32
        assert model(x.double()).dtype == torch.float32


@pytest.mark.parametrize("cls", [ContactCNN, SlipCNN])
def test_bad_tensor_input(cls):
    model = cls().eval()
    c, s = cls.channels, cls.size
    with pytest.raises(InputError, match=rf"\(B, {c}, {s}, {s}\)"):
        model(torch.zeros(1, c + 1, s, s))
    with pytest.raises(InputError, match=rf"\(B, {c}, {s}, {s}\)"):
        model(torch.zeros(1, c, s // 2, s))
    with pytest.raises(InputError, match=rf"\(B, {c}, {s}, {s}\)"):
        model(torch.zeros(c, s, s))
    bad = torch.zeros(1, c, s, s)
    bad[0, 0, 3, 3] = float("nan")
    with pytest.raises(InputError, match="non-finite"):
        model(bad)
    with pytest.raises(InputError, match="float"):
        model(torch.zeros(1, c, s, s, dtype=torch.int64))
    with pytest.raises(ConfigError, match="kind"):
        build_model("segmentation")


def test_checkpoint_round_trip_is_plain_tensors(tmp_path):
    torch.manual_seed(1)
    model = SlipCNN().eval()
    path = save_checkpoint(model, tmp_path / "slip.pt", extra={"note": "x"})
    raw = torch.load(path, weights_only=True)  # plain tensors + a JSON string only
    assert set(raw) == {"tensors", "metadata"}
    assert all(isinstance(v, torch.Tensor) for v in raw["tensors"].values())
    assert json.loads(raw["metadata"])["kind"] == "slip"
    loaded, meta = load_checkpoint(path, "slip")
    assert meta["note"] == "x" and meta["version"] == checkpoint.CHECKPOINT_VERSION
    x = torch.randn(2, SlipCNN.channels, SlipCNN.size, SlipCNN.size)
    with torch.inference_mode():
        assert torch.equal(loaded(x), model(x))
    assert not list(tmp_path.glob("*.tmp"))


class _Payload:
    """Unpickling this would run code (os.system); weights_only loading must refuse it."""

    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > /dev/null",))


def test_checkpoint_with_code_is_refused(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"tensors": {}, "metadata": "{}", "payload": _Payload()}, path)
    with pytest.raises(InputError, match="weights_only"):
        load_checkpoint(path)
    plain = tmp_path / "pickle.pt"
    plain.write_bytes(pickle.dumps({"a": 1}))
    with pytest.raises(InputError):
        load_checkpoint(plain)


def test_checkpoint_kind_version_and_damage(tmp_path, monkeypatch):
    path = save_checkpoint(ContactCNN(), tmp_path / "contact.pt")
    with pytest.raises(InputError, match="expected a 'slip' model checkpoint, got a 'contact'"):
        load_checkpoint(path, "slip")
    monkeypatch.setattr(checkpoint, "CHECKPOINT_VERSION", checkpoint.CHECKPOINT_VERSION + 1)
    with pytest.raises(InputError, match="version 1 is not supported"):
        load_checkpoint(path, "contact")
    monkeypatch.undo()
    assert read_metadata(path)["kind"] == "contact"
    data = torch.load(path, weights_only=True)
    meta = json.loads(data["metadata"])
    meta["config"] = {"width": 8}  # weights of another width
    torch.save({"tensors": data["tensors"], "metadata": json.dumps(meta)}, tmp_path / "w.pt")
    with pytest.raises(InputError, match="do not fit"):
        load_checkpoint(tmp_path / "w.pt")
    for config in ({"width": 16, "depth": 3}, {"width": 16, "shape": 9}):  # another version's
        meta["config"] = config
        torch.save({"tensors": data["tensors"], "metadata": json.dumps(meta)}, tmp_path / "c.pt")
        with pytest.raises(InputError, match="another tacdex version"):
            load_checkpoint(tmp_path / "c.pt")
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        load_checkpoint(tmp_path / "empty.pt")
    with pytest.raises(InputError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")


def test_slip_checkpoints_with_and_without_the_flow_channels(tmp_path):
    """A marker-flow slip model round-trips; one saved before the option (no ``flow`` in its
    config) loads as the image-channel model it is."""
    torch.manual_seed(2)
    flow = SlipCNN(flow=1).eval()
    assert flow.channels == SLIP_FLOW_INPUT_CHANNELS > SlipCNN().channels == SLIP_CHANNELS
    loaded, meta = load_checkpoint(save_checkpoint(flow, tmp_path / "flow.pt"), "slip")
    assert loaded.flow and meta["input"]["channels"] == SLIP_FLOW_INPUT_CHANNELS
    x = torch.randn(2, SLIP_FLOW_INPUT_CHANNELS, SlipCNN.size, SlipCNN.size)
    with torch.inference_mode():
        assert torch.equal(loaded(x), flow(x))
    with pytest.raises(InputError, match=rf"\(B, {SLIP_FLOW_INPUT_CHANNELS}, "):
        loaded(x[:, :SLIP_CHANNELS])
    old = SlipCNN().eval()
    old.config = {k: v for k, v in old.config.items() if k != "flow"}  # as written then
    loaded, meta = load_checkpoint(save_checkpoint(old, tmp_path / "old.pt"), "slip")
    assert not loaded.flow and meta["input"]["channels"] == SLIP_CHANNELS
    with pytest.raises(ConfigError, match="flow"):
        SlipCNN(flow=2)
