"""Placement-graph planner: optimality against brute force, plan consistency, errors, CLI."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from tacdex.control import cli
from tacdex.control.placements import FACES, Box, PlanarPose, adjacent_faces
from tacdex.control.planner import (
    PlannerConfig,
    exhaustive_plan_cost,
    grasp_feasible,
    plan,
    step_trajectory,
)
from tacdex.errors import ConfigError, InfeasibleError

BOX = Box((0.09, 0.143, 0.052), 0.1)
PIVOT_PULL = PlannerConfig(primitives=("pivot", "pull", "push"))


def _random_pose(rng: np.random.Generator) -> PlanarPose:
    return PlanarPose(
        *rng.uniform(-0.2, 0.2, 2), rng.uniform(-math.pi, math.pi), int(rng.integers(6))
    )


def _check_chain(p, start: PlanarPose, goal: PlanarPose) -> None:
    poses = [start] + [s.goal for s in p.steps]
    for a, s in zip(poses[:-1], p.steps, strict=True):
        assert s.start == a
    end = poses[-1]
    assert end.face == goal.face
    assert math.hypot(end.x_m - goal.x_m, end.y_m - goal.y_m) < 1e-4
    assert abs(math.remainder(end.yaw_rad - goal.yaw_rad, 2 * math.pi)) < 1e-3
    assert math.isclose(p.cost, sum(s.cost for s in p.steps), rel_tol=1e-12, abs_tol=1e-12)


@pytest.mark.parametrize("config", [PlannerConfig(), PIVOT_PULL], ids=["all", "no-grasp"])
def test_plan_is_optimal_against_brute_force(config: PlannerConfig) -> None:
    rng = np.random.default_rng(0)
    for _ in range(8):
        start, goal = _random_pose(rng), _random_pose(rng)
        p = plan(BOX, start, goal, config)
        _check_chain(p, start, goal)
        assert math.isclose(p.cost, exhaustive_plan_cost(BOX, start, goal, 3, config), rel_tol=1e-9)


def test_reorientations_use_the_expected_edges() -> None:
    start = PlanarPose(0.0, 0.0, 0.0, "-z")
    flipped = plan(BOX, start, PlanarPose(0.1, 0.0, 0.5, "+z"))
    assert [s.primitive for s in flipped.steps] == ["grasp"]  # one regrasp flips it
    assert flipped.steps[0].args["axis"] in ("x", "y")
    two = plan(BOX, start, PlanarPose(0.3, 0.0, 0.0, "+z"), PIVOT_PULL)
    assert [s.primitive for s in two.steps][:2] == ["pivot", "pivot"]  # opposite face
    one = plan(BOX, start, PlanarPose(0.3, 0.0, 0.0, "+x"), PIVOT_PULL)
    assert one.steps[0].primitive == "pivot"
    assert "+x" not in [FACES[f] for f in adjacent_faces("-x")]
    same = plan(BOX, start, start)
    assert same.steps == () and same.cost == 0.0
    moved = plan(BOX, start, PlanarPose(0.2, 0.1, 0.3, "-z"))
    assert [s.primitive for s in moved.steps] == ["pull"]


def test_thin_box_cannot_be_grasped_lying_flat_and_pivots_instead() -> None:
    thin = Box((0.03, 0.12, 0.12), 0.1)  # lying on +-x it is only 3 cm tall
    config = PlannerConfig()
    assert not any(grasp_feasible(thin, 2, a, config) for a in range(3))
    assert grasp_feasible(thin, 0, 0, config)
    p = plan(thin, PlanarPose(0.0, 0.0, 0.0, "-x"), PlanarPose(0.0, 0.0, 0.0, "+x"))
    assert p.steps[0].primitive == "pivot"  # must stand it up first
    _check_chain(p, PlanarPose(0.0, 0.0, 0.0, "-x"), PlanarPose(0.0, 0.0, 0.0, "+x"))


def test_unreachable_goal_raises_a_typed_error() -> None:
    config = PlannerConfig(primitives=("pull", "push"))
    with pytest.raises(InfeasibleError) as info:
        plan(BOX, PlanarPose(0.0, 0.0, 0.0, 0), PlanarPose(0.0, 0.0, 0.0, 1), config)
    assert info.value.status == "unreachable"
    with pytest.raises(ConfigError):
        PlannerConfig(primitives=("fly",))
    with pytest.raises(ConfigError):
        PlannerConfig(grasp_cost=-1.0)


def test_every_step_builds_a_trajectory_that_ends_at_its_goal() -> None:
    start, goal = PlanarPose(0.0, 0.0, 0.0, 0), PlanarPose(0.15, -0.1, 1.0, "+x")
    for config in (PlannerConfig(), PIVOT_PULL):
        p = plan(BOX, start, goal, config)
        for step in p.steps:
            traj = step_trajectory(BOX, step, config)
            np.testing.assert_allclose(traj.object.matrices()[-1], step.goal.matrix(BOX), atol=1e-6)


def _run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_plan_json(capsys) -> None:
    rc = _run_cli(
        ["plan", "--start", "0,0,0,-z", "--goal", "0.2,0.1,90,3", "--json", "--trajectories"]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["goal"] == {"x_m": 0.2, "y_m": 0.1, "yaw_deg": 90.0, "face": "+x"}
    assert out["primitives"] == [s["primitive"] for s in out["steps"]]
    assert out["steps"][-1]["goal"] == out["goal"]
    assert len(out["waypoints"]) == len(out["steps"]) and min(out["waypoints"]) >= 2
    direct = plan(BOX, PlanarPose(0.0, 0.0, 0.0, 0), PlanarPose(0.2, 0.1, math.pi / 2, 3))
    assert math.isclose(out["total_cost"], direct.cost, abs_tol=1e-6)


@pytest.mark.parametrize(
    "argv",
    [
        ["plan", "--start", "0,0,0", "--goal", "0,0,0,0"],
        ["plan", "--start", "0,0,0,top", "--goal", "0,0,0,0"],
        ["plan", "--start", "0,0,x,0", "--goal", "0,0,0,0"],
        ["plan", "--start", "0,0,0,0", "--goal", "0,0,0,1", "--box-size", "0.1,0.1"],
        ["plan", "--start", "0,0,0,0", "--goal", "0,0,0,1", "--primitives", "hop"],
    ],
)
def test_cli_plan_rejects_bad_arguments(argv) -> None:
    with pytest.raises(ConfigError):
        _run_cli(argv)


def test_cli_plan_unreachable_goal() -> None:
    with pytest.raises(InfeasibleError):
        _run_cli(["plan", "--start", "0,0,0,0", "--goal", "0,0,0,1", "--primitives", "pull"])


def test_cli_plan_writes_trajectories(tmp_path, capsys) -> None:
    out = tmp_path / "sub" / "plan.npz"
    rc = _run_cli(
        [
            "plan",
            "--start",
            "0,0,0,-z",
            "--goal",
            "0.1,0,45,+y",
            "--json",
            "--primitives",
            "pivot,pull",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    data = np.load(out)
    assert json.loads(str(data["plan_json"]))["primitives"] == summary["primitives"]
    for i, n in enumerate(summary["waypoints"]):
        assert data[f"step{i}_object_positions_m"].shape == (n, 3)
        assert data[f"step{i}_palm0_quaternions_xyzw"].shape == (n, 4)
    assert [p.name for p in out.parent.iterdir()] == ["plan.npz"]  # no temporary left
    with pytest.raises(ConfigError):
        _run_cli(["plan", "--start", "0,0,0,0", "--goal", "0.1,0,0,0", "--out", "x.txt"])
