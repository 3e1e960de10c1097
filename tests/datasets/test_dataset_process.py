"""Offline processing plumbing: every frame estimated once, in order, index beside estimates."""

from __future__ import annotations

import json

import cv2
import h5py
import numpy as np
import pytest
from dataset_synthetic import write_synthetic_dataset

from tacdex.datasets.process import process_dataset, process_images
from tacdex.datasets.report import line_errors
from tacdex.errors import ConfigError, DatasetError


class DiffEstimator:
    """Independent, checkable estimator: mean |rgb - ref| and a per-sequence frame counter."""

    name = "diff-test"

    def __init__(self) -> None:
        self.count = 0

    def reset(self) -> None:
        self.count = 0

    def __call__(self, rgb, rgb_ref, mm_per_px, markers_px=None, markers_ref_px=None):
        self.count += 1
        diff = np.abs(rgb.astype(np.int16) - rgb_ref.astype(np.int16)).mean()
        return {
            "area_mm2": float(diff),
            "contact": diff > 85.0,
            "contact_type": 1 + self.count % 3,  # line, patch, point in turn
            "slip_state": (self.count - 1) % 4,
            "line": (0.1, 1e-3, 2e-3),
        }


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("proc") / "ds"
    episodes = write_synthetic_dataset(folder, seed=5, shards=2, episodes_per_shard=3, frames=4)
    return folder, episodes


@pytest.mark.parametrize("workers", [1, 2])
def test_process_dataset_matches_direct_computation(dataset, tmp_path, workers):
    folder, episodes = dataset
    out = tmp_path / "results.h5"
    summary = process_dataset(folder, out, workers=workers, estimator=DiffEstimator)
    assert summary["frames"] == 24
    want = np.concatenate(
        [
            np.abs(a["rgb"].astype(np.int16) - a["rgb_ref"].astype(np.int16)).mean(axis=(1, 2, 3))
            for a, _ in episodes
        ]
    )
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["format"]) == "tacdex-results"
        np.testing.assert_allclose(f["estimates/area_mm2"][()], want)
        np.testing.assert_array_equal(f["estimates/slip_state"][()], np.tile(np.arange(4), 6))
        np.testing.assert_array_equal(f["index/episode"][()], np.repeat(np.arange(6), 4))
        np.testing.assert_array_equal(f["index/shard"][()], np.repeat([0, 1], 12))
        np.testing.assert_array_equal(f["index/row"][()], np.tile(np.arange(12), 2))
        assert np.isnan(f["estimates/centroid_px"][()]).all()  # not estimated -> fill value
    # the report's slip accuracy equals a direct count against the stored truth
    truth = np.concatenate([a["slip_state"] for a, _ in episodes])
    metrics = json.loads((tmp_path / "results.report.json").read_text())
    assert metrics["slip_accuracy"] == pytest.approx(np.mean(truth == np.tile(np.arange(4), 6)))
    assert np.sum(metrics["slip_confusion"]["counts"]) == 24
    # ... and its contact type accuracy a direct count over the frames in contact (the
    # synthetic episodes' contact lines are all finite: every contact frame is a line)
    estimated = np.tile(1 + np.arange(1, 5) % 3, 6)
    touching = truth != 0
    assert np.all(np.isfinite(np.concatenate([a["contact_line"] for a, _ in episodes])))
    want_type = np.mean(estimated[touching] == 1)
    assert metrics["contact_type_accuracy"] == pytest.approx(want_type)
    assert (tmp_path / "results.report.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_line_errors_handle_direction_wrap():
    est = np.array([[np.pi / 2 - 0.01, 0.002, 0.0], [0.3, -0.001, 0.0]])
    true = np.array([[-np.pi / 2 + 0.01, -0.002, 0.0], [0.25, -0.0015, 0.0]])
    angle, offset = line_errors(est, true)
    np.testing.assert_allclose(angle, [0.02, 0.05], atol=1e-12)
    np.testing.assert_allclose(offset, [0.0, 0.0005], atol=1e-12)


def test_process_refuses_to_overwrite_foreign_file(dataset, tmp_path):
    folder, _ = dataset
    precious = tmp_path / "precious.h5"
    precious.write_bytes(b"user data")
    with pytest.raises(DatasetError, match="refusing to overwrite"):
        process_dataset(folder, precious, workers=1, estimator=DiffEstimator)
    assert precious.read_bytes() == b"user data"
    with pytest.raises(ConfigError, match="workers"):
        process_dataset(folder, tmp_path / "r.h5", workers=0)


def test_process_image_folder_without_ground_truth(dataset, tmp_path):
    _, episodes = dataset
    arrays = episodes[0][0]
    frames_dir = tmp_path / "frames"
    frames_dir.mkdir()
    for i, rgb in enumerate(arrays["rgb"]):
        cv2.imwrite(str(frames_dir / f"f{i:03d}.png"), rgb[:, :, ::-1])
    ref = tmp_path / "ref.png"
    cv2.imwrite(str(ref), arrays["rgb_ref"][:, :, ::-1])
    out = tmp_path / "real.h5"
    summary = process_images(frames_dir, ref, out, mm_per_px=0.1, estimator=DiffEstimator)
    assert summary["frames"] == 4
    want = np.abs(arrays["rgb"].astype(np.int16) - arrays["rgb_ref"].astype(np.int16)).mean(
        axis=(1, 2, 3)
    )
    with h5py.File(out, "r") as f:
        np.testing.assert_allclose(f["estimates/area_mm2"][()], want)
        np.testing.assert_array_equal(f["estimates/slip_state"][()], [0, 1, 2, 3])  # one sequence
        assert json.loads(f.attrs["files"]) == [f"f{i:03d}.png" for i in range(4)]
        assert f.attrs["has_ground_truth"] == 0
    assert not (tmp_path / "real.report.json").exists()


def test_process_video_without_ground_truth(dataset, tmp_path):
    _, episodes = dataset
    arrays = episodes[1][0]
    h, w = arrays["rgb"].shape[1:3]
    video = tmp_path / "seq.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (w, h))
    if not writer.isOpened():
        pytest.skip("OpenCV build cannot write MJPG video")
    for rgb in arrays["rgb"]:
        writer.write(np.ascontiguousarray(rgb[:, :, ::-1]))
    writer.release()
    ref = tmp_path / "ref.png"
    cv2.imwrite(str(ref), arrays["rgb_ref"][:, :, ::-1])
    out = tmp_path / "video.h5"
    summary = process_images(video, ref, out, mm_per_px=0.1, estimator=DiffEstimator)
    assert summary["frames"] == len(arrays["rgb"])
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["source_kind"]) == "video"
        np.testing.assert_array_equal(f["index/frame"][()], np.arange(len(arrays["rgb"])))
        np.testing.assert_array_equal(f["estimates/slip_state"][()], np.arange(4) % 4)


