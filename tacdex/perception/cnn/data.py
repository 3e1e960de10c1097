"""Training samples: episodes of a tacdex dataset turned into augmented model tensors.

An *episode source* gives episodes in the :func:`tacdex.sim.frame.stack_frames` layout:
:class:`DatasetEpisodes` reads them from a dataset folder (HDF5 shards, lazily, in each
process), :class:`ListEpisodes` holds them in memory (tests, small runs).

:class:`EpisodeSamples` is a map-style torch Dataset over episode numbers; item ``i`` of
epoch ``e`` is a batch of tensors from episode ``i`` with augmentation drawn from
``SeedSequence([seed, e, i])``, so results do not depend on the number of workers or ranks.
Contact samples are ``frames_per_episode`` random frames (each, with probability
:attr:`~tacdex.perception.cnn.augment.AugmentConfig.clear_prob`, replaced by the episode's
reference imaged again through its look: a no-contact sample); slip samples are the clips
(:data:`~tacdex.perception.cnn.preprocess.CLIP` frames ending at) ``frames_per_episode``
random frames. Labels come from the simulator's ground truth.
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
from tacdex.perception.cnn.flow import MarkerFlow
from tacdex.perception.cnn.preprocess import (
    CLIP,
    CONTACT_SIZE,
    SLIP_FLOW_INPUT_CHANNELS,
    SLIP_VECTOR_CHANNELS,
    Preprocessor,
    canvas_to_m,
    line_labels,
    px_to_canvas,
    rot90_labels,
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
        progress: show a tqdm progress bar (on a terminal only).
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
            for i in tqdm(
                list(wanted),
                desc="loading episodes",
                disable=None if progress else True,
                leave=False,
            ):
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


def _no_contact_targets() -> dict[str, np.ndarray]:
    """The targets of a frame without contact (as :func:`contact_targets` gives them)."""
    return {
        "present": np.float32(0.0),
        "type": np.int64(0),
        "reg": np.zeros(8, np.float32),
        "have": np.zeros(8, np.float32),
    }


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
        turn_prob: probability of a random quarter turn of a sample (tensor and labels);
            slip samples are also mirrored with probability 1/2.
        flow: slip samples with the marker-flow channels (markers tracked on the
            augmented frames, as the estimator tracks them), for ``SlipCNN(flow=1)``;
            False (default): the image channels alone.
    """

    def __init__(
        self,
        source: ListEpisodes | DatasetEpisodes,
        indices: list[int],
        kind: str,
        seed: int,
        augment: AugmentConfig | None = None,
        frames_per_episode: int = 8,
        turn_prob: float = 0.3,
        flow: bool = False,
    ) -> None:
        self.source, self.indices, self.kind = source, list(indices), kind
        self.flow = bool(flow)
        self.seed, self.augment = int(seed), augment
        self.frames_per_episode, self.turn_prob = int(frames_per_episode), float(turn_prob)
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
        radius = 0.2 * _pitch(ep["markers_ref_px"]) if aug is not None else 0.0
        pre = Preprocessor(CONTACT_SIZE)
        pre.set_reference(ref)

        def frame(t: int) -> np.ndarray:
            if aug is None:
                return ep["rgb"][t]
            markers = aug.apply_markers(ep["markers_px"][t], shape)
            return aug.apply(ep["rgb"][t], markers, radius, fill_kernel_max=5)

        m = min(self.frames_per_episode, n)
        ts = np.sort(rng.choice(n, size=m, replace=False)) if aug is not None else np.arange(n)
        if self.kind == "contact":
            xs, ys = [], []
            for t in ts:
                clear = self.augment.clear_prob if aug is not None else 0.0
                if clear > 0 and rng.random() < clear:  # no draw when off: same samples
                    # the sensor without contact: its reference imaged again (see clear_prob)
                    markers = aug.apply_markers(ep["markers_ref_px"], shape)
                    img = aug.apply(ep["rgb_ref"], markers, radius, fill_kernel_max=5)
                    x = pre.inputs(img)[0]
                    tgt = _no_contact_targets()
                else:
                    x = pre.inputs(frame(int(t)))[0]
                    tgt = {k: ep[k][t].copy() for k in ("present", "type", "reg", "have")}
                if aug is not None:
                    tgt["reg"] = _zoom_targets(tgt["reg"], aug.zoom)
                    k = int(rng.integers(1, 4)) if rng.random() < self.turn_prob else 0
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
        need = sorted({int(j) for t in ts for j in range(max(0, t - CLIP + 1), t + 1)})
        if self.flow:  # the tracker follows every frame up to the last one needed
            flow = MarkerFlow(CONTACT_SIZE)
            flow.set_reference(ref, pre.canvas_points)
            feats = {}
            for t in range(need[-1] + 1):
                img = frame(t)
                f = flow.features(img)
                if t in need:
                    feats[t] = np.concatenate([pre.inputs(img)[1], f])
        else:
            feats = {t: pre.inputs(frame(t))[1] for t in need}
        xs = [slip_input([feats[j] for j in range(max(0, t - CLIP + 1), t + 1)]) for t in ts]
        x = np.stack(xs)
        if aug is not None:
            if rng.random() < self.turn_prob:
                x = rotate_slip_tensor(x, int(rng.integers(1, 4)))
            if rng.random() < 0.5:  # a mirrored gel: slip looks the same
                x = mirror_slip_tensor(x)
        y = ep["slip_state"][ts]
        return {"x": torch.from_numpy(np.ascontiguousarray(x)), "y": torch.from_numpy(y)}


def _pitch(ref_px: np.ndarray) -> float:
    """Marker grid pitch (px): median nearest-neighbour distance of the reference markers."""
    from scipy.spatial import cKDTree

    ref = np.asarray(ref_px, np.float64)
    if len(ref) < 2:
        return 1.0
    d, _ = cKDTree(ref).query(ref, k=2)
    return max(float(np.median(d[:, 1])), 1e-3)


def rotate_slip_tensor(x: np.ndarray, k: int) -> np.ndarray:
    """Quarter-turn a slip input batch (N, C, S, S) as ``np.rot90`` turns its images.

    The image channels are scalar images; the marker-flow channels' (u, v) pairs
    (:data:`~tacdex.perception.cnn.preprocess.SLIP_VECTOR_CHANNELS`) are vectors, which a
    quarter turn maps to (v, -u).
    """
    out = np.rot90(x, k, axes=(2, 3)).copy()
    if x.shape[1] == SLIP_FLOW_INPUT_CHANNELS:
        for _ in range(k % 4):
            for cu, cv in SLIP_VECTOR_CHANNELS:
                u = out[:, cu].copy()
                out[:, cu] = out[:, cv]
                out[:, cv] = -u
    return out


def mirror_slip_tensor(x: np.ndarray) -> np.ndarray:
    """Mirror a slip input batch (N, C, S, S) left to right (u -> -u of the flow vectors)."""
    out = np.ascontiguousarray(x[:, :, :, ::-1])
    if x.shape[1] == SLIP_FLOW_INPUT_CHANNELS:
        for cu, _ in SLIP_VECTOR_CHANNELS:
            out[:, cu] *= -1.0
    return out


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Concatenate per-episode sample batches."""
    return {k: torch.cat([it[k] for it in items]) for k in items[0]}
