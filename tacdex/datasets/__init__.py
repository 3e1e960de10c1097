"""tacdex.datasets: HDF5 shards, generation (local pool or Ray), verification, offline
processing and a torch Dataset.

Public API: :class:`GeneratorConfig`, :func:`generate_dataset`, :func:`generate_shard`,
:func:`verify_dataset`, :func:`dataset_info`, :func:`process_dataset` and
:class:`TactileDataset` (imported lazily: torch loads only when it is used).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "GeneratorConfig": "tacdex.datasets.config",
    "generate_dataset": "tacdex.datasets.generate",
    "generate_shard": "tacdex.datasets.generate",
    "verify_dataset": "tacdex.datasets.verify",
    "dataset_info": "tacdex.datasets.info",
    "process_dataset": "tacdex.datasets.process",
    "TactileDataset": "tacdex.datasets.loader",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'tacdex.datasets' has no attribute {name!r}")