def test_process_dataset_cnn_family_matches_frame_by_frame(dataset, tmp_path):
    """``--estimator cnn`` runs the batched episode path; it must equal per-frame estimates."""
    from tacdex.datasets.estimators import EstimatorFamily, PerceptionEstimator

    folder, episodes = dataset
    out = tmp_path / "cnn.h5"
    summary = process_dataset(folder, out, workers=1, estimator=EstimatorFamily("cnn"))
    assert summary["frames"] == 24
    single = PerceptionEstimator("cnn")
    want_line, want_slip = [], []
    for arrays, _ in episodes:
        single.reset()
        for rgb in arrays["rgb"]:
            row = single(rgb, arrays["rgb_ref"], 0.106)
            want_line.append(row.get("line", (np.nan,) * 3))
            want_slip.append(row["slip_state"])
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["estimator"]) == "perception-cnn"
        est = f["estimates"]
        # equal up to float32 round-off: a batch of frames through the network is not
        # bitwise the same as one frame at a time. float32 eps is ~1.2e-7 of the network's
        # outputs (order one), so near-zero values need an absolute tolerance in each unit:
        # 1e-6 rad for the angle, 1e-9 m for offset and length (millimetre-sized).
        line, want = est["line"][:], np.array(want_line)
        np.testing.assert_allclose(line[:, 0], want[:, 0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(line[:, 1:], want[:, 1:], rtol=1e-6, atol=1e-9)
        np.testing.assert_array_equal(est["slip_state"][:], np.array(want_slip))


def test_unknown_estimator_family_is_named():
    from tacdex.datasets.estimators import EstimatorFamily

    with pytest.raises(ConfigError, match="estimator"):
        EstimatorFamily("sift")


def test_process_cli_names_a_missing_source(tmp_path, capsys):
    from tacdex.cli import main

    missing = tmp_path / "nothing-here"
    assert main(["dataset", "process", str(missing), "--out", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err
    assert f"SOURCE not found: {missing}" in err
    assert not (tmp_path / "r.h5").exists()


def test_true_contact_types_by_shape():
    from tacdex.datasets.estimators import CONTACT_TYPES
    from tacdex.datasets.report import true_contact_types

    nan = np.nan
    truth = {
        "slip_state": np.array([0, 1, 2, 3, 1], np.uint8),
        "contact_line": np.array([[nan] * 3, [0.1, 0.0, 0.02], [nan] * 3, [nan] * 3, [nan] * 3]),
        "object_kind": np.array([0, 0, 2, 0, 1]),  # box, box, sphere, box, cylinder
    }
    names = [CONTACT_TYPES[c] for c in true_contact_types(truth)]
    assert names == ["none", "line", "point", "patch", "patch"]
