"""Generation with the real simulator: round trip, determinism, resume, Ray, bad arguments."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from tacdex.datasets.cli import main as cli_main
from tacdex.datasets.config import GeneratorConfig
from tacdex.datasets.generate import episode_seed, generate_dataset
from tacdex.datasets.info import dataset_info
from tacdex.datasets.schema import FRAME_DTYPES, SIM_FRAME_KEYS
from tacdex.datasets.shard import ShardReader
from tacdex.datasets.verify import verify_dataset
from tacdex.errors import ConfigError, DatasetError

#: A tiny dataset: GelSight Mini at half resolution, few frames, few episodes.
TINY = {"sensor": "gelsight_mini", "image_scale": 0.5, "frames_per_episode": 4}
TINY_ARGS = ["--sensor", "gelsight_mini", "--image-scale", "0.5", "--frames", "4", "--quiet"]


def _hashes(manifest: dict) -> list[str]:
    return [s["sha256"] for s in manifest["shards"]]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny dataset generated with one worker."""
    config = GeneratorConfig(seed=7, episodes=6, episodes_per_shard=2, **TINY)
    root = tmp_path_factory.mktemp("gen") / "ref"
    return config, root, generate_dataset(root, config, workers=1, progress=False)


def test_round_trip_equals_simulator_frames(reference):
    from tacdex.datasets.episodes import render_episode

    config, root, manifest = reference
    assert manifest["n_episodes"] == 6 and manifest["n_frames"] == 6 * 4
    with ShardReader(root / "shard-00001.h5") as reader:
        for j, episode in enumerate(config.shard_episodes(1)):
            seed = episode_seed(config.seed, episode)
            assert int(reader.episodes("seed")[j]) == seed
            direct, params = render_episode(seed, config)  # rendered again, in this process
            stored = reader.episode_arrays(j)
            for key in SIM_FRAME_KEYS:
                want = np.asarray(direct[key]).astype(FRAME_DTYPES[key])
                np.testing.assert_array_equal(stored[key], want, err_msg=key)
            np.testing.assert_array_equal(stored["rgb_ref"], direct["rgb_ref"])
            np.testing.assert_array_equal(stored["markers_ref_px"], direct["markers_ref_px"])
            for key, value in params.items():
                np.testing.assert_array_equal(reader.episodes(key)[j], value)
    assert verify_dataset(root) == []


def test_deterministic_across_worker_counts(reference, tmp_path):
    config, _, manifest = reference
    again = generate_dataset(tmp_path / "w2", config, workers=2, progress=False)
    assert _hashes(again) == _hashes(manifest)
    other = generate_dataset(
        tmp_path / "s8", GeneratorConfig(**{**config.to_dict(), "seed": 8}), progress=False
    )
    assert not set(_hashes(other)) & set(_hashes(manifest))


def test_info_counts_labels(reference):
    config, root, _ = reference
    info = dataset_info(root)
    assert info["n_frames"] == 24 and info["n_episodes"] == 6 and info["n_shards"] == 3
    assert sum(info["slip_state"].values()) == 24
    assert sum(info["object_kind"].values()) == 6
    assert info["image"]["height_px"] == config.sensor_config().height_px


def test_rerun_is_a_no_op(reference):
    config, root, manifest = reference
    before = {p.name: p.stat().st_mtime_ns for p in root.glob("shard-*.h5")}
    new = []
    again = generate_dataset(root, config, workers=1, progress=False, on_shard=new.append)
    assert new == [] and _hashes(again) == _hashes(manifest)
    assert {p.name: p.stat().st_mtime_ns for p in root.glob("shard-*.h5")} == before


