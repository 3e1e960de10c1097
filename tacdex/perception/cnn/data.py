"""Training samples: episodes of a tacdex dataset turned into augmented model tensors.

An *episode source* gives episodes in the :func:`tacdex.sim.frame.stack_frames` layout:
:class:`DatasetEpisodes` reads them from a dataset folder (HDF5 shards, lazily, in each
process), :class:`ListEpisodes` holds them in memory (tests, small runs).

:class:`EpisodeSamples` is a map-style torch Dataset over episode numbers; item ``i`` of
epoch ``e`` is a batch of tensors from episode ``i`` with augmentation drawn from
``SeedSequence([seed, e, i])``, so results do not depend on the number of workers or ranks.
Contact samples are ``frames_per_episode`` random frames; slip samples are every frame's
clip. Labels come from the simulator's ground truth.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tacdex.errors import DatasetError
from tacdex.perception.cnn.augment import AugmentConfig, draw_augment
from tacdex.perception.cnn.preprocess import (
    CONTACT_SIZE,
    canvas_to_m,
    contact_input,
    grid_pitch,
    line_labels,
    px_to_canvas,
    rot90_labels,
    slip_frame_features,
    slip_input,
)

#: contact regions smaller than this (mm^2) that are not lines are point contacts
POINT_MAX_AREA_MM2 = 12.0


def compact_episode(ep: dict[str, Any], reduce: int = 2) -> dict[str, Any]:
    """What training needs of an episode: images reduced ``reduce`` times, markers, labels.

    Contact targets are computed from the full-resolution ground truth; in canvas units
    they do not depend on the image resolution, so they hold for the reduced images.
    """
    import cv2

    rgb = np.asarray(ep["rgb"])
    H, W = rgb.shape[1:3]
    h, w = max(16, H // reduce), max(16, W // reduce)
    sx, sy = w / W, h / H

    def small(img: np.ndarray) -> np.ndarray:
        return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if reduce > 1 else img

    def scale_pts(p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, np.float64)
        return np.stack([(p[..., 0] + 0.5) * sx - 0.5, (p[..., 1] + 0.5) * sy - 0.5], -1).astype(
            np.float32
        )

    targets = [contact_targets(ep, t) for t in range(len(rgb))]
    return {
        "rgb": np.stack([small(f) for f in rgb]),
        "rgb_ref": small(np.asarray(ep["rgb_ref"])),
        "markers_px": scale_pts(ep["markers_px"]),
        "markers_ref_px": scale_pts(ep["markers_ref_px"]),
        "slip_state": np.asarray(ep["slip_state"], np.int64),
        "mm_per_canvas": float(
            canvas_to_m(1.0, (H, W), CONTACT_SIZE, float(ep["mm_per_px"])) * 1e3
        ),
        "present": np.array([t["present"] for t in targets], np.float32),
        "type": np.array([t["type"] for t in targets], np.int64),
        "reg": np.stack([t["reg"] for t in targets]),
        "have": np.stack([t["have"] for t in targets]),
    }


class ListEpisodes:
    """Episodes held in memory, from a list of ``stack_frames`` dicts (compacted here)."""

    def __init__(self, episodes: list[dict[str, Any]], reduce: int = 2) -> None:
        if not episodes:
            raise DatasetError("no episodes given")
        self._episodes = [compact_episode(ep, reduce) for ep in episodes]

    def __len__(self) -> int:
        return len(self._episodes)

    def get(self, index: int) -> dict[str, Any]:
        """Compacted episode ``index`` (see :func:`compact_episode`)."""
        return self._episodes[index]


#: per-frame keys read from the shards (depth and the stick mask are not needed)
_READ_KEYS = ("rgb", "markers_px", "contact_mask", "slip_state", "contact_line")


class DatasetEpisodes(ListEpisodes):
    """Episodes of a tacdex dataset folder (``tacdex dataset generate`` output), compacted.

    Every episode is read once at construction (only the keys training needs) and kept in
    memory, reduced ``reduce`` times (about 2.5 MB per 24-frame GelSlim episode at 2).

    Args:
        root: dataset folder.
        indices: episode numbers to load (default all).
        reduce: image reduction factor.
        progress: show a tqdm progress bar.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        indices: list[int] | None = None,
        reduce: int = 2,
        progress: bool = False,
    ) -> None:
        from tqdm import tqdm

        from tacdex.datasets.manifest import load_manifest
        from tacdex.datasets.shard import ShardReader

        self.root = Path(root)
        manifest = load_manifest(self.root)
        index: list[tuple[Path, int]] = []
        for s in manifest["shards"]:
            path = self.root / s["file"]
            if not path.is_file():
                raise DatasetError("shard listed in the manifest is missing", path=path)
            index += [(path, e) for e in range(int(s["n_episodes"]))]
        if not index:
            raise DatasetError("dataset holds no episodes", path=self.root)
        self.n_total = len(index)
        wanted = range(len(index)) if indices is None else indices
        self._episodes: list[dict[str, Any]] = [{} for _ in range(len(index))]
        readers: dict[Path, ShardReader] = {}
        try:
            for i in tqdm(list(wanted), desc="loading episodes", disable=not progress, leave=False):
                path, e = index[i]
                reader = readers.setdefault(path, ShardReader(path))
                eps = reader.file["episodes"]
                start, length = int(eps["start"][e]), int(eps["length"][e])
                ep = {k: reader.frames(k, slice(start, start + length)) for k in _READ_KEYS}
                ep["rgb_ref"] = eps["rgb_ref"][e]
                ep["markers_ref_px"] = eps["markers_ref_px"][e]
                ep["mm_per_px"] = float(reader.attrs["mm_per_px"])
                self._episodes[i] = compact_episode(ep, reduce)
        finally:
            for r in readers.values():
                r.close()

    def __len__(self) -> int:
        return self.n_total


