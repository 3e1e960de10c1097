"""CNN training: a tiny run reduces the loss, is deterministic, writes its report; CLI; torchrun."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from tacdex.datasets.config import GeneratorConfig
from tacdex.datasets.generate import generate_dataset
from tacdex.errors import ConfigError, DatasetError
from tacdex.perception.cnn.checkpoint import load_checkpoint
from tacdex.perception.cnn.cli import register
from tacdex.perception.cnn.train import TrainConfig, report_paths, split_episodes, train_model

TINY = GeneratorConfig(
    seed=3,
    episodes=5,
    episodes_per_shard=5,
    frames_per_episode=6,
    sensor="gelsight_mini",
    image_scale=0.5,
)


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("cnn") / "data"
    generate_dataset(root, TINY, workers=1, progress=False)
    return root


def _config(kind: str, **kw) -> TrainConfig:
    base = dict(
        kind=kind,
        epochs=8,
        seed=1,
        batch_episodes=1,
        frames_per_episode=6,
        lr=1e-3,
        val_fraction=0.2,
        patience=8,
        augment=None,
    )
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("kind", ["contact", "slip"])
def test_tiny_training_reduces_loss(tiny_dataset, tmp_path, kind):
    out = tmp_path / f"{kind}.pt"
    report = train_model(_config(kind), tiny_dataset, out, progress=False)
    losses = [h["train_loss"] for h in report["history"]]
    assert len(losses) == 8
    assert losses[-1] < 0.6 * losses[0], losses
    json_path, png_path = report_paths(out)
    saved = json.loads(json_path.read_text())
    assert saved["best_epoch"] == report["best_epoch"] and png_path.stat().st_size > 1000
    _, meta = load_checkpoint(out, kind)
    assert meta["training"]["seed"] == 1


def test_training_is_deterministic(tiny_dataset, tmp_path):
    from tacdex.perception.cnn.augment import AugmentConfig

    cfg = _config("slip", epochs=2, augment=AugmentConfig())
    train_model(cfg, tiny_dataset, tmp_path / "a.pt", progress=False)
    train_model(cfg, tiny_dataset, tmp_path / "b.pt", progress=False)
    a = torch.load(tmp_path / "a.pt", weights_only=True)["tensors"]
    b = torch.load(tmp_path / "b.pt", weights_only=True)["tensors"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    train_model(
        _config("slip", epochs=2, seed=2, augment=AugmentConfig()),
        tiny_dataset,
        tmp_path / "c.pt",
        progress=False,
    )
    c = torch.load(tmp_path / "c.pt", weights_only=True)["tensors"]
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_turn_prob_turns_the_samples(tiny_dataset):
    from tacdex.perception.cnn.augment import AugmentConfig
    from tacdex.perception.cnn.data import DatasetEpisodes, EpisodeSamples

    # a look that changes nothing, so only the quarter turns tell the samples apart
    still = AugmentConfig(
        noise_std_max=0.0,
        gain_jitter=0.0,
        gradient_max=0.0,
        vignetting_max=0.0,
        blur_prob=0.0,
        jpeg_prob=0.0,
        marker_size_prob=0.0,
        zoom_max=0.0,
        hide_prob=0.0,
    )
    source = DatasetEpisodes(tiny_dataset)
    kept, turned = (
        EpisodeSamples(source, [0, 1], "contact", 3, still, 4, turn_prob=p)[1]["x"].numpy()
        for p in (0.0, 1.0)
    )
    for a, b in zip(kept, turned, strict=True):
        matches = [k for k in (1, 2, 3) if np.array_equal(np.rot90(a, k, axes=(1, 2)), b)]
        assert len(matches) == 1 and not np.array_equal(a, b)


def test_augmented_training_runs(tiny_dataset, tmp_path):
    from tacdex.perception.cnn.augment import AugmentConfig

    report = train_model(
        _config("contact", epochs=1, augment=AugmentConfig()),
        tiny_dataset,
        tmp_path / "c.pt",
        progress=False,
    )
    assert np.isfinite(report["history"][0]["train_loss"])


def test_train_cli(tiny_dataset, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command"))
    out = tmp_path / "cli.pt"
    args = parser.parse_args(
        [
            "train",
            "slip",
            "--data",
            str(tiny_dataset),
            "--epochs",
            "1",
            "--out",
            str(out),
            "--seed",
            "2",
            "--turn-prob",
            "0.75",
            "--quiet",
            "--json",
        ]
    )
    assert args.turn_prob == 0.75 and args.func(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["kind"] == "slip" and printed["epochs_run"] == 1 and out.is_file()
    assert not load_checkpoint(out, "slip")[0].flow  # the image channels by default
    flow_out = tmp_path / "flow.pt"
    flow_argv = ["train", "slip", "--data", str(tiny_dataset), "--epochs", "1"]
    args = parser.parse_args([*flow_argv, "--marker-flow", "--out", str(flow_out), "--quiet"])
    assert args.func(args) == 0
    model, meta = load_checkpoint(flow_out, "slip")
    assert model.flow and meta["input"]["channels"] == model.channels > 6
    with pytest.raises(SystemExit):
        parser.parse_args(["train", "slip", "--data", "x", "--epochs", "0"])
    for extra, name in ((["--clear-prob", "1.5"], "clear_prob"), (["--no-augment"], "--clear")):
        a = ["train", "contact", "--data", str(tiny_dataset), "--clear-prob", "0.2"]
        bad = parser.parse_args(a + extra)
        with pytest.raises(ConfigError, match=name):
            bad.func(bad)
    for extra, name in ((["--hard-prob", "-0.1"], "hard_prob"), (["--no-augment"], "--hard")):
        a = ["train", "contact", "--data", str(tiny_dataset), "--hard-prob", "0.5"]
        bad = parser.parse_args(a + extra)
        with pytest.raises(ConfigError, match=name):
            bad.func(bad)


def test_bad_training_input(tmp_path):
    with pytest.raises(ConfigError, match="kind"):
        TrainConfig(kind="depth")
    with pytest.raises(ConfigError, match="epochs"):
        TrainConfig(epochs=0)
    with pytest.raises(ConfigError, match="turn_prob"):
        TrainConfig(turn_prob=1.5)
    with pytest.raises(DatasetError, match="manifest"):
        train_model(_config("contact"), tmp_path, tmp_path / "x.pt", progress=False)
    with pytest.raises(DatasetError, match="at least 2"):
        split_episodes(1, 0.1, 0)
    train, val = split_episodes(20, 0.1, 0)
    assert sorted(train + val) == list(range(20)) and len(val) == 2


@pytest.fixture(scope="module")
def ddp_dataset(tmp_path_factory):
    """Twenty tiny episodes: two held out for validation, one for each rank."""
    import dataclasses

    root = tmp_path_factory.mktemp("cnn_ddp") / "data"
    generate_dataset(root, dataclasses.replace(TINY, episodes=20), workers=1, progress=False)
    return root


@pytest.mark.slow
def test_torchrun_two_processes(ddp_dataset, tmp_path):
    tiny_dataset = ddp_dataset
    out = tmp_path / "ddp.pt"
    # torchrun's own module, so the test never depends on what is on PATH
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_port",
        "29517",
        "-m",
        "tacdex.perception.cnn.cli",
        "train",
        "contact",
        "--data",
        str(tiny_dataset),
        "--epochs",
        "2",
        "--out",
        str(out),
        "--seed",
        "4",
        "--batch-episodes",
        "1",
        "--quiet",
        "--json",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(report_paths(out)[0].read_text())
    assert report["world_size"] == 2 and report["epochs_run"] == 2
    model, _ = load_checkpoint(out, "contact")
    assert sum(p.numel() for p in model.parameters()) == report["n_parameters"]
    # the report's validation metrics are those of the whole validation split (both ranks'
    # episodes), as one process evaluating the saved model finds them
    from tacdex.perception.cnn.data import DatasetEpisodes, EpisodeSamples
    from tacdex.perception.cnn.train import _evaluate

    n = report["episodes"]["train"] + report["episodes"]["validation"]
    _, val = split_episodes(n, 0.1, 4)
    assert len(val) == 2  # one per rank: the gathering is exercised
    data = EpisodeSamples(DatasetEpisodes(tiny_dataset, indices=val), val, "contact", 5, None)
    metrics = _evaluate(model, data, "contact")[2]
    assert metrics and set(metrics) == set(report["validation"])
    for k, v in metrics.items():
        assert abs(v - report["validation"][k]) < 1e-4, k
