"""A real sensor's frames (camera, video, image folder) through the simulator's interface:
replayed simulated frames must come back byte for byte and estimate the same."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from tacdex.errors import ConfigError, InputError
from tacdex.perception.calibration import Calibration
from tacdex.perception.estimator import OpenCVEstimator
from tacdex.perception.io import write_image
from tacdex.sensor import CameraConfig, CameraGelSlim, EndOfStream
from tacdex.sim import ImageOptions, ScriptedPress, TactileSensor, gelslim3, render_scripted


@pytest.fixture(scope="module")
def frames():
    sc = ScriptedPress(
        "box", (30.0, 20.0, 20.0), (math.pi / 4, 0.0, 0.3), press_m=5e-4, slide_m=(2e-3, 0.0),
        frames=8, approach_frames=2,
    )  # fmt: skip
    return render_scripted(sc, gelslim3(), ImageOptions(), seed=0)  # clean images


def _folder(path, frames, refs: int = 0):
    """An image folder of the frames (after ``refs`` copies of the reference), and the
    reference beside it as ``ref.png``."""
    path.mkdir(parents=True, exist_ok=True)
    for i in range(refs):  # untouched gel first: what the reference is made of
        write_image(path / f"f{i:03d}.png", frames[0].rgb_ref)
    for i, f in enumerate(frames):
        write_image(path / f"f{refs + i:03d}.png", f.rgb)
    write_image(path.parent / "ref.png", frames[0].rgb_ref)
    return path


def test_replayed_frames_are_the_frames_and_estimate_the_same(tmp_path, frames):
    folder = _folder(tmp_path / "seq", frames)
    cfg = CameraConfig(folder, reference=tmp_path / "ref.png", fps=30.0)
    with CameraGelSlim(cfg) as cam:
        assert isinstance(cam, TactileSensor)
        got = list(cam)
    assert len(got) == len(frames)
    a, b = OpenCVEstimator(), OpenCVEstimator()
    for i, (g, f) in enumerate(zip(got, frames, strict=True)):
        np.testing.assert_array_equal(g.rgb, f.rgb)
        np.testing.assert_array_equal(g.rgb_ref, f.rgb_ref)
        assert g.t_s == pytest.approx(i / 30.0)
        assert g.mm_per_px == 0.106 and not g.has_ground_truth and g.markers_px is None
        ea, eb = a.estimate(g), b.estimate(f)
        assert json.dumps(ea.contact.to_json()) == json.dumps(eb.contact.to_json())
        assert ea.slip.state == eb.slip.state


def test_the_reference_is_the_median_of_the_untouched_frames(tmp_path, frames):
    folder = _folder(tmp_path / "seq", frames, refs=5)
    with CameraGelSlim(CameraConfig(folder, reference_frames=5)) as cam:
        np.testing.assert_array_equal(cam.rgb_ref, frames[0].rgb_ref)
        first = cam.read()
        assert first.t_s == 0.0  # the reference frames are not part of the sequence
        np.testing.assert_array_equal(first.rgb, frames[0].rgb)
        assert len(list(cam)) == len(frames) - 1
        with pytest.raises(EndOfStream, match="no more frames"):
            cam.read()


def test_frames_are_rectified_with_the_calibration(tmp_path, frames):
    H, W = frames[0].rgb.shape[:2]
    h = np.array([[1.0, 0.02, 3.0], [0.01, 1.0, -2.0], [1e-5, 0.0, 1.0]])
    cal = Calibration(h, 0.1, (W, H), (10, 10), 100, 0.1, 1.5)
    cal.save(tmp_path / "cal.json")
    folder = _folder(tmp_path / "seq", frames)
    cfg = CameraConfig(folder, reference=tmp_path / "ref.png", calibration=tmp_path / "cal.json")
    with CameraGelSlim(cfg) as cam:
        f = cam.read()
    assert f.mm_per_px == pytest.approx(0.1)  # the calibration's scale
    np.testing.assert_array_equal(f.rgb, cal.rectify(frames[0].rgb))
    np.testing.assert_array_equal(f.rgb_ref, cal.rectify(frames[0].rgb_ref))


def test_a_video_recording_keeps_its_frame_rate(tmp_path, frames):
    images = [f.rgb[:, :426].copy() for f in frames]  # MJPG wants an even width
    for im in images:
        im[:32, :32] = (255, 0, 0)  # a red patch: RGB order survives the round trip
    H, W = images[0].shape[:2]
    path = tmp_path / "rec.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for im in images:
        writer.write(np.ascontiguousarray(im[:, :, ::-1]))
    writer.release()
    with CameraGelSlim(CameraConfig(path, reference_frames=1)) as cam:
        got = list(cam)
    assert cam.fps == pytest.approx(25.0)
    assert len(got) == len(frames) - 1  # the first made the reference
    assert [g.t_s for g in got] == pytest.approx([i / 25.0 for i in range(len(got))])
    # lossy (JPEG) frames: the frame that was written, in RGB order
    patch = got[0].rgb[4:28, 4:28].reshape(-1, 3).mean(0)
    assert patch[0] > 200 and patch[2] < 60
    a, b = got[0].rgb[32:].astype(float).ravel(), images[1][32:].astype(float).ravel()
    assert np.corrcoef(a, b)[0, 1] > 0.95


class _FakeCamera:
    """Stands in for ``cv2.VideoCapture(0)``: delivers BGR frames, then fails."""

    def __init__(self, images):
        self.images = list(images)
        self.released = False

    def isOpened(self):
        return True

    def read(self):
        if not self.images:
            return False, None
        return True, np.ascontiguousarray(self.images.pop(0)[:, :, ::-1])

    def get(self, prop):
        return 0.0

    def release(self):
        self.released = True


def test_a_live_camera_stamps_frames_with_the_clock(frames):
    fake = _FakeCamera([frames[0].rgb_ref] * 3 + [f.rgb for f in frames[:3]])
    cam = CameraGelSlim(CameraConfig(0, reference_frames=3), capture=fake)
    got = list(cam)
    cam.close()
    assert fake.released and len(got) == 3
    np.testing.assert_array_equal(got[0].rgb, frames[0].rgb)  # RGB, not BGR
    t = [g.t_s for g in got]
    assert t == sorted(t) and t[0] >= 0.0


def test_bad_sources_and_settings_are_refused(tmp_path, frames):
    with pytest.raises(InputError, match="not found"):
        CameraGelSlim(CameraConfig(tmp_path / "missing"))
    write_image(tmp_path / "one.png", frames[0].rgb)
    with pytest.raises(InputError, match="single image"):
        CameraGelSlim(CameraConfig(tmp_path / "one.png"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no image files"):
        CameraGelSlim(CameraConfig(tmp_path / "empty"))
    with pytest.raises(EndOfStream):  # too few frames for the reference
        CameraGelSlim(CameraConfig(_folder(tmp_path / "x" / "seq", frames[:2]), reference_frames=5))
    for kwargs in ({"source": -1}, {"source": True}, {"source": 0, "reference_frames": 0}):
        with pytest.raises(ConfigError):
            CameraConfig(**kwargs)
    for kwargs in ({"mm_per_px": 0.0}, {"mm_per_px": math.nan}, {"fps": -5.0}):
        with pytest.raises(ConfigError):
            CameraConfig(0, **kwargs)
    small = tmp_path / "small"
    small.mkdir()
    write_image(small / "a.png", frames[0].rgb[:100, :100])
    write_image(tmp_path / "ref.png", frames[0].rgb_ref)
    cam = CameraGelSlim(CameraConfig(small, reference=tmp_path / "ref.png"))
    with pytest.raises(InputError, match="reference is"):
        cam.read()
