"""Photometric indentation maps against the simulator's depth on held-out presses.

    python benchmarks/bench_indentation.py --seed 0 --n 5

Calibrates :class:`tacdex.perception.indentation.IndentationEstimator` on its simulated
ball presses, renders ``n`` fresh presses of each kind (balls, cylinders, box edges, box
faces; random sizes, poses and press depths from ``--seed``; GelSlim 3.0 with image noise,
vignetting and uneven light) and prints one JSON object: per kind, the medians of the
correlation of the estimated and true depth maps, the rms depth error over the indented
pixels (mm), the peak depth's relative error, and the per-frame latency (ms, one thread).

``ball_images``: the same figures with the model a real sensor's user would make, from
images only (``tacdex calibrate-indentation``): five presses of one 5 mm ball on the sensor
of each held-out frame (:func:`~tacdex.perception.indentation.ball_press_frames`), each
circle found in its image (:mod:`tacdex.perception.ball_press`), no true depth used.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import cv2
import numpy as np

from tacdex.perception.ball_press import calibrate_indentation
from tacdex.perception.indentation import IndentationEstimator, ball_press_frames
from tacdex.sim.config import ImageOptions, gelslim3
from tacdex.sim.scripted import ScriptedPress
from tacdex.sim.sensor_model import GelSlimModel


def _press(kind: str, rng: np.random.Generator) -> ScriptedPress:
    off = tuple(rng.uniform(-4e-3, 4e-3, 2))
    yaw = float(rng.uniform(-math.pi / 2, math.pi / 2))
    if kind == "sphere":
        return ScriptedPress(
            "sphere", (float(rng.uniform(5, 20)),), offset_m=off, press_m=rng.uniform(3e-4, 1e-3)
        )
    if kind == "cylinder":
        return ScriptedPress(
            "cylinder",
            (float(rng.uniform(6, 16)), 40.0),
            (0.0, 0.0, yaw),
            offset_m=off,
            press_m=rng.uniform(3e-4, 8e-4),
        )
    if kind == "box_edge":
        roll = float(rng.uniform(math.radians(30), math.radians(60)))
        press = float(rng.uniform(3e-4, 7e-4))
        rpy = (roll, 0.0, yaw)
        return ScriptedPress("box", (30.0, 20.0, 20.0), rpy, offset_m=off, press_m=press)
    return ScriptedPress(
        "box", (20.0, 15.0, 10.0), (0.0, 0.0, yaw), offset_m=off, press_m=rng.uniform(2e-4, 4e-4)
    )


BALL_MM = 5.0


def _scores(depth: np.ndarray, true: np.ndarray) -> tuple[float, float, float]:
    """Correlation, rms error over the indented pixels (mm), peak's relative error."""
    inside = true > 0.02
    return (
        float(np.corrcoef(depth.ravel(), true.ravel())[0, 1]),
        float(np.sqrt(np.mean((depth - true)[inside] ** 2))),
        float(abs(depth.max() - true.max()) / true.max()),
    )


def _summary(scores: list[tuple[float, float, float]]) -> dict[str, float]:
    corr, rms, peak = np.array(scores).T
    return {
        "correlation_median": float(np.median(corr)),
        "correlation_min": float(np.min(corr)),
        "rms_error_mm_median": float(np.median(rms)),
        "peak_rel_error_median": float(np.median(peak)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=5, help="presses per kind")
    args = ap.parse_args()
    if args.n < 1:
        ap.error("--n must be >= 1")
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    est = IndentationEstimator.calibrated(seed=0)
    out: dict[str, object] = {
        "seed": args.seed,
        "n_per_kind": args.n,
        "calibration_s": time.perf_counter() - t0,
        "calibration_rms_slope_error": est.model.rms_slope_error,
    }
    rng = np.random.default_rng([args.seed, 7])
    out["ball_images"] = {"ball_diameter_mm": BALL_MM}
    for kind in ("sphere", "cylinder", "box_edge", "box_face"):
        scores: dict[str, list[tuple[float, float, float]]] = {"truth": [], "ball": []}
        ms = []
        for i in range(args.n):
            sc = _press(kind, rng)
            seed = args.seed * 100 + i
            model = GelSlimModel(gelslim3(), ImageOptions.noisy(), seed=seed)
            f = model.render(sc.shape, sc.poses()[-1], sc.friction)
            c0 = time.thread_time()
            depth = est.estimate(f.rgb, f.rgb_ref, f.mm_per_px)
            ms.append((time.thread_time() - c0) * 1e3)
            scores["truth"].append(_scores(depth, f.depth_mm))
            balls = ball_press_frames(BALL_MM, seed=seed)  # the same sensor's session
            ball_est, _ = calibrate_indentation(
                [b.rgb for b in balls], balls[0].rgb_ref, f.mm_per_px, BALL_MM
            )
            scores["ball"].append(
                _scores(ball_est.estimate(f.rgb, f.rgb_ref, f.mm_per_px), f.depth_mm)
            )
        out[kind] = _summary(scores["truth"])
        out[kind]["latency_cpu_ms_median"] = float(np.median(ms))
        out["ball_images"][kind] = _summary(scores["ball"])
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
