"""The render benchmark: the demo's box-edge interaction, timed against pybullet's camera.

Scene (fixed, so the figure means something): a 30 mm box edge pressed 0.5 mm across the
gel at 30 deg, then sliding 2 mm and twisting 5 deg over 100 frames, image noise on. ``fps``
counts every frame of it with its ground truth, pose queries through pybullet included;
``fps_pybullet_camera`` times ``getCameraImage`` (TinyRenderer) of the same view at the same
resolution in the same process and run.
"""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pybullet as pb

from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.pybullet_sensor import PybulletGelSlim, create_object, create_palm
from tacdex.sim.scripted import ScriptedPress
from tacdex.sim.sensor_model import GelSlimModel
from tacdex.sim.transforms import pose, to_pos_quat

BENCH_SCENARIO = ScriptedPress(
    object="box",
    size_mm=(30.0, 30.0, 30.0),
    rpy_rad=(math.pi / 4, 0.0, math.radians(30.0)),
    press_m=0.5e-3,
    slide_m=(0.002, 0.0),
    twist_rad=math.radians(5.0),
    frames=100,
)


def bench_render(
    config: SensorConfig | None = None, repeats: int = 3, camera_frames: int = 30
) -> dict:
    """Run the render benchmark; returns the JSON-able figures (best of ``repeats``)."""
    config = config or gelslim3()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    client = pb.connect(pb.DIRECT)
    try:
        model = GelSlimModel(config, ImageOptions.noisy(), seed=0)
        X_WS = pose(None, (0.0, 0.0, 0.1))
        palm = create_palm(client, model, X_WS)
        poses = BENCH_SCENARIO.poses()
        obj = create_object(client, BENCH_SCENARIO.shape, X_WS @ poses[0])
        sensor = PybulletGelSlim(client, palm, model)
        world = [to_pos_quat(X_WS @ X) for X in poses]
        best = math.inf
        for _ in range(repeats):
            sensor.track(obj, BENCH_SCENARIO.shape, BENCH_SCENARIO.friction)
            t0 = time.perf_counter()
            for pos, quat in world:
                pb.resetBasePositionAndOrientation(obj, pos, quat, physicsClientId=client)
                sensor.read()
            best = min(best, time.perf_counter() - t0)
        fps = len(poses) / best
        # The same view with pybullet's own camera: looking at the gel from behind it.
        H, W = config.shape
        fw, fh = config.footprint_m
        dist = 0.05
        fov = math.degrees(2 * math.atan(fh / 2 / dist))
        view = pb.computeViewMatrix(
            [0, 0, 0.1 - dist], [0, 0, 0.1], [0, 1, 0], physicsClientId=client
        )
        proj = pb.computeProjectionMatrixFOV(fov, fw / fh, 0.001, 0.2, physicsClientId=client)
        pb.getCameraImage(W, H, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=client)
        t0 = time.perf_counter()
        for pos, quat in world[:camera_frames]:
            pb.resetBasePositionAndOrientation(obj, pos, quat, physicsClientId=client)
            pb.getCameraImage(
                W, H, view, proj, renderer=pb.ER_TINY_RENDERER, physicsClientId=client
            )
        fps_cam = camera_frames / (time.perf_counter() - t0)
    finally:
        pb.disconnect(client)
        cv2.setNumThreads(threads)
    return {
        "resolution": [H, W],
        "sensor": config.name,
        "frames": len(poses),
        "fps": round(fps, 1),
        "ms_per_frame": round(1e3 / fps, 3),
        "fps_pybullet_camera": round(fps_cam, 1),
        "speedup_vs_pybullet_camera": round(fps / fps_cam, 2),
        "markers": len(model.markers_ref_px),
        "noise": True,
        "numpy": np.__version__,
    }
