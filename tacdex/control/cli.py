"""``tacdex plan``: the placement-graph planner from the command line."""

from __future__ import annotations

import argparse
import json
import math
import time

from tacdex.errors import ConfigError


def _floats(text: str, n: int, field: str) -> list[float]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise ConfigError(field, text, f"{n} comma-separated numbers") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise ConfigError(field, text, f"{n} comma-separated finite numbers")
    return values


def parse_pose(text: str, field: str = "pose"):  # -> PlanarPose
    """Parse ``X,Y,YAW_DEG,FACE`` (m, m, deg, face name or id 0..5) into a ``PlanarPose``."""
    from tacdex.control.placements import FACES, PlanarPose, face_index

    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 4:
        raise ConfigError(field, text, f"X,Y,YAW_DEG,FACE with FACE in {FACES} or 0..5")
    x, y, yaw_deg = _floats(",".join(parts[:3]), 3, field)
    try:
        face = face_index(parts[3])
    except ConfigError:
        raise ConfigError(field, text, f"X,Y,YAW_DEG,FACE with FACE in {FACES} or 0..5") from None
    return PlanarPose(x, y, math.radians(yaw_deg), face)


def save_trajectories(path: str, trajectories: list, plan_json: dict[str, object]) -> str:
    """Write the steps' trajectories to an ``.npz`` (temporary name, then renamed).

    Keys per step ``i``: ``step{i}_object_positions_m``, ``step{i}_object_quaternions_xyzw``,
    ``step{i}_palm{j}_positions_m``, ``step{i}_palm{j}_quaternions_xyzw``, ``step{i}_phase``;
    ``plan_json`` holds the plan as a JSON string. Returns the final path.
    """
    import os
    from pathlib import Path

    import numpy as np

    target = Path(path)
    if target.suffix != ".npz":
        raise ConfigError("out", path, "a file name ending in .npz")
    arrays: dict[str, np.ndarray] = {"plan_json": np.array(json.dumps(plan_json))}
    for i, t in enumerate(trajectories):
        arrays[f"step{i}_object_positions_m"] = t.object.positions_m
        arrays[f"step{i}_object_quaternions_xyzw"] = t.object.quaternions_xyzw
        arrays[f"step{i}_phase"] = t.phase
        for j, palm in enumerate(t.palms):
            arrays[f"step{i}_palm{j}_positions_m"] = palm.positions_m
            arrays[f"step{i}_palm{j}_quaternions_xyzw"] = palm.quaternions_xyzw
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + f".tmp{os.getpid()}.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, target)
    return str(target)


def _cmd_plan(args: argparse.Namespace) -> int:
    from tacdex.control.placements import Box
    from tacdex.control.planner import PRIMITIVES, PlannerConfig, plan, step_trajectory

    start = parse_pose(args.start, "start")
    goal = parse_pose(args.goal, "goal")
    size = _floats(args.box_size, 3, "box_size")
    box = Box(tuple(size), float(args.mass))
    prims = tuple(p.strip() for p in args.primitives.split(",") if p.strip())
    if not prims or any(p not in PRIMITIVES for p in prims):
        raise ConfigError("primitives", args.primitives, f"a comma list from {PRIMITIVES}")
    config = PlannerConfig(primitives=prims)
    t0 = time.perf_counter()
    result = plan(box, start, goal, config)
    elapsed = time.perf_counter() - t0
    out = result.as_json()
    out["plan_time_ms"] = round(elapsed * 1e3, 3)
    out["box"] = {"size_mm": [round(v * 1e3, 3) for v in box.size_m], "mass_kg": box.mass_kg}
    if args.trajectories or args.out:
        trajectories = [step_trajectory(box, s, config) for s in result.steps]
        out["waypoints"] = [len(t) for t in trajectories]
        if args.out:
            out["out"] = save_trajectories(args.out, trajectories, out)
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"plan: {' -> '.join(out['primitives']) or '(already there)'}  "
            f"cost {result.cost:.3f}  ({out['plan_time_ms']} ms)"
        )
        for i, s in enumerate(out["steps"]):
            print(f"  {i + 1}. {s['primitive']:5s} {s['start']} -> {s['goal']} {s['args']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``plan`` to the ``tacdex`` subcommands."""
    p = sub.add_parser(
        "plan",
        help="plan a primitive sequence between two box poses",
        description="Search the box's placement graph (grasp, pivot, pull, "
        "push) for the cheapest primitive sequence from --start to --goal.",
    )
    p.add_argument(
        "--start", required=True, help="X,Y,YAW_DEG,FACE (m, m, deg, -z/+z/-x/+x/-y/+y or 0..5)"
    )
    p.add_argument("--goal", required=True, help="X,Y,YAW_DEG,FACE")
    p.add_argument(
        "--box-size", default="0.09,0.143,0.052", help="box extents A,B,C along its body x,y,z (m)"
    )
    p.add_argument("--mass", type=float, default=0.1, help="box mass (kg)")
    p.add_argument(
        "--primitives",
        default="grasp,pivot,pull,push",
        help="comma list of primitives the planner may use",
    )
    p.add_argument(
        "--trajectories",
        action="store_true",
        help="also build each step's trajectory and report its waypoint count",
    )
    p.add_argument("--out", default=None, help="write the trajectories to this .npz file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_plan)
