"""Primitive tasks: what to execute (box, start, goal, plan) and each primitive's default."""

from __future__ import annotations

import math
from dataclasses import dataclass

from tacdex.control.placements import Box, PlanarPose
from tacdex.control.primitives.trajectory import PrimitivePlan
from tacdex.errors import ConfigError

PRIMITIVES: tuple[str, ...] = ("push", "pull", "pivot", "grasp")


@dataclass(frozen=True)
class Task:
    """One primitive execution: the box the robot believes in, start, goal and arguments."""

    primitive: str
    box: Box
    start: PlanarPose
    goal: PlanarPose
    plan: PrimitivePlan


def default_task(primitive: str, box: Box | None = None) -> Task:
    """The default task of each primitive for a box resting on its -z face at the origin.

    push: to (0.10 m, 0.02 m, 15 deg); pull: to (0.05 m, 0.02 m, 10 deg); pivot: towards
    +x; grasp (along body x): to (0.04 m, 0.03 m, 20 deg).
    """
    from tacdex.control.primitives import grasp_plan, pivot_plan, pivot_result, pull_plan, push_plan

    box = box or Box()
    start = PlanarPose(0.0, 0.0, 0.0, 0)
    if primitive == "push":
        goal = PlanarPose(0.10, 0.02, math.radians(15.0), 0)
        plan = push_plan(box, start, goal)
    elif primitive == "pull":
        goal = PlanarPose(0.05, 0.02, math.radians(10.0), 0)
        plan = pull_plan(box, start, goal)
    elif primitive == "pivot":
        goal = pivot_result(box, start, "+x")
        plan = pivot_plan(box, start, "+x")
    elif primitive == "grasp":
        goal = PlanarPose(0.04, 0.03, math.radians(20.0), 0)
        plan = grasp_plan(box, start, goal, 0)
    else:
        raise ConfigError("primitive", primitive, f"one of {PRIMITIVES}")
    return Task(primitive, box, start, goal, plan)