def contact_targets(ep: dict[str, Any], t: int, size: int = CONTACT_SIZE) -> dict[str, np.ndarray]:
    """Ground-truth targets of frame ``t``: presence, type, 8 regression values, their mask."""
    shape = tuple(int(v) for v in ep["rgb"].shape[1:3])
    mm_per_px = float(ep["mm_per_px"])
    mask = np.asarray(ep["contact_mask"][t], bool)
    area_px = float(mask.sum())
    reg = np.zeros(8, np.float32)
    have = np.zeros(8, np.float32)
    line = line_labels(ep["contact_line"][t], shape, mm_per_px, size)
    if area_px > 0:
        vv, uu = np.nonzero(mask)
        k = float(px_to_canvas(1.0, shape, size))
        cx = (uu.mean() - (shape[1] - 1) / 2) * k
        cy = (vv.mean() - (shape[0] - 1) / 2) * k
        reg[5:8] = (cx, cy, math.log(area_px * k * k + 1e-4))
        have[5:8] = 1.0
        if np.all(np.isfinite(line)):
            reg[:5] = line
            have[:5] = 1.0
            ctype = 2
        else:
            ctype = 1 if area_px * mm_per_px**2 < POINT_MAX_AREA_MM2 else 3
    else:
        ctype = 0
    return {"present": np.float32(area_px > 0), "type": np.int64(ctype), "reg": reg, "have": have}


def rotate_targets(reg: np.ndarray, k: int) -> np.ndarray:
    """Regression targets of an image rotated by ``np.rot90(img, k)``."""
    out = reg.copy()
    out[:5] = rot90_labels(reg[:5], k)
    for _ in range(k % 4):
        out[5], out[6] = out[6], -out[5]
    return out


def _zoom_targets(reg: np.ndarray, zoom: float) -> np.ndarray:
    out = reg.copy()
    out[2:7] *= zoom
    out[7] = math.log(max(math.exp(reg[7]) - 1e-4, 0.0) * zoom * zoom + 1e-4)
    return out


