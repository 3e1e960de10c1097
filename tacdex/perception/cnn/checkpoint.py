"""Plain-tensor checkpoints: loading a file from someone else never runs code.

A checkpoint holds the model's ``state_dict`` (tensors only) and a JSON metadata string
(model kind, format version, constructor arguments, preprocessing sizes, training
figures). With ``safetensors`` installed it is a ``.safetensors``-format file; otherwise a
``torch.save`` of ``{"tensors": {...}, "metadata": "<json>"}`` read back with
``torch.load(weights_only=True)``, which refuses pickled objects. Files are written to a
temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn.layout import CHECKPOINT_VERSION, FORMAT
from tacdex.perception.cnn.models import MODEL_KINDS

_SAFETENSORS_MAGIC_MAX = 100_000_000


def _have_safetensors() -> bool:
    try:
        import safetensors.torch  # noqa: F401
    except ImportError:
        return False
    return True


def save_checkpoint(
    model: nn.Module, path: str | os.PathLike, extra: dict[str, Any] | None = None
) -> Path:
    """Write ``model``'s weights and metadata to ``path`` (atomically); returns the path."""
    kind = getattr(model, "kind", None)
    if kind not in MODEL_KINDS:
        raise InputError(f"cannot checkpoint a model of unknown kind {kind!r}")
    meta = {
        "format": FORMAT,
        "version": CHECKPOINT_VERSION,
        "kind": kind,
        "config": getattr(model, "config", {}),
        "input": {"channels": int(model.channels), "size": int(model.size)},
        **(extra or {}),
    }
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in model.state_dict().items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    text = json.dumps(meta, sort_keys=True)
    if _have_safetensors():
        from safetensors.torch import save_file

        save_file(tensors, str(tmp), metadata={"tacdex": text})
    else:
        torch.save({"tensors": tensors, "metadata": text}, tmp)
    os.replace(tmp, path)
    return path


def _read(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    head = path.read_bytes()[:8] if path.stat().st_size >= 8 else b""
    if not head:
        raise InputError(f"checkpoint file is empty or truncated: {path}")
    if head[:2] == b"PK":  # a torch.save zip archive
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise InputError(
                f"{path} is not a plain-tensor tacdex checkpoint (torch.load with "
                f"weights_only=True refused it: {type(exc).__name__}: {exc})"
            ) from None
        if not isinstance(data, dict) or "tensors" not in data or "metadata" not in data:
            raise InputError(f"{path} is not a tacdex checkpoint (no tensors/metadata entries)")
        tensors, text = data["tensors"], data["metadata"]
    else:
        n = int.from_bytes(head, "little")
        if not 0 < n < _SAFETENSORS_MAGIC_MAX or not _have_safetensors():
            raise InputError(
                f"{path} is neither a torch zip checkpoint nor a safetensors file "
                "(or safetensors is not installed)"
            )
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as f:
            text = (f.metadata() or {}).get("tacdex")
            tensors = {k: f.get_tensor(k) for k in f.keys()}
        if text is None:
            raise InputError(f"{path} is a safetensors file without tacdex metadata")
    if not isinstance(text, str):
        raise InputError(f"{path}: checkpoint metadata is not a JSON string")
    if not isinstance(tensors, dict) or not all(
        isinstance(v, torch.Tensor) for v in tensors.values()
    ):
        raise InputError(f"{path}: checkpoint entries must all be tensors")
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: checkpoint metadata is not valid JSON ({exc})") from None
    return tensors, meta


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON metadata of a checkpoint (no model is built)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"checkpoint not found: {p}")
    return _read(p)[1]


def load_checkpoint(
    path: str | os.PathLike, kind: str | None = None
) -> tuple[nn.Module, dict[str, Any]]:
    """Build the model stored in ``path`` (eval mode) and return it with its metadata.

    Args:
        path: checkpoint file.
        kind: expected model kind (``contact`` or ``slip``); a checkpoint of the other kind
            is an error.

    Raises:
        InputError: missing file, not a plain-tensor checkpoint, wrong kind or version,
            weights that do not fit the model.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"checkpoint not found: {p}")
    tensors, meta = _read(p)
    if meta.get("format") != FORMAT:
        raise InputError(f"{p}: not a tacdex CNN checkpoint (format {meta.get('format')!r})")
    if meta.get("version") != CHECKPOINT_VERSION:
        raise InputError(
            f"{p}: checkpoint version {meta.get('version')!r} is not supported by this tacdex "
            f"(expects version {CHECKPOINT_VERSION}); retrain with `tacdex train`"
        )
    found = meta.get("kind")
    if found not in MODEL_KINDS:
        raise InputError(f"{p}: unknown model kind {found!r}")
    if kind is not None and found != kind:
        raise InputError(f"{p}: expected a {kind!r} model checkpoint, got a {found!r} model")
    config = meta.get("config") or {}
    if not isinstance(config, dict) or not all(isinstance(v, int) for v in config.values()):
        raise InputError(f"{p}: bad model config {config!r}")
    try:
        model = MODEL_KINDS[found](**config)
    except (TypeError, ConfigError) as exc:  # a configuration of another tacdex version
        raise InputError(
            f"{p}: the {found} model cannot be built with configuration {config!r} ({exc}); "
            "the checkpoint was written by another tacdex version"
        ) from None
    try:
        model.load_state_dict(tensors, strict=True)
    except RuntimeError as exc:
        raise InputError(f"{p}: weights do not fit the {found} model: {exc}") from None
    model.eval()
    return model, meta
