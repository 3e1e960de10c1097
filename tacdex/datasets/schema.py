"""The dataset schema: which arrays a shard holds, with their dtypes, and the version.

A dataset is a folder with one marker file (:data:`DATASET_FILE`, the generator config),
HDF5 shards (``shard-00000.h5``, ...) and a JSON manifest (:data:`MANIFEST_FILE`).

Inside a shard:

- ``/frames/<key>``: one row per frame for every key of
  :data:`tacdex.sim.frame.PER_FRAME_KEYS` plus ``episode`` (the dataset-wide episode number
  of the frame) and ``frame_in_episode``.
- ``/episodes/<key>``: one row per episode: ``start`` / ``length`` (rows into ``/frames``),
  ``seed``, the static arrays ``rgb_ref`` and ``markers_ref_px`` (they change per episode
  with the image randomisation) and the randomised scenario parameters
  (:data:`EPISODE_PARAM_KEYS`).
- Attributes (all JSON strings or plain numbers, never pickled objects): ``format``,
  ``schema_version``, ``generator_config``, ``seeds``, ``first_episode``, ``n_frames``,
  ``n_episodes``, ``mm_per_px``.

Units follow the frame contract (``tacdex/sim/frame.py``): SI in names without a suffix,
``_mm`` / ``_px`` / ``_n`` / ``_s`` / ``_rad`` / ``_m`` where the name says so.
"""

from __future__ import annotations

import numpy as np

from tacdex.sim.frame import PER_FRAME_KEYS, STATIC_KEYS

#: Version of the on-disk layout; readers refuse shards of another version.
SCHEMA_VERSION: int = 1

#: ``format`` attribute of every shard and ``format`` field of the marker file / manifest.
SHARD_FORMAT: str = "tacdex-shard"
DATASET_FORMAT: str = "tacdex-dataset"
RESULTS_FORMAT: str = "tacdex-results"

#: File names inside a dataset folder.
DATASET_FILE: str = "dataset.json"
MANIFEST_FILE: str = "manifest.json"
SHARD_PATTERN: str = "shard-{index:05d}.h5"

#: Storage dtype of every per-frame key (values are cast on write).
FRAME_DTYPES: dict[str, np.dtype] = {
    "depth_mm": np.dtype(np.float32),
    "rgb": np.dtype(np.uint8),
    "markers_px": np.dtype(np.float32),
    "contact_mask": np.dtype(np.bool_),
    "stick_mask": np.dtype(np.bool_),
    "slip_state": np.dtype(np.uint8),
    "contact_line": np.dtype(np.float64),
    "normal_force_n": np.dtype(np.float64),
    "tangential_force_n": np.dtype(np.float64),
    "object_pose_in_sensor": np.dtype(np.float64),
    "t_s": np.dtype(np.float64),
    "episode": np.dtype(np.int64),
    "frame_in_episode": np.dtype(np.int32),
}

#: Per-frame keys that come from the simulator's frame contract.
SIM_FRAME_KEYS: tuple[str, ...] = tuple(PER_FRAME_KEYS)
#: Every per-frame key of a shard, in storage order.
FRAME_KEYS: tuple[str, ...] = (*SIM_FRAME_KEYS, "episode", "frame_in_episode")
#: Per-frame keys that hold images (stored one frame per chunk, compressed).
IMAGE_KEYS: frozenset[str] = frozenset({"depth_mm", "rgb", "contact_mask", "stick_mask"})

#: Randomised scenario parameters stored per episode: name -> (dtype, per-episode shape).
EPISODE_PARAM_KEYS: dict[str, tuple[np.dtype, tuple[int, ...]]] = {
    "object_kind": (np.dtype(np.uint8), ()),
    "size_m": (np.dtype(np.float64), (3,)),
    "rpy_rad": (np.dtype(np.float64), (3,)),
    "offset_m": (np.dtype(np.float64), (2,)),
    "press_m": (np.dtype(np.float64), ()),
    "slide_m": (np.dtype(np.float64), (2,)),
    "twist_rad": (np.dtype(np.float64), ()),
    "friction": (np.dtype(np.float64), ()),
    "noise_std": (np.dtype(np.float64), ()),
    "vignetting": (np.dtype(np.float64), ()),
    "light_gradient": (np.dtype(np.float64), ()),
    "light_jitter": (np.dtype(np.float64), ()),
}

#: Per-episode arrays besides the parameters.
EPISODE_DTYPES: dict[str, np.dtype] = {
    "start": np.dtype(np.int64),
    "length": np.dtype(np.int64),
    "seed": np.dtype(np.uint64),
    "rgb_ref": np.dtype(np.uint8),
    "markers_ref_px": np.dtype(np.float32),
    **{k: v[0] for k, v in EPISODE_PARAM_KEYS.items()},
}
EPISODE_KEYS: tuple[str, ...] = tuple(EPISODE_DTYPES)

#: Object kinds, in the order of their ``object_kind`` code.
OBJECT_KINDS: tuple[str, ...] = ("box", "cylinder", "sphere")

#: Keys a :class:`tacdex.datasets.TactileDataset` sample may hold: every per-frame key plus
#: the episode's static arrays (looked up through the frame's episode).
STATIC_SAMPLE_KEYS: tuple[str, ...] = tuple(k for k in STATIC_KEYS if k != "mm_per_px")
SAMPLE_KEYS: tuple[str, ...] = (*FRAME_KEYS, *STATIC_SAMPLE_KEYS, "mm_per_px")
