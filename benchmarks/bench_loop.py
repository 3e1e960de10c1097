"""Benchmark the live tactile loop; prints one JSON object.

The loop runs at two rates: a control tick per physics step (240 Hz: plan interpolation,
both palm commands, one pybullet step) and, every sensor period (90 Hz), two GelSlim frames
rendered + the OpenCV estimators and the object belief on both + the contact-state
controller (QP1 + QP2). Measured (1) per sensor frame and stage on a box held between two
squeezing palms (both gels in contact: the expensive case), for the default
reduced-resolution sensor (``sensor_scale`` 2) and, as the baseline in the same run, the full
427 x 320 px GelSlim (``sensor_scale`` 1); (2) end to end on the default ``pull`` (one palm)
and ``grasp`` (two palms) runs: ``loop_hz`` (control ticks per wall second), ``frame_hz``
and the fraction of wall time per stage.

Usage: python benchmarks/bench_loop.py [--ticks N] [--seed S] [--no-run]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _squeeze(world) -> None:
    from tacdex.control.primitives.trajectory import frame_from_z

    size = world.config.box_size_m
    for k in range(150):
        for j in range(2):
            s = -1.0 if j == 0 else 1.0
            X = np.eye(4)
            X[:3, :3] = frame_from_z(np.array([-s, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
            X[:3, 3] = [s * (size[0] / 2 - 6e-4), 0.018, size[2] / 2 + 0.012]
            if k == 0:
                world.teleport_palm(j, X)
            world.command_palm(j, X)
        world.step(1)


def bench_ticks(sensor_scale: int, ticks: int, seed: int) -> dict[str, object]:
    from tacdex.control.contact_controller import ContactStateController
    from tacdex.control.setups import grasp_setup
    from tacdex.control.tactile_loop import TactileSensing
    from tacdex.sim.palm_world import PalmWorld, PalmWorldConfig

    cfg = PalmWorldConfig(sensor_scale=sensor_scale, seed=seed)
    world = PalmWorld(cfg)
    _squeeze(world)
    sensing = TactileSensing(
        "tactile", cfg.box_size_m, cfg.sensor.footprint_m, 2, cfg.face_stiffness_n_per_m
    )
    for j in range(2):
        sensing.init_belief(j, np.linalg.inv(world.palm_pose(j)) @ world.box_pose())
    setup = grasp_setup(cfg.box_size_m[0], cfg.box_size_m[2], cfg.box_mass_kg)
    ctrl = ContactStateController(setup)
    planned = [
        sensing.planned(np.linalg.inv(world.palm_pose(j)) @ world.box_pose(), 4.0) for j in range(2)
    ]
    steps = cfg.physics_hz / cfg.sensor_hz
    stages: dict[str, list[float]] = {"physics": [], "render": [], "estimate": [], "qp": []}
    total = []
    acc = 0.0
    for _ in range(ticks):
        t0 = time.perf_counter()
        acc += steps
        n = int(acc)
        acc -= n
        world.step(n)
        t1 = time.perf_counter()
        frames = [world.read(j) for j in range(2)]
        t2 = time.perf_counter()
        ests = [
            sensing.estimate(j, frames[j], 4.0 / cfg.face_stiffness_n_per_m, True) for j in range(2)
        ]
        t3 = time.perf_counter()
        ctrl.step(ests, planned)
        t4 = time.perf_counter()
        for k, v in zip(stages, (t1 - t0, t2 - t1, t3 - t2, t4 - t3), strict=True):
            stages[k].append(v)
        total.append(t4 - t0)
    world.close()
    med = float(np.median(total))
    return {
        "sensor_px": list(cfg.sensor.shape),
        "stage_median_ms": {k: round(float(np.median(v)) * 1e3, 3) for k, v in stages.items()},
        "tick_median_ms": round(med * 1e3, 3),
        "frame_hz": round(1.0 / med, 2),
        "real_time_factor": round((1.0 / cfg.sensor_hz) / med, 3),
        "controller_ok": int(ctrl.counts["ok"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--no-run", action="store_true", help="skip the end-to-end pull and grasp runs"
    )
    args = parser.parse_args()
    from tacdex.cli import quiet_import_pybullet

    quiet_import_pybullet()
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")  # as in the loop (see execute)
    fast = bench_ticks(2, args.ticks, args.seed)
    full = bench_ticks(1, max(10, args.ticks // 3), args.seed)
    out: dict[str, object] = {
        "reduced_sensor": fast,
        "full_sensor_baseline": full,
        "speedup_vs_full": round(full["tick_median_ms"] / fast["tick_median_ms"], 3),
        "goal_loop_hz": 200.0,
    }
    if not args.no_run:
        from tacdex.control.trials import run_one

        for primitive in ("pull", "grasp"):
            r = run_one(primitive, "tactile", args.seed)
            out[f"{primitive}_run"] = {
                "loop_hz": round(r.loop_hz, 2),
                "frame_hz": round(r.frames / r.wall_s, 2),
                "real_time_factor": round(r.sim_time_s / r.wall_s, 3),
                "wall_s": round(r.wall_s, 3),
                "time_fraction": {k: round(v, 3) for k, v in r.time_fraction.items()},
                "success": r.success,
                "pos_err_mm": round(r.pos_err_m * 1e3, 3),
            }
    out["note"] = "one process, single-threaded numpy/OpenCV; machine load affects figures"
    print(json.dumps(out))


if __name__ == "__main__":
    main()
