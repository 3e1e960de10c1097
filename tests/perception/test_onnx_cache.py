"""The on-disk cache of exported CNN graphs: a cached graph is the export of exactly the
weights it is read for, damaged or foreign entries are never used, and a cached estimator
starts without torch."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from tacdex.errors import InputError
from tacdex.perception.cnn import onnx_cache
from tacdex.perception.cnn.checkpoint import save_checkpoint
from tacdex.perception.cnn.estimator import SHIPPED, CNNEstimator
from tacdex.perception.cnn.models import ContactCNN
from tacdex.perception.cnn.onnx_cache import CACHE_ENV
from tacdex.perception.cnn.runtime import load_model


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache of this test's own; returns its graph folder."""
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache" / "onnx"


def _random_contact_checkpoint(path, seed: int):
    torch.manual_seed(seed)
    model = ContactCNN().eval()
    for m in model.modules():  # batch-norm statistics of its own, folded by the export
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    save_checkpoint(model, path)
    return model


def _inputs(seed: int = 3) -> np.ndarray:
    x = np.random.default_rng(seed).standard_normal((4, ContactCNN.channels, 80, 80))
    return x.astype(np.float32)


def _eager(model: torch.nn.Module, x: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return model(torch.from_numpy(x)).numpy()


def test_a_cached_graph_computes_the_weights_it_was_exported_from(cache, tmp_path):
    ckpt = tmp_path / "contact.pt"
    model = _random_contact_checkpoint(ckpt, seed=0)
    first = load_model(ckpt, "contact", "onnxruntime", threads=1)
    assert first.backend == "onnxruntime" and first._module is not None  # built: a miss
    assert len(list(cache.glob("*.onnx"))) == 1 and len(list(cache.glob("*.json"))) == 1
    again = load_model(ckpt, "contact", "onnxruntime", threads=1)
    assert again._module is None  # read back: no torch model was built
    assert again.info == first.info
    x = _inputs()
    np.testing.assert_array_equal(again.run(x), first.run(x))
    np.testing.assert_allclose(again.run(x), _eager(model, x), rtol=1e-4, atol=1e-4)


def test_a_changed_checkpoint_is_a_new_entry(cache, tmp_path):
    ckpt = tmp_path / "contact.pt"
    _random_contact_checkpoint(ckpt, seed=0)
    old = load_model(ckpt, "contact", "onnxruntime", threads=1)
    model = _random_contact_checkpoint(ckpt, seed=1)  # retrained, same file name
    new = load_model(ckpt, "contact", "onnxruntime", threads=1)
    assert new._module is not None  # not the old graph
    assert len(list(cache.glob("*.onnx"))) == 2
    x = _inputs()
    np.testing.assert_allclose(new.run(x), _eager(model, x), rtol=1e-4, atol=1e-4)
    assert not np.allclose(new.run(x), old.run(x), atol=1e-3)


def test_a_damaged_entry_is_exported_anew(cache, tmp_path):
    ckpt = tmp_path / "contact.pt"
    model = _random_contact_checkpoint(ckpt, seed=0)
    load_model(ckpt, "contact", "onnxruntime", threads=1)
    (graph,) = cache.glob("*.onnx")
    whole = graph.read_bytes()
    graph.write_bytes(whole[: len(whole) // 2])  # cut short
    assert onnx_cache.read(ckpt, "contact") is None
    again = load_model(ckpt, "contact", "onnxruntime", threads=1)
    assert again._module is not None and graph.read_bytes() == whole
    (graph.with_suffix(".json")).write_text("{not json")
    assert onnx_cache.read(ckpt, "contact") is None
    x = _inputs()
    run = load_model(ckpt, "contact", "onnxruntime", threads=1).run
    np.testing.assert_allclose(run(x), _eager(model, x), rtol=1e-4, atol=1e-4)


def test_another_kind_or_version_is_refused_as_without_the_cache(cache, tmp_path):
    ckpt = tmp_path / "contact.pt"
    _random_contact_checkpoint(ckpt, seed=0)
    load_model(ckpt, "contact", "onnxruntime", threads=1)
    with pytest.raises(InputError, match=r"expected a 'slip' model"):
        load_model(ckpt, "slip", "onnxruntime", threads=1)
    (desc,) = cache.glob("*.json")
    entry = json.loads(desc.read_text())
    entry["meta"]["version"] = 99  # an entry claiming a format this tacdex does not read
    desc.write_text(json.dumps(entry))
    assert onnx_cache.read(ckpt, "contact") is None


def test_the_cache_turned_off_or_unwritable_writes_nothing(tmp_path, monkeypatch):
    ckpt = tmp_path / "contact.pt"
    model = _random_contact_checkpoint(ckpt, seed=0)
    monkeypatch.setenv(CACHE_ENV, "")
    assert onnx_cache.cache_dir() is None
    assert load_model(ckpt, "contact", "onnxruntime", threads=1)._module is not None
    blocked = tmp_path / "a_file"
    blocked.write_text("not a folder")
    monkeypatch.setenv(CACHE_ENV, str(blocked))
    loaded = load_model(ckpt, "contact", "onnxruntime", threads=1)
    assert onnx_cache.write(ckpt, b"graph", loaded.info) is None
    x = _inputs()
    np.testing.assert_allclose(loaded.run(x), _eager(model, x), rtol=1e-4, atol=1e-4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "contact.pt"]


def test_only_the_most_recently_used_entries_are_kept(cache, tmp_path, monkeypatch):
    monkeypatch.setattr(onnx_cache, "MAX_ENTRIES", 2)
    ckpts = [tmp_path / f"c{i}.pt" for i in range(3)]
    for i, ckpt in enumerate(ckpts[:2]):
        _random_contact_checkpoint(ckpt, seed=i)
        load_model(ckpt, "contact", "onnxruntime", threads=1)
    for i, ckpt in enumerate(ckpts[:2]):  # c0 used last: c1 is the least recently used
        os.utime(cache / f"{onnx_cache.checkpoint_key(ckpt)}.json", (1000.0 + i, 1000.0 + i))
    assert onnx_cache.read(ckpts[0], "contact") is not None
    _random_contact_checkpoint(ckpts[2], seed=2)
    load_model(ckpts[2], "contact", "onnxruntime", threads=1)
    kept = {onnx_cache.checkpoint_key(c): c.name for c in ckpts}
    assert sorted(kept[p.stem] for p in cache.glob("*.json")) == ["c0.pt", "c2.pt"]
    assert sorted(kept[p.stem] for p in cache.glob("*.onnx")) == ["c0.pt", "c2.pt"]


def test_the_default_folder_follows_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert onnx_cache.cache_dir() == tmp_path / "tacdex" / "onnx"


_CHILD = """
import json, sys
import numpy as np
from tacdex.perception.cnn.estimator import CNNEstimator
d = np.load(sys.argv[1])
est = CNNEstimator()
out = []
for e in est.estimate_sequence(d["rgb"], d["ref"], 0.106):
    line = e.contact.line
    angle = None if line is None else line.angle_rad
    out.append([e.contact.contact, e.contact.type, angle, int(e.slip.state)])
print(json.dumps({"torch": "torch" in sys.modules, "onnx": "onnx" in sys.modules,
                  "backend": est.backend, "out": out}))
"""


def test_a_cached_estimator_starts_without_torch(box_edge_slide, tmp_path):
    _, frames = box_edge_slide
    frames = frames[:16]
    est = CNNEstimator()  # the session's cache: the shipped graphs are in it from here on
    assert onnx_cache.read(SHIPPED["contact"], "contact") is not None
    assert onnx_cache.read(SHIPPED["slip"], "slip") is not None
    np.savez(tmp_path / "f.npz", rgb=np.stack([f.rgb for f in frames]), ref=frames[0].rgb_ref)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(tmp_path / "f.npz")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=True,
    )
    child = json.loads(done.stdout.strip().splitlines()[-1])
    assert child["torch"] is False and child["onnx"] is False
    assert child["backend"] == "onnxruntime"
    want = est.estimate_sequence(np.stack([f.rgb for f in frames]), frames[0].rgb_ref, 0.106)
    assert any(e.contact.line is not None for e in want)
    for (contact, ctype, angle, state), e in zip(child["out"], want, strict=True):
        assert (contact, ctype, state) == (e.contact.contact, e.contact.type, int(e.slip.state))
        if e.contact.line is None:
            assert angle is None
        else:
            assert abs(angle - e.contact.line.angle_rad) < 1e-6
