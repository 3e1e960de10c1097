"""On-disk cache of the ONNX graphs exported from CNN checkpoints.

Exporting a checkpoint to ONNX (:func:`tacdex.perception.cnn.runtime.onnx_bytes`) needs
torch and the ``onnx`` package, which take most of a CNN estimator's start-up (about 2.5 s
of imports on this project's 2-core host, against a few ms to open an ONNX Runtime session).
The first build of a model exports it as before and keeps the graph here; later builds of
the same checkpoint, in any process, read it back and need neither torch nor ``onnx``.

An entry is keyed by the SHA-256 of the checkpoint file's bytes, the installed torch release
(which exporter made it) and :data:`EXPORT_VERSION` (how this package exports), so a graph
is only ever read for the exact weights it was exported from: a retrained or edited
checkpoint, another torch, or a change of the export, is a new entry. Each entry is the
graph (``KEY.onnx``) and a description of the model (``KEY.json``: kind, input channels
and size, marker flow, the checkpoint's metadata), each written under a temporary name and
renamed, the description last, so a reader sees whole entries or none; an unreadable or
inconsistent entry is ignored and written anew. The :data:`MAX_ENTRIES` most recently
used entries are kept.

Where: ``$TACDEX_CACHE_DIR/onnx`` when that variable is set (an empty value turns the
cache off), else ``$XDG_CACHE_HOME/tacdex/onnx``, else ``~/.cache/tacdex/onnx``. A folder
that cannot be written only costs the export at each start.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from tacdex.perception.cnn.layout import CHECKPOINT_VERSION, FORMAT

#: how this package exports a model (the wrapper, opset, axes); bump when that changes
EXPORT_VERSION = 1
#: the environment variable naming the cache's parent folder ("" disables the cache)
CACHE_ENV = "TACDEX_CACHE_DIR"
#: entries kept (about 1.6 MB for the shipped pair); the least recently used go first
MAX_ENTRIES = 32


@dataclass(frozen=True)
class ModelInfo:
    """What the estimator needs to know of a model without building it.

    Attributes:
        kind: ``contact`` or ``slip``.
        channels, size: the input's channels and canvas side, (B, channels, size, size).
        flow: whether a slip model reads the tracked markers' flow channels.
        meta: the checkpoint's JSON metadata (kind, version, config, training figures).
    """

    kind: str
    channels: int
    size: int
    flow: bool = False
    meta: dict[str, Any] = field(default_factory=dict)


def cache_dir() -> Path | None:
    """The folder of the cached graphs, or None when the cache is turned off."""
    root = os.environ.get(CACHE_ENV)
    if root is not None:
        return Path(root) / "onnx" if root.strip() else None
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "tacdex" / "onnx"


def _torch_release() -> str:
    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return "none"


def checkpoint_key(checkpoint: str | os.PathLike) -> str:
    """The cache key of a checkpoint file: its bytes, the torch release, the export."""
    h = hashlib.sha256()
    with open(checkpoint, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    h.update(f"|torch {_torch_release()}|export {EXPORT_VERSION}".encode())
    return h.hexdigest()[:32]


def read(checkpoint: str | os.PathLike, kind: str) -> tuple[bytes, ModelInfo] | None:
    """The cached graph of ``checkpoint`` and its model's description, or None (not
    cached, cache off, an unreadable entry, a model of another ``kind``, or a checkpoint
    format this tacdex does not read)."""
    folder = cache_dir()
    if folder is None:
        return None
    try:
        key = checkpoint_key(checkpoint)
        info = json.loads((folder / f"{key}.json").read_text())
        graph = (folder / f"{key}.onnx").read_bytes()
        model = ModelInfo(
            kind=str(info["kind"]),
            channels=int(info["channels"]),
            size=int(info["size"]),
            flow=bool(info["flow"]),
            meta=dict(info["meta"]),
        )
        if info.get("onnx_bytes") != len(graph):
            return None  # a graph of another entry, or cut short
        if model.meta.get("format") != FORMAT or model.meta.get("version") != CHECKPOINT_VERSION:
            return None  # a checkpoint this tacdex refuses: loading it says why
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if model.kind != kind:
        return None
    with contextlib.suppress(OSError):  # recently used: kept the longest
        os.utime(folder / f"{key}.json")
    return graph, model


def write(checkpoint: str | os.PathLike, graph: bytes, info: ModelInfo) -> Path | None:
    """Keep ``graph`` (exported from ``checkpoint``) and ``info``; returns the graph's path,
    or None when the cache is off or its folder cannot be written."""
    folder = cache_dir()
    if folder is None:
        return None
    try:
        key = checkpoint_key(checkpoint)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{key}.onnx"
        text = json.dumps({**asdict(info), "onnx_bytes": len(graph)}, sort_keys=True)
        _write_atomic(path, graph)
        _write_atomic(folder / f"{key}.json", text.encode())  # last: the entry is whole
        _prune(folder, MAX_ENTRIES)
    except OSError:
        return None
    return path


def _prune(folder: Path, keep: int) -> None:
    """Remove all but the ``keep`` most recently used entries."""

    def used(p: Path) -> float:
        try:
            return p.stat().st_mtime
        except OSError:  # removed meanwhile by another process
            return 0.0

    entries = sorted(folder.glob("*.json"), key=used, reverse=True)
    for stem in (p.stem for p in entries[keep:]):
        for suffix in (".json", ".onnx"):
            with contextlib.suppress(FileNotFoundError):
                (folder / f"{stem}{suffix}").unlink()


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
