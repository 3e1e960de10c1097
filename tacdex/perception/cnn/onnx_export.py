"""ONNX export of a CNN checkpoint (the graph :mod:`tacdex.perception.cnn.runtime` runs).

>>> export_onnx("tacdex/perception/cnn/weights/contact.pt", "contact.onnx")

The graph takes the preprocessed input (``preprocess.contact_input`` / ``slip_input``)
with a dynamic batch axis and returns the raw outputs, like the torch model.
"""

from __future__ import annotations

import os
from pathlib import Path

from tacdex.perception.cnn.checkpoint import load_checkpoint
from tacdex.perception.cnn.runtime import onnx_bytes


def export_onnx(checkpoint: str | os.PathLike, path: str | os.PathLike, opset: int = 17) -> Path:
    """Export the model of ``checkpoint`` to ONNX at ``path`` (written atomically)."""
    model, _ = load_checkpoint(checkpoint)
    out = Path(path)
    tmp = out.with_name(out.name + ".tmp.onnx")
    tmp.write_bytes(onnx_bytes(model, opset))
    os.replace(tmp, out)
    return out