def test_kill_and_resume_gives_identical_content(tmp_path):
    config = GeneratorConfig(seed=3, episodes=10, episodes_per_shard=1, **TINY)
    expected = generate_dataset(tmp_path / "ref", config, workers=2, progress=False)
    out = tmp_path / "killed"
    cmd = [
        sys.executable,
        "-m",
        "tacdex.datasets.cli",
        "dataset",
        "generate",
        "--out",
        str(out),
        "--episodes",
        "10",
        "--episodes-per-shard",
        "1",
        "--workers",
        "1",
        "--seed",
        "3",
        *TINY_ARGS,
    ]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while len(list(out.glob("shard-*.h5"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.005)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = {p.name: p.stat().st_ino for p in out.glob("shard-*.h5")}
    assert 2 <= len(done_before) < 10, "the run must be killed mid-way"
    assert not (out / "manifest.json").exists()
    assert verify_dataset(out)[0].file == "manifest.json"  # unfinished: no manifest
    new = []
    resumed = generate_dataset(out, config, workers=2, progress=False, on_shard=new.append)
    assert _hashes(resumed) == _hashes(expected)
    assert len(new) == 10 - len(done_before)  # only unfinished shards were redone
    assert {e["file"] for e in new}.isdisjoint(done_before)
    assert {
        p.name: p.stat().st_ino for p in out.glob("shard-*.h5") if p.name in done_before
    } == done_before
    assert verify_dataset(out) == []
    assert not list(out.glob("*.tmp-*"))


def test_ray_backend_gives_identical_content(reference, tmp_path):
    ray = pytest.importorskip("ray")
    config, _, manifest = reference
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        out = generate_dataset(tmp_path / "ray", config, workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    assert _hashes(out) == _hashes(manifest)


def test_bad_arguments_never_touch_data(reference, tmp_path, capsys):
    config, root, _ = reference
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"precious")
    with pytest.raises(DatasetError, match="not a tacdex dataset"):
        generate_dataset(foreign, config, progress=False)
    assert (
        cli_main(["dataset", "generate", "--out", str(foreign), "--episodes", "2", *TINY_ARGS]) == 2
    )
    assert "refusing to write" in capsys.readouterr().err
    assert sorted(p.name for p in foreign.iterdir()) == ["holiday.jpg"]
    assert (foreign / "holiday.jpg").read_bytes() == b"precious"

    assert cli_main(["dataset", "generate", "--out", str(tmp_path / "z"), "--episodes", "0"]) == 2
    assert "--episodes=0" in capsys.readouterr().err
    assert not (tmp_path / "z").exists()
    with pytest.raises(ConfigError, match="episodes"):
        GeneratorConfig(episodes=0)

    a_file = tmp_path / "file.h5"
    a_file.write_bytes(b"x")
    with pytest.raises(DatasetError, match="not a folder"):
        generate_dataset(a_file, config, progress=False)

    before = {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()}
    other = GeneratorConfig(**{**config.to_dict(), "frames_per_episode": 5})
    with pytest.raises(DatasetError, match="frames_per_episode"):
        generate_dataset(root, other, progress=False)
    assert {p.name: p.read_bytes() for p in root.iterdir() if p.is_file()} == before

    with pytest.raises(ConfigError, match="backend"):
        generate_dataset(tmp_path / "b", config, backend="spark")
    with pytest.raises(ConfigError, match="workers"):
        generate_dataset(tmp_path / "b", config, workers=0)


def test_cli_verify_and_info(reference, tmp_path, capsys):
    import shutil

    _, root, _ = reference
    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    assert cli_main(["dataset", "verify", str(copy)]) == 0
    assert cli_main(["dataset", "info", str(copy)]) == 0
    assert json.loads(capsys.readouterr().out.split("\n", 1)[1])["n_frames"] == 24
    shard = copy / "shard-00002.h5"
    data = bytearray(shard.read_bytes())
    data[-100] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert cli_main(["dataset", "verify", str(copy)]) == 1
    assert "shard-00002.h5: damaged" in capsys.readouterr().err
    Path(shard).unlink()
    assert cli_main(["dataset", "verify", str(copy), "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and report["problems"][0]["file"] == "shard-00002.h5"


def _direct_estimates(est, root, config, shard: int, episode: np.ndarray):
    """(results row, the estimate) of every frame of ``shard``, estimated episode by
    episode in this process; ``episode`` is the results file's episode index."""
    with ShardReader(root / f"shard-{shard:05d}.h5") as reader:
        for j in range(reader.n_episodes):
            arrays = reader.episode_arrays(j)
            est.reset()
            rows = np.flatnonzero(episode == config.shard_episodes(shard)[j])
            for i, row in enumerate(rows):
                yield row, est(arrays["rgb"][i], arrays["rgb_ref"], float(arrays["mm_per_px"]))


def test_process_with_perception_equals_direct_estimates(reference, tmp_path, capsys):
    from tacdex.datasets.estimators import PerceptionEstimator
    from tacdex.datasets.process import process_dataset

    config, root, _ = reference
    out = tmp_path / "results.h5"
    summary = process_dataset(root, out, workers=2)
    assert summary["frames"] == 24
    with h5py.File(out, "r") as f:
        line = f["estimates/line"][()]
        slip = f["estimates/slip_state"][()]
        contact = f["estimates/contact"][()]
        episode = f["index/episode"][()]
    # the same estimator run directly over shard 1, episode by episode, in this process
    for row, direct in _direct_estimates(PerceptionEstimator(), root, config, 1, episode):
        assert contact[row] == direct["contact"]
        assert slip[row] == direct["slip_state"]
        np.testing.assert_array_equal(line[row], direct.get("line", np.full(3, np.nan)))
    report = json.loads((tmp_path / "results.report.json").read_text())
    assert report["frames"] == 24 and sum(map(sum, report["slip_confusion"]["counts"])) == 24
    assert (
        cli_main(
            ["dataset", "process", str(root), "--out", str(tmp_path / "r2.h5"), "--workers", "1"]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["frames"] == 24


def test_process_takes_the_slip_network_and_records_it(reference, tmp_path, capsys):
    from tacdex.datasets.estimators import EstimatorFamily, PerceptionEstimator
    from tacdex.datasets.process import process_dataset
    from tacdex.errors import ConfigError

    config, root, _ = reference
    slips = {}
    for network in (None, "frame"):
        out = tmp_path / f"results-{network}.h5"
        process_dataset(root, out, workers=1, estimator=EstimatorFamily(slip_network=network))
        with h5py.File(out, "r") as f:
            assert json.loads(f.attrs["slip_network"]) == (network or "markers")
            slips[network] = f["estimates/slip_state"][()]
            episode = f["index/episode"][()]
    # the frame network's states, run directly over shard 0 in this process
    est = PerceptionEstimator(slip_network="frame")
    for row, direct in _direct_estimates(est, root, config, 0, episode):
        assert slips["frame"][row] == direct["slip_state"]
    with pytest.raises(ConfigError, match="slip_network"):
        EstimatorFamily("cnn", slip_network="markers")
    with pytest.raises(ConfigError, match="slip_network"):
        EstimatorFamily(slip_network="pixels")
    args = ["dataset", "process", str(root), "--out", str(tmp_path / "r3.h5"), "--workers", "1"]
    code = cli_main([*args, "--slip-network", "frame", "--no-report"])
    assert code == 0
    with h5py.File(tmp_path / "r3.h5", "r") as f:
        assert json.loads(f.attrs["slip_network"]) == "frame"
        np.testing.assert_array_equal(f["estimates/slip_state"][()], slips["frame"])


def test_eval_scenarios_are_the_eval_draw(tmp_path, capsys):
    """``--scenarios eval``: each episode is the case ``tacdex eval``'s draw gives from the
    episode's seed, rendered on the dataset's sensor (the case's own marker radius aside)."""
    from tacdex.perception.scenarios import draw_case, sample_cases
    from tacdex.sim.frame import stack_frames
    from tacdex.sim.scripted import render_scripted

    # the draw sample_cases repeats: a stream of seed S gives its first case
    assert draw_case(np.random.default_rng(11)) == sample_cases(11, 1)[0]

    root = tmp_path / "eval"
    args = ["--sensor", "gelsight_mini", "--image-scale", "0.5", "--frames", "12", "--quiet"]
    argv = ["dataset", "generate", "--out", str(root), "--episodes", "3", "--workers", "1"]
    assert cli_main([*argv, "--seed", "5", "--scenarios", "eval", *args]) == 0
    capsys.readouterr()
    config = GeneratorConfig(
        seed=5,
        episodes=3,
        sensor="gelsight_mini",
        image_scale=0.5,
        frames_per_episode=12,
        scenarios="eval",
    )
    stored = json.loads((root / "dataset.json").read_text())["config"]
    assert GeneratorConfig.from_dict(stored) == config and stored["scenarios"] == "eval"
    # the default is left out of the stored configuration, as before the option existed
    assert "scenarios" not in GeneratorConfig().to_dict()
    with ShardReader(root / "shard-00000.h5") as reader:
        for j in range(3):
            seed = episode_seed(config.seed, j)
            case = draw_case(np.random.default_rng(seed), 10, 2, config.sensor_config())
            want = stack_frames(
                render_scripted(case.scenario, config.sensor_config(), case.options, seed=case.seed)
            )
            got = reader.episode_arrays(j)
            assert len(got["rgb"]) == 12  # 2 frames press in, 10 hold and slide
            np.testing.assert_array_equal(got["rgb"], want["rgb"])
            np.testing.assert_array_equal(got["rgb_ref"], want["rgb_ref"])
            np.testing.assert_array_equal(got["slip_state"], want["slip_state"])
            # sizes pass through m and back: equal to rounding
            np.testing.assert_allclose(got["contact_line"], want["contact_line"], atol=1e-6)
            assert reader.episodes("friction")[j] == case.scenario.friction
            assert reader.episodes("noise_std")[j] == case.options.noise_std
    with pytest.raises(ConfigError, match="scenarios"):
        GeneratorConfig(scenarios="holdout")
