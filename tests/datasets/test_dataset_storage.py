"""Shard round trip, manifest and verify on synthetic episodes (no simulator)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from dataset_synthetic import synthetic_episode, write_synthetic_dataset

from tacdex.datasets.manifest import load_manifest
from tacdex.datasets.schema import FRAME_DTYPES, SIM_FRAME_KEYS
from tacdex.datasets.shard import ShardReader, ShardWriter
from tacdex.datasets.verify import verify_dataset
from tacdex.errors import DatasetError


def test_round_trip_equals_written_arrays(tmp_path):
    rng = np.random.default_rng(1)
    episodes = [synthetic_episode(rng, frames=t) for t in (3, 7, 1)]
    path = tmp_path / "s.h5"
    with ShardWriter(path, {"first_episode": 10, "generator_config": {"a": [1, 2]}}) as w:
        for i, (arrays, params) in enumerate(episodes):
            w.add_episode(arrays, 100 + i, params)
    with ShardReader(path) as r:
        assert r.n_frames == 11 and r.n_episodes == 3
        assert r.attrs["generator_config"] == {"a": [1, 2]}
        assert r.attrs["first_episode"] == 10
        np.testing.assert_array_equal(r.episodes("seed"), [100, 101, 102])
        np.testing.assert_array_equal(r.frames("episode"), np.repeat([10, 11, 12], [3, 7, 1]))
        for j, (arrays, params) in enumerate(episodes):
            back = r.episode_arrays(j)
            for key in SIM_FRAME_KEYS:
                want = arrays[key].astype(FRAME_DTYPES[key])
                assert back[key].dtype == want.dtype
                np.testing.assert_array_equal(back[key], want, err_msg=key)
            np.testing.assert_array_equal(back["rgb_ref"], arrays["rgb_ref"])
            np.testing.assert_array_equal(back["markers_ref_px"], arrays["markers_ref_px"])
            assert back["mm_per_px"] == arrays["mm_per_px"]
            for key, value in params.items():
                np.testing.assert_array_equal(r.episodes(key)[j], value)
        # one frame read by row equals the source row
        row = r.frame(5, ["rgb", "slip_state"])
        np.testing.assert_array_equal(row["rgb"], episodes[1][0]["rgb"][2])


def test_shard_is_written_atomically(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "s.h5"
    arrays, params = synthetic_episode(rng)
    with pytest.raises(RuntimeError), ShardWriter(path, {}) as w:
        w.add_episode(arrays, 0, params)
        assert not path.exists() and w.tmp.exists()  # only the temporary name exists mid-way
        raise RuntimeError("crash")
    assert list(tmp_path.iterdir()) == []


def test_attributes_are_json_not_pickle(tmp_path):
    write_synthetic_dataset(tmp_path / "d", shards=1)
    with h5py.File(tmp_path / "d" / "shard-00000.h5", "r") as f:
        for key, value in f.attrs.items():
            assert isinstance(value, str | np.integer | np.floating | int | float), key
            if isinstance(value, str):
                json.loads(value)
        # no object (opaque/pickled) dtypes anywhere in the file
        kinds = []
        f.visititems(
            lambda name, obj: kinds.append(obj.dtype.kind) if hasattr(obj, "dtype") else None
        )
        assert set(kinds) <= {"u", "i", "f", "b"}


def test_reader_refuses_foreign_hdf5(tmp_path):
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(DatasetError, match="not a tacdex shard"):
        _ = ShardReader(path).attrs
    (tmp_path / "y.h5").write_bytes(b"\x00" * 100)
    with pytest.raises(DatasetError, match="cannot open"):
        _ = ShardReader(tmp_path / "y.h5").attrs


@pytest.fixture
def dataset(tmp_path):
    folder = tmp_path / "ds"
    write_synthetic_dataset(folder, shards=3)
    return folder


def test_verify_sound_dataset(dataset):
    assert verify_dataset(dataset) == []
    assert load_manifest(dataset)["n_frames"] == 3 * 2 * 5


def test_verify_flipped_byte(dataset):
    path = dataset / "shard-00001.h5"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    problems = verify_dataset(dataset)
    assert any(p.file == "shard-00001.h5" and "sha256" in p.problem for p in problems)
    assert all(p.file == "shard-00001.h5" for p in problems)


def test_verify_truncated_shard(dataset):
    path = dataset / "shard-00002.h5"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    problems = verify_dataset(dataset)
    assert any(p.file == "shard-00002.h5" and "truncated" in p.problem for p in problems)


def test_verify_deleted_shard(dataset):
    (dataset / "shard-00000.h5").unlink()
    problems = verify_dataset(dataset)
    assert [(p.file, "missing" in p.problem) for p in problems] == [("shard-00000.h5", True)]


def test_verify_manifest_mismatch(dataset):
    manifest = json.loads((dataset / "manifest.json").read_text())
    manifest["shards"][1]["n_frames"] += 1
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    problems = verify_dataset(dataset)
    assert any(p.file == "shard-00001.h5" and "manifest says 11" in p.problem for p in problems)
    (dataset / "manifest.json").write_text("{not json")
    assert [p.file for p in verify_dataset(dataset)] == ["manifest.json"]


def test_verify_stray_and_temp_files(dataset):
    (dataset / "shard-00009.h5").write_bytes(b"")
    (dataset / "shard-00003.h5.tmp-123").write_bytes(b"")
    names = {p.file for p in verify_dataset(dataset)}
    assert names == {"shard-00009.h5", "shard-00003.h5.tmp-123"}


class _Payload:
    """Unpickling this would create a file: proof that something was executed."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_reading_a_booby_trapped_dataset_executes_nothing(tmp_path):
    import pickle

    folder = tmp_path / "ds"
    write_synthetic_dataset(folder, shards=1)
    marker = tmp_path / "executed"
    blob = pickle.dumps(_Payload(marker))
    with h5py.File(folder / "shard-00000.h5", "a") as f:
        f.attrs["generator_config"] = np.void(blob)
        f.attrs["seeds"] = np.frombuffer(blob, dtype=np.uint8)
    # the manifest no longer matches (bytes changed), but reading must stay inert
    reader = ShardReader(folder / "shard-00000.h5")
    assert reader.attrs["generator_config"] == blob
    assert bytes(reader.attrs["seeds"]) == blob  # a list of byte values, not an object
    reader.close()
    problems = verify_dataset(folder)
    assert any("sha256" in p.problem or "bytes" in p.problem for p in problems)
    from tacdex.datasets import TactileDataset

    assert len(TactileDataset(folder, keys=("rgb",))) == 10
    assert not marker.exists()
