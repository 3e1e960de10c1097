"""Dataset verification: find missing, truncated or damaged shards and manifest mismatches.

:func:`verify_dataset` returns a list of :class:`Problem` (empty when the dataset is sound);
each names the file and what is wrong with it. Verification reads shards with h5py only and
never executes anything from the dataset.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacdex.datasets.manifest import load_manifest, sha256_file
from tacdex.datasets.schema import (
    DATASET_FILE,
    DATASET_FORMAT,
    EPISODE_KEYS,
    FRAME_DTYPES,
    FRAME_KEYS,
)
from tacdex.datasets.shard import TMP_MARKER, ShardReader
from tacdex.errors import DatasetError


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: the file concerned and a description."""

    file: str
    problem: str

    def __str__(self) -> str:
        return f"{self.file}: {self.problem}"


def _check_shard_content(path: Path, entry: dict) -> list[str]:
    """Structural checks of one shard against its manifest entry; returns problems."""
    out: list[str] = []
    reader = ShardReader(path)
    try:
        attrs = reader.attrs
        n = int(attrs.get("n_frames", -1))
        if n != entry["n_frames"]:
            out.append(f"holds {n} frames, manifest says {entry['n_frames']}")
        if int(attrs.get("n_episodes", -1)) != entry["n_episodes"]:
            out.append(
                f"holds {attrs.get('n_episodes')} episodes, manifest says {entry['n_episodes']}"
            )
        if int(attrs.get("first_episode", -1)) != entry["first_episode"]:
            out.append(
                f"first episode {attrs.get('first_episode')}, "
                f"manifest says {entry['first_episode']}"
            )
        frames = reader.file["frames"]
        for key in FRAME_KEYS:
            if key not in frames:
                out.append(f"missing frame array {key!r}")
            elif frames[key].shape[0] != n:
                out.append(f"frame array {key!r} has {frames[key].shape[0]} rows, expected {n}")
            elif frames[key].dtype != FRAME_DTYPES[key]:
                out.append(f"frame array {key!r} has dtype {frames[key].dtype}")
        episodes = reader.file["episodes"]
        for key in EPISODE_KEYS:
            if key not in episodes:
                out.append(f"missing episode array {key!r}")
            elif episodes[key].shape[0] != entry["n_episodes"]:
                out.append(f"episode array {key!r} has {episodes[key].shape[0]} rows")
        if out:
            return out
        start, length = episodes["start"][()], episodes["length"][()]
        expected_start = np.concatenate([[0], np.cumsum(length)[:-1]])
        if not np.array_equal(start, expected_start) or int(length.sum()) != n:
            out.append("episode index (start/length) does not tile the frames")
        else:
            ep = frames["episode"][()]
            want = np.repeat(np.arange(len(length)) + entry["first_episode"], length)
            if not np.array_equal(ep, want):
                out.append("per-frame episode numbers disagree with the episode index")
    except DatasetError as exc:
        out.append(str(exc).removeprefix(f"{path}: "))
    except (OSError, KeyError, ValueError, RuntimeError) as exc:
        out.append(f"unreadable ({type(exc).__name__}: {exc})")
    finally:
        reader.close()
    return out


def verify_dataset(folder: str | os.PathLike, *, checksums: bool = True) -> list[Problem]:
    """Check a dataset folder against its manifest.

    Args:
        folder: the dataset folder.
        checksums: also compare each shard's sha256 with the manifest (reads every byte).

    Returns:
        The problems found, empty when the dataset is sound.
    """
    root = Path(folder)
    if not root.is_dir():
        return [Problem(str(root), "no such dataset folder")]
    problems: list[Problem] = []
    marker = root / DATASET_FILE
    try:
        info = json.loads(marker.read_text(encoding="utf-8"))
        if not isinstance(info, dict) or info.get("format") != DATASET_FORMAT:
            problems.append(Problem(DATASET_FILE, f"format is not {DATASET_FORMAT!r}"))
    except FileNotFoundError:
        problems.append(Problem(DATASET_FILE, "missing"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        problems.append(Problem(DATASET_FILE, f"not valid JSON ({exc})"))
    try:
        manifest = load_manifest(root)
    except DatasetError as exc:
        problems.append(Problem("manifest.json", str(exc).split(": ", 1)[-1]))
        return problems
    listed = set()
    total = 0
    for entry in manifest["shards"]:
        name = entry["file"]
        listed.add(name)
        total += int(entry["n_frames"])
        path = root / name
        if not path.is_file():
            problems.append(Problem(name, "missing shard (listed in the manifest)"))
            continue
        size = path.stat().st_size
        if size != entry["bytes"]:
            kind = "truncated" if size < entry["bytes"] else "grown"
            problems.append(Problem(name, f"{kind}: {size} bytes, manifest says {entry['bytes']}"))
        elif checksums and sha256_file(path) != entry["sha256"]:
            problems.append(Problem(name, "damaged: sha256 differs from the manifest"))
        for text in _check_shard_content(path, entry):
            problems.append(Problem(name, text))
    if total != manifest.get("n_frames"):
        problems.append(
            Problem(
                "manifest.json",
                f"shards sum to {total} frames, header says {manifest.get('n_frames')}",
            )
        )
    for path in sorted(root.glob("shard-*.h5")):
        if path.name not in listed:
            problems.append(Problem(path.name, "shard file not listed in the manifest"))
    for path in sorted(root.glob(f"*{TMP_MARKER}*")):
        problems.append(Problem(path.name, "leftover temporary file of an unfinished write"))
    return problems
