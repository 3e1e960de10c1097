"""Optional ONNX export of a CNN checkpoint (needs the ``onnx`` package for torch's exporter).

>>> export_onnx("tacdex/perception/cnn/weights/contact.pt", "contact.onnx")

The graph takes the preprocessed input (``preprocess.contact_input`` / ``slip_input``)
with a dynamic batch axis and returns the raw outputs, like the torch model.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from tacdex.perception.cnn.checkpoint import load_checkpoint


def export_onnx(checkpoint: str | os.PathLike, path: str | os.PathLike, opset: int = 17) -> Path:
    """Export the model of ``checkpoint`` to ONNX at ``path`` (written atomically)."""
    model, _ = load_checkpoint(checkpoint)
    x = torch.zeros(1, model.channels, model.size, model.size)
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp.onnx")

    class _Plain(torch.nn.Module):  # the input checks are Python-side, not graph ops
        def __init__(self, inner: torch.nn.Module) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, t: torch.Tensor) -> torch.Tensor:
            return self.inner.head_forward(t)

    torch.onnx.export(
        _Plain(model),
        (x,),
        str(tmp),
        input_names=["input"],
        output_names=["output"],
        dynamic_axes={"input": {0: "batch"}, "output": {0: "batch"}},
        opset_version=opset,
        dynamo=False,
    )
    os.replace(tmp, out)
    return out
