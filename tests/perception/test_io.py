"""Bad input gives clear errors naming the problem; images round-trip through files."""

from __future__ import annotations

import numpy as np
import pytest

from tacdex.errors import InputError
from tacdex.perception.estimator import OpenCVEstimator, estimate_frame
from tacdex.perception.io import iter_sequence, read_image, validate_pair, write_image


def _img(h: int = 64, w: int = 80) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_roundtrip_png(tmp_path):
    img = _img()
    write_image(tmp_path / "a.png", img)
    assert np.array_equal(read_image(tmp_path / "a.png"), img)


@pytest.mark.parametrize(
    ("image", "words"),
    [
        (np.zeros((64, 80, 3), np.float32), "dtype uint8"),
        (np.zeros((64, 80, 4), np.uint8), "shape (H, W, 3)"),
        (np.zeros((0, 80, 3), np.uint8), "empty"),
        (np.full((64, 80, 3), np.nan, np.float32), "non-finite"),
        (np.zeros((8, 8, 3), np.uint8), "too small"),
        ([[1, 2], [3, 4]], "numpy array"),
    ],
)
def test_bad_images_are_named(image, words):
    with pytest.raises(InputError, match=words.replace("(", r"\(").replace(")", r"\)")):
        estimate_frame(image, _img(), 0.106)


def test_reference_of_another_size():
    with pytest.raises(InputError, match="reference image has shape"):
        validate_pair(_img(64, 80), _img(60, 80))
    with pytest.raises(InputError, match="reference image has shape"):
        OpenCVEstimator().estimate_images(_img(64, 80), _img(64, 90), 0.106)


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), "abc"])
def test_bad_scale(scale):
    with pytest.raises(InputError, match="mm_per_px"):
        estimate_frame(_img(), _img(), scale)


def test_unreadable_and_missing_files(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"this is not an image")
    with pytest.raises(InputError, match="cannot decode"):
        read_image(bad)
    with pytest.raises(InputError, match="not found"):
        read_image(tmp_path / "missing.png")
    (tmp_path / "empty.jpg").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_image(tmp_path / "empty.jpg")
    with pytest.raises(InputError, match="no image files"):
        list(iter_sequence(_empty_dir(tmp_path)))


def _empty_dir(tmp_path):
    d = tmp_path / "empty_dir"
    d.mkdir()
    return d


def test_sequence_folder_in_name_order(tmp_path):
    imgs = [_img() for _ in range(3)]
    for i, im in enumerate(imgs):
        im[0, 0] = i
        write_image(tmp_path / f"f{i:03d}.png", im)
    got = list(iter_sequence(tmp_path))
    assert [int(g[0, 0, 0]) for g in got] == [0, 1, 2]


def test_video_sequence(tmp_path):
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (80, 64))
    assert writer.isOpened()
    for i in range(4):
        writer.write(np.full((64, 80, 3), 40 * i, np.uint8))
    writer.release()
    frames = list(iter_sequence(path))
    assert len(frames) == 4 and frames[0].shape == (64, 80, 3)
    assert abs(int(frames[3].mean()) - 120) <= 3
    (tmp_path / "broken.avi").write_bytes(b"not a video")
    with pytest.raises(InputError, match="video"):
        list(iter_sequence(tmp_path / "broken.avi"))
