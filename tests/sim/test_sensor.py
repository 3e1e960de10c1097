"""Sensor configs, determinism, the golden image, pybullet forces and input checks."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb
import pytest

from tacdex.errors import ConfigError, SimulationError
from tacdex.sim import (
    Box,
    GelSlimModel,
    ImageOptions,
    PybulletGelSlim,
    ScriptedPress,
    Sphere,
    create_object,
    create_palm,
    gelsight_mini,
    gelslim3,
    render_scripted,
    sensor_config,
)
from tacdex.sim.transforms import pose

GOLDEN = Path(__file__).parent.parent / "golden" / "box_edge_noisy.png"
FAILURES = Path(__file__).parent.parent / "_failures"

SCENES = {
    "box": ScriptedPress(
        object="box",
        size_mm=(20.0, 25.0, 15.0),
        rpy_rad=(math.pi / 4, 0, 0.4),
        offset_m=(0.001, 0.0),
        press_m=0.5e-3,
        slide_m=(0.001, 0.0005),
        twist_rad=0.05,
        friction=0.6,
        frames=6,
    ),
    "cylinder": ScriptedPress(
        object="cylinder",
        size_mm=(16.0, 30.0),
        rpy_rad=(0.0, 0.0, -0.3),
        offset_m=(0.0, 0.001),
        press_m=0.4e-3,
        slide_m=(0.0, 0.001),
        friction=0.8,
        frames=6,
    ),
    "sphere": ScriptedPress(
        object="sphere",
        size_mm=(12.0,),
        rpy_rad=(0.0, 0.0, 0.0),
        press_m=0.5e-3,
        slide_m=(0.0008, 0.0),
        twist_rad=0.1,
        friction=0.5,
        frames=6,
    ),
}


def test_published_sensor_parameters():
    g = gelslim3()
    assert (g.height_px, g.width_px, g.mm_per_px, g.fps, g.marker_pitch_mm) == (
        320,
        427,
        0.106,
        90.0,
        1.6,
    )
    m = gelsight_mini()
    assert (m.height_px, m.width_px, m.mm_per_px, m.marker_grid) == (240, 320, 0.0634, (7, 9))
    assert len(GelSlimModel(m).markers_ref_px) == 63
    pitch = np.diff(np.unique(GelSlimModel(g).markers_ref_px[:, 0]))
    assert np.allclose(pitch * g.mm_per_px, 1.6)


@pytest.mark.parametrize("name", sorted(SCENES))
def test_every_scene_is_deterministic(name):
    a = render_scripted(SCENES[name], options=ImageOptions.noisy(), seed=3)
    b = render_scripted(SCENES[name], options=ImageOptions.noisy(), seed=3)
    c = render_scripted(SCENES[name], options=ImageOptions.noisy(), seed=4)
    for fa, fb in zip(a, b, strict=True):
        for key, va in fa.as_dict().items():
            np.testing.assert_array_equal(np.asarray(va), np.asarray(getattr(fb, key)), err_msg=key)
    assert not np.array_equal(a[-1].rgb, c[-1].rgb)
    np.testing.assert_array_equal(a[-1].depth_mm, c[-1].depth_mm)  # physics ignores the seed


def test_gelsight_mini_renders_contacts():
    frames = render_scripted(SCENES["sphere"], config=gelsight_mini())
    assert frames[0].rgb.shape == (240, 320, 3)
    assert frames[0].contact_mask.sum() > 100


def test_golden_image():
    """The noisy render of a fixed scene matches the stored image within an RMS tolerance.

    Regenerate with TACDEX_UPDATE_GOLDEN=1 after an intended change of the renderer.
    """
    frame = render_scripted(SCENES["box"], options=ImageOptions.noisy(), seed=11)[-1]
    actual = frame.rgb
    if os.environ.get("TACDEX_UPDATE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        cv2.imwrite(str(GOLDEN), actual[..., ::-1])
    expected = cv2.imread(str(GOLDEN))[..., ::-1]
    rms = float(np.sqrt(np.mean((actual.astype(float) - expected.astype(float)) ** 2)))
    if rms > 1.0:
        FAILURES.mkdir(exist_ok=True)
        diff = np.clip(np.abs(actual.astype(int) - expected.astype(int)) * 8, 0, 255)
        for name, img in (("expected", expected), ("actual", actual), ("diff", diff)):
            cv2.imwrite(str(FAILURES / f"golden_{name}.png"), img.astype(np.uint8)[..., ::-1])
    assert rms <= 1.0, f"RMS {rms:.2f} > 1.0; see {FAILURES}/golden_*.png"


def test_normal_force_agrees_with_pybullet_at_rest():
    """A box resting on an upward palm: the sensor reads the weight pybullet resolves."""
    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        model = GelSlimModel()
        palm = create_palm(client, model, pose(None, (0, 0, 0.1)))
        pb.changeDynamics(
            palm, -1, contactStiffness=2000, contactDamping=30, physicsClientId=client
        )
        box = Box((0.02, 0.015, 0.01))
        mass = 0.15
        obj = create_object(client, box, pose(None, (0, 0, 0.1051)), mass=mass)
        sensor = PybulletGelSlim(client, palm, model, force_source="pybullet")
        sensor.track(obj, box, 0.5)
        for _ in range(480):
            pb.stepSimulation(physicsClientId=client)
        frame = sensor.read()
        assert frame.normal_force_n == pytest.approx(mass * 9.81, rel=0.01)
        assert frame.contact_mask.sum() > 0.5 * (20 * 15) / 0.106**2
        # The resting box's pose in S is what pybullet says: flat on the gel, sunk in it.
        assert abs(frame.object_pose_in_sensor[2, 3] - 0.005) < 1e-3
    finally:
        pb.disconnect(client)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"object": "cone"}, "object"),
        ({"object": "box", "size_mm": (10.0, -1.0, 5.0)}, "size_mm"),
        ({"object": "sphere", "size_mm": (0.0,)}, "size_mm"),
        ({"object": "box", "size_mm": (10.0, 10.0)}, "size_mm"),
        ({"press_m": float("nan")}, "press_m"),
        ({"press_m": -1e-3}, "press_m"),
        ({"rpy_rad": (0.0, float("nan"), 0.0)}, "rpy"),
        ({"offset_m": (float("inf"), 0.0)}, "offset"),
        ({"friction": 0.0}, "friction"),
        ({"frames": 0}, "frames"),
    ],
)
def test_bad_scenarios_name_the_problem(kwargs, field):
    with pytest.raises(ConfigError) as err:
        ScriptedPress(**kwargs)
    assert err.value.field.startswith(field)


def test_press_deeper_than_gel_is_refused():
    with pytest.raises(ConfigError, match="gel thickness"):
        render_scripted(ScriptedPress(press_m=3.5e-3))
    model = GelSlimModel()
    with pytest.raises(SimulationError, match="through the"):
        model.render(Sphere(0.01), pose(None, (0, 0, 0.01 - 3.2e-3)))


def test_a_saturating_gel_bottoms_out_at_its_thickness():
    """``saturate=True``: an object pushed through the gel meets the rigid backing; the
    indentation is capped at the gel thickness there and the frame still renders."""
    sphere, thick = Sphere(0.01), gelslim3().gel_thickness_mm
    deep = GelSlimModel(saturate=True).render(sphere, pose(None, (0, 0, 0.01 - 3.4e-3)))
    assert deep.depth_mm.max() == pytest.approx(thick, abs=1e-5)
    flat = deep.depth_mm >= thick - 1e-5
    # the capped region is the sphere's cap below the backing: radius sqrt(2 R e - e^2)
    e = 0.4e-3
    r_px = math.sqrt(2 * 0.01 * e - e * e) / gelslim3().m_per_px
    assert flat.sum() == pytest.approx(math.pi * r_px**2, rel=0.1)
    shallow = GelSlimModel(saturate=True).render(sphere, pose(None, (0, 0, 0.01 - 1e-3)))
    plain = GelSlimModel().render(sphere, pose(None, (0, 0, 0.01 - 1e-3)))
    np.testing.assert_array_equal(shallow.depth_mm, plain.depth_mm)  # no effect above it


def test_nan_pose_and_bad_config_are_refused():
    with pytest.raises(ConfigError, match="X_SO"):
        GelSlimModel().render(Sphere(0.01), np.full((4, 4), np.nan))
    with pytest.raises(ConfigError, match="mm_per_px"):
        gelslim3().with_(mm_per_px=-0.1)
    with pytest.raises(ConfigError, match="height_px"):
        gelslim3().with_(height_px=3)
    with pytest.raises(ConfigError, match="sensor"):
        sensor_config("digit")
    with pytest.raises(ConfigError, match="noise_std"):
        ImageOptions(noise_std=-1.0)
