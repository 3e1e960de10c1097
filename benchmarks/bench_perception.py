"""Latency of the perception estimators per frame on one core; prints one JSON object.

Frames: a simulated GelSlim 3.0 sequence (427 x 320 px, ~590 markers, noisy image
options), a box edge pressed and slid. Each stage is timed over every frame, repeated
(``markers``, ``contact`` and ``slip`` are the stages ``tacdex eval`` reports, ``slip``
with the default learned classifier), alone and inside the whole estimator
(``in_estimator_ms_per_frame``, from its own ``Estimate.latency_ms``); the baseline,
measured in the same run on the same frames, is ``cv2.SimpleBlobDetector`` for marker
detection (the common choice in GelSight code).

    python benchmarks/bench_perception.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from tacdex.perception.contact import ContactDetector
from tacdex.perception.estimator import OpenCVEstimator
from tacdex.perception.markers import MarkerTracker, detect_markers_with_mask
from tacdex.perception.slip import SlipDetector
from tacdex.sim import ImageOptions, ScriptedPress, gelslim3, render_scripted


def _blob_detector() -> cv2.SimpleBlobDetector:
    p = cv2.SimpleBlobDetector_Params()
    p.filterByColor = True
    p.blobColor = 0
    p.filterByArea = True
    p.minArea = 4
    p.maxArea = 400
    p.filterByCircularity = False
    p.filterByConvexity = False
    p.filterByInertia = False
    return cv2.SimpleBlobDetector_create(p)


def _median_ms(fn, items, repeats: int) -> tuple[float, float]:
    """Median wall time and median CPU time (this thread) per call, in ms.

    On a shared machine the CPU time is the figure that does not depend on other load.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        for it in items:
            t, c = time.perf_counter(), time.thread_time()
            fn(it)
            cpu.append(time.thread_time() - c)
            wall.append(time.perf_counter() - t)
    return float(np.median(wall) * 1e3), float(np.median(cpu) * 1e3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    sc = ScriptedPress(
        "box",
        (30.0, 20.0, 20.0),
        (math.pi / 4, 0.0, 0.5),
        press_m=0.5e-3,
        slide_m=(0.003, 0.001),
        frames=30,
        approach_frames=6,
    )
    frames = render_scripted(sc, gelslim3(), ImageOptions.noisy(), seed=0)
    rgbs = [f.rgb for f in frames]
    ref = frames[0].rgb_ref
    blob = _blob_detector()
    grays = [cv2.cvtColor(r, cv2.COLOR_RGB2GRAY) for r in rgbs]
    baseline = _median_ms(lambda g: blob.detect(g), grays, args.repeats)
    detect = _median_ms(lambda r: detect_markers_with_mask(r), rgbs, args.repeats)
    dets = [detect_markers_with_mask(r) for r in rgbs]
    n_blob = int(np.median([len(blob.detect(g)) for g in grays]))
    n_ours = int(np.median([len(d.centroids_px) for d in dets]))
    tracker = MarkerTracker(detect_markers_with_mask(ref).centroids_px)

    def track(d):
        return tracker.track(d.centroids_px)

    track_ms = _median_ms(track, dets, args.repeats)
    tracker.reset()

    def markers_stage(r):  # the estimator's "markers" stage: detection and tracking
        return tracker.track(detect_markers_with_mask(r).centroids_px)

    markers_ms = _median_ms(markers_stage, rgbs, args.repeats)
    contact = ContactDetector()
    pairs = list(zip(rgbs, dets, strict=True))
    contact_ms = _median_ms(
        lambda p: contact.estimate(p[0], ref, 0.106, p[1].mask), pairs, args.repeats
    )
    tracker.reset()
    tracks = [tracker.track(d.centroids_px) for d in dets]
    contacts = [contact.estimate(r, ref, 0.106, d.mask) for r, d in pairs]
    slip = SlipDetector()
    slip_ms = _median_ms(
        lambda ct: slip.update(ct[0], ct[1]), list(zip(contacts, tracks, strict=True)), args.repeats
    )
    est = OpenCVEstimator()
    in_pipeline: dict[str, list[float]] = {}

    def whole(r):  # the estimator as a user calls it; keeps its own per-stage wall times
        for k, v in est.estimate_images(r, ref, 0.106).latency_ms.items():
            in_pipeline.setdefault(k, []).append(v)

    total_ms = _median_ms(whole, rgbs, args.repeats)
    stages = {
        "marker_detection": detect,
        "marker_tracking": track_ms,
        "markers": markers_ms,
        "contact": contact_ms,
        "slip": slip_ms,
        "opencv_estimator_total": total_ms,
    }
    print(
        json.dumps(
            {
                "frame_px": [int(ref.shape[1]), int(ref.shape[0])],
                "markers": n_ours,
                "threads": 1,
                "load_average_1min": os.getloadavg()[0],
                "latency_ms_per_frame": {k: v[0] for k, v in stages.items()},
                "cpu_ms_per_frame": {k: v[1] for k, v in stages.items()},
                # the same stages inside the whole estimator (its own Estimate.latency_ms,
                # wall time): a stage timed alone runs warm, one after another they do not
                "in_estimator_ms_per_frame": {
                    k: float(np.median(v)) for k, v in in_pipeline.items()
                },
                "baseline": {
                    "name": "cv2.SimpleBlobDetector",
                    "marker_detection_ms": baseline[0],
                    "marker_detection_cpu_ms": baseline[1],
                    "markers_found": n_blob,
                },
                "speedup_detection_vs_baseline": baseline[0] / detect[0],
                "speedup_detection_vs_baseline_cpu": baseline[1] / detect[1],
            }
        )
    )


if __name__ == "__main__":
    main()