class EpisodeSamples(torch.utils.data.Dataset):
    """Augmented model tensors, one item per episode (see the module doc).

    Args:
        source: episode source.
        indices: which episodes of ``source`` this set uses.
        kind: ``contact`` or ``slip``.
        seed: augmentation seed.
        augment: randomisation strengths, or None for clean (validation) samples.
        frames_per_episode: frames (contact) or clips (slip) drawn per episode and epoch;
            validation samples (``augment=None``) use every frame.
        rot_prob: probability of a random quarter turn of a sample (tensor and labels).
    """

    def __init__(
        self,
        source: ListEpisodes | DatasetEpisodes,
        indices: list[int],
        kind: str,
        seed: int,
        augment: AugmentConfig | None = None,
        frames_per_episode: int = 8,
        rot_prob: float = 0.3,
    ) -> None:
        self.source, self.indices, self.kind = source, list(indices), kind
        self.seed, self.augment = int(seed), augment
        self.frames_per_episode, self.rot_prob = int(frames_per_episode), float(rot_prob)
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Draw a different augmentation in every epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        ep_index = self.indices[i]
        epoch = self.epoch if self.augment is not None else 0
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, epoch, ep_index]))
        ep = self.source.get(ep_index)
        aug = draw_augment(rng, self.augment) if self.augment is not None else None
        ref = ep["rgb_ref"] if aug is None else aug.apply(ep["rgb_ref"])
        n = len(ep["rgb"])
        shape = ep["rgb"].shape[1:3]
        radius = 0.2 * grid_pitch(ep["markers_ref_px"]) if aug is not None else 0.0

        def frame(t: int) -> np.ndarray:
            if aug is None:
                return ep["rgb"][t]
            return aug.apply(ep["rgb"][t], aug.apply_markers(ep["markers_px"][t], shape), radius)

        if self.kind == "contact":
            m = min(self.frames_per_episode, n)
            ts = np.sort(rng.choice(n, size=m, replace=False)) if aug is not None else np.arange(n)
            xs, ys = [], []
            for t in ts:
                x = contact_input(frame(int(t)), ref)
                tgt = {k: ep[k][t].copy() for k in ("present", "type", "reg", "have")}
                if aug is not None:
                    tgt["reg"] = _zoom_targets(tgt["reg"], aug.zoom)
                    k = int(rng.integers(1, 4)) if rng.random() < self.rot_prob else 0
                    if k:
                        x = np.ascontiguousarray(np.rot90(x, k, axes=(1, 2)))
                        tgt["reg"] = rotate_targets(tgt["reg"], k)
                xs.append(x)
                ys.append(tgt)
            return {
                "x": torch.from_numpy(np.stack(xs)),
                "present": torch.tensor(np.array([y["present"] for y in ys])),
                "type": torch.tensor(np.array([y["type"] for y in ys])),
                "reg": torch.from_numpy(np.stack([y["reg"] for y in ys])),
                "have": torch.from_numpy(np.stack([y["have"] for y in ys])),
                "mm_per_canvas": torch.full(
                    (len(ys),), ep["mm_per_canvas"] / (aug.zoom if aug else 1.0)
                ),
            }
        mref = np.asarray(ep["markers_ref_px"], np.float64)
        drop_p = float(rng.uniform(0.0, 0.25)) if aug is not None else 0.0
        jitter = float(rng.uniform(0.0, 0.3)) if aug is not None else 0.0
        r = mref if aug is None else aug.apply_markers(mref, shape)
        pitch = grid_pitch(r)
        m = min(self.frames_per_episode, n)
        ts = np.sort(rng.choice(n, size=m, replace=False)) if aug is not None else np.arange(n)
        need = sorted({int(j) for t in ts for j in range(max(0, t - 2), t + 1)})
        feats: dict[int, np.ndarray] = {}
        for t in need:
            img = frame(t)
            mk = np.asarray(ep["markers_px"][t], np.float64)
            if aug is not None:
                mk = mk + rng.normal(0.0, jitter, mk.shape)
                mk[rng.random(len(mk)) < drop_p] = np.nan
                mk = aug.apply_markers(mk, shape)
            feats[t] = slip_frame_features(img, ref, mk, r, pitch_px=pitch)
        xs = [slip_input([feats[j] for j in range(max(0, t - 2), t + 1)]) for t in ts]
        x = np.stack(xs)
        if aug is not None and rng.random() < self.rot_prob:
            x = rotate_slip_tensor(x, int(rng.integers(1, 4)))
        y = ep["slip_state"][ts]
        return {"x": torch.from_numpy(np.ascontiguousarray(x)), "y": torch.from_numpy(y)}


def rotate_slip_tensor(x: np.ndarray, k: int) -> np.ndarray:
    """Quarter-turn a slip input batch (N, 10, S, S): planes and the (du, dv) vectors."""
    out = np.rot90(x, k, axes=(2, 3)).copy()
    for _ in range(k % 4):
        for c in (0, 2, 4):  # (du, dv) -> (dv, -du)
            du, dv = out[:, c].copy(), out[:, c + 1].copy()
            out[:, c], out[:, c + 1] = dv, -du
    return out


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Concatenate per-episode sample batches."""
    return {k: torch.cat([it[k] for it in items]) for k in items[0]}
