"""The dataset manifest: one JSON file listing every shard with its frame count and sha256.

The manifest is written (atomically) when every shard of a generation run is complete; a
dataset without a manifest is unfinished. :func:`load_manifest` validates its structure.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tacdex.datasets.schema import DATASET_FORMAT, MANIFEST_FILE, SCHEMA_VERSION
from tacdex.datasets.shard import atomic_write_text
from tacdex.errors import DatasetError

#: Fields each shard entry of the manifest holds.
SHARD_FIELDS: tuple[str, ...] = (
    "file",
    "index",
    "first_episode",
    "n_episodes",
    "n_frames",
    "bytes",
    "sha256",
)


def sha256_file(path: str | os.PathLike, block_bytes: int = 1 << 20) -> str:
    """Hex sha256 digest of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(block_bytes):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(
    folder: str | os.PathLike, config: Mapping[str, Any], shards: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """Write ``manifest.json`` into ``folder`` (atomically) and return its content.

    Args:
        folder: the dataset folder.
        config: the generator config (JSON-serialisable).
        shards: one entry per shard with the fields of :data:`SHARD_FIELDS`.
    """
    entries = []
    for shard in sorted(shards, key=lambda s: int(s["index"])):
        entries.append({k: shard[k] for k in SHARD_FIELDS})
    manifest = {
        "format": DATASET_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "config": dict(config),
        "n_shards": len(entries),
        "n_episodes": sum(int(s["n_episodes"]) for s in entries),
        "n_frames": sum(int(s["n_frames"]) for s in entries),
        "shards": entries,
    }
    atomic_write_text(Path(folder) / MANIFEST_FILE, json.dumps(manifest, indent=1) + "\n")
    return manifest


def load_manifest(folder: str | os.PathLike) -> dict[str, Any]:
    """Read and structurally validate ``manifest.json`` of a dataset folder.

    Raises:
        DatasetError: the manifest is missing, not JSON, of another format / schema
            version, or its entries are malformed.
    """
    path = Path(folder) / MANIFEST_FILE
    if not path.is_file():
        raise DatasetError(
            "no manifest.json (not a dataset, or generation unfinished)", path=folder
        )
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"manifest is not valid JSON ({exc})", path=path) from None
    if not isinstance(manifest, dict) or manifest.get("format") != DATASET_FORMAT:
        raise DatasetError(f"manifest format is not {DATASET_FORMAT!r}", path=path)
    if manifest.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(
            f"schema_version {manifest.get('schema_version')!r} is not {SCHEMA_VERSION}", path=path
        )
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise DatasetError("manifest has no shard list", path=path)
    for i, entry in enumerate(shards):
        if not isinstance(entry, dict) or any(k not in entry for k in SHARD_FIELDS):
            raise DatasetError(f"manifest shard entry {i} lacks fields {SHARD_FIELDS}", path=path)
        name = entry["file"]
        if not isinstance(name, str) or Path(name).name != name or name.startswith("."):
            raise DatasetError(f"manifest shard entry {i} has a bad file name {name!r}", path=path)
    return manifest
