"""ONNX export: the written graph is valid ONNX and gives the torch model's outputs."""

from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from tacdex.perception.cnn.checkpoint import save_checkpoint
from tacdex.perception.cnn.models import ContactCNN, SlipCNN


@pytest.mark.parametrize("cls", [ContactCNN, SlipCNN])
def test_onnx_export_matches_torch(tmp_path, cls):
    from tacdex.perception.cnn.onnx_export import export_onnx

    torch.manual_seed(0)
    ckpt = save_checkpoint(cls().eval(), tmp_path / "m.pt")
    path = export_onnx(ckpt, tmp_path / "m.onnx")
    onnx.checker.check_model(onnx.load(str(path)))
    x = torch.randn(3, cls.channels, cls.size, cls.size)
    from tacdex.perception.cnn.checkpoint import load_checkpoint

    model, _ = load_checkpoint(ckpt)
    with torch.inference_mode():
        want = model(x).numpy()
    got = ort.InferenceSession(str(path)).run(None, {"input": x.numpy()})[0]
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
