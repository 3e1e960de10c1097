"""TactileDataset: samples equal the stored frames, filters, workers, bad keys."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from dataset_synthetic import write_synthetic_dataset

from tacdex.datasets import TactileDataset
from tacdex.errors import ConfigError, DatasetError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("loader") / "ds"
    episodes = write_synthetic_dataset(folder, seed=3, shards=3, episodes_per_shard=2, frames=4)
    return folder, episodes


def _flat(episodes, key):
    return np.concatenate([a[key] for a, _ in episodes])


def test_samples_equal_source_frames(dataset):
    folder, episodes = dataset
    ds = TactileDataset(folder, keys=("rgb", "rgb_ref", "slip_state", "episode", "mm_per_px"))
    assert len(ds) == 24
    rgb, slip = _flat(episodes, "rgb"), _flat(episodes, "slip_state")
    for i in range(len(ds)):
        s = ds[i]
        np.testing.assert_array_equal(s["rgb"], rgb[i])
        assert s["slip_state"] == slip[i]
        assert s["episode"] == i // 4
        np.testing.assert_array_equal(s["rgb_ref"], episodes[i // 4][0]["rgb_ref"])
        assert s["mm_per_px"] == pytest.approx(0.106)
    assert set(ds[0]) == {"rgb", "rgb_ref", "slip_state", "episode", "mm_per_px"}


def test_filter_by_label_and_episode_param(dataset):
    folder, episodes = dataset
    slip = _flat(episodes, "slip_state")
    ds = TactileDataset(folder, keys=("slip_state",), filter={"slip_state": [2, 3]})
    assert len(ds) == int(np.isin(slip, [2, 3]).sum())
    assert all(int(ds[i]["slip_state"]) in (2, 3) for i in range(len(ds)))
    kinds = np.repeat([int(p["object_kind"]) for _, p in episodes], 4)
    ds = TactileDataset(folder, keys=("episode",), filter={"object_kind": 1})
    assert len(ds) == int((kinds == 1).sum())
    ds = TactileDataset(folder, keys=("t_s",), filter=lambda lab: lab["normal_force_n"] > 2.5)
    assert len(ds) == int((_flat(episodes, "normal_force_n") > 2.5).sum())


def test_dataloader_with_workers_matches_single_process(dataset):
    folder, _ = dataset
    ds = TactileDataset(folder, keys=("rgb", "markers_px", "contact_line"), transform=None)
    ds[0]  # open a handle in the parent: workers must not reuse it
    single = [b for b in torch.utils.data.DataLoader(ds, batch_size=5, num_workers=0)]
    multi = [b for b in torch.utils.data.DataLoader(ds, batch_size=5, num_workers=2)]
    assert len(single) == len(multi) == 5
    for a, b in zip(single, multi, strict=True):
        for key in a:
            assert torch.equal(a[key], b[key])
    assert multi[0]["rgb"].dtype == torch.uint8 and multi[0]["rgb"].shape == (5, 16, 20, 3)


def test_transform_is_applied(dataset):
    folder, episodes = dataset
    ds = TactileDataset(
        folder, keys=("normal_force_n",), transform=lambda s: s["normal_force_n"] * 2
    )
    assert ds[3] == pytest.approx(2 * _flat(episodes, "normal_force_n")[3])


def test_bad_keys_and_folders(dataset, tmp_path):
    folder, _ = dataset
    with pytest.raises(ConfigError, match="keys"):
        TactileDataset(folder, keys=("rgb", "colour"))
    with pytest.raises(ConfigError, match="filter"):
        TactileDataset(folder, keys=("rgb",), filter={"rgb": 1})
    with pytest.raises(DatasetError, match="manifest"):
        TactileDataset(tmp_path)
    with pytest.raises(IndexError):
        TactileDataset(folder, keys=("rgb",))[24]
