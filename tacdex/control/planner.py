"""High-level planner: a graph over the box's stable placements with primitives as edges.

Edges: ``grasp`` between two different placements that share a collision-free grasp axis
(horizontal in both, narrower than the palms open, and tall enough in both placements for
a palm to clear the table; the grasp places the box directly at the goal when it lands on
the goal face), ``pivot`` to the 4 adjacent faces (90 deg about a bottom edge), and a
final ``pull`` (palm on top, linear + slerp) or ``push`` (Dubins) within the goal
placement. Costs default to the lab's grasp 0.5 and pivot 2.5 (pull 0.5, push 0.75), plus
a small cost per metre travelled and per radian turned.

The search is uniform-cost (Dijkstra on the implicit graph of (placement, planar pose)
states, the pose rounded to 0.1 mm / 0.06 deg), so paths through different pivot landing
poses are compared exactly. Unreachable goal faces are detected first on the 6-node
placement graph and raise :class:`tacdex.errors.InfeasibleError`.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import count

from tacdex.control.placements import (
    FACES,
    Box,
    PlanarPose,
    adjacent_faces,
    face_axis,
    wrap_angle,
)
from tacdex.control.primitives.grasp import grasp_axis_ok, grasp_plan
from tacdex.control.primitives.pivot import PIVOT_DIRECTIONS, pivot_plan, pivot_result
from tacdex.control.primitives.pull import pull_plan
from tacdex.control.primitives.push import TURNING_RADIUS_M, dubins_path, push_plan
from tacdex.control.primitives.trajectory import PrimitivePlan
from tacdex.errors import ConfigError, InfeasibleError, SolverError

PRIMITIVES: tuple[str, ...] = ("grasp", "pivot", "pull", "push")


@dataclass(frozen=True)
class PlannerConfig:
    """Costs and feasibility rules of the placement graph.

    Attributes:
        grasp_cost, pivot_cost, pull_cost, push_cost: fixed cost of each primitive.
        cost_per_m: extra cost per metre the box travels (1/m).
        cost_per_rad: extra cost per radian of yaw a pull turns (1/rad).
        max_grasp_width_m: widest box extent the two palms can squeeze (m).
        palm_half_height_m: half the palm's extent across the table normal (m).
        table_clearance_m: gap kept between a grasping palm and the table (m).
        min_pull_face_m: smallest top-face extent a pulling palm needs (m).
        turning_radius_m: push (Dubins) turning radius (m).
        pos_tol_m, yaw_tol_rad: a pose this close to the goal needs no final move.
        primitives: the primitives the planner may use.
        max_expansions: search budget (states).
    """

    grasp_cost: float = 0.5
    pivot_cost: float = 2.5
    pull_cost: float = 0.5
    push_cost: float = 0.75
    cost_per_m: float = 1.0
    cost_per_rad: float = 0.1
    max_grasp_width_m: float = 0.15
    palm_half_height_m: float = 0.02
    table_clearance_m: float = 0.005
    min_pull_face_m: float = 0.03
    turning_radius_m: float = TURNING_RADIUS_M
    pos_tol_m: float = 1e-4
    yaw_tol_rad: float = 1e-3
    primitives: tuple[str, ...] = PRIMITIVES
    max_expansions: int = 20000

    def __post_init__(self) -> None:
        for name in (
            "grasp_cost",
            "pivot_cost",
            "pull_cost",
            "push_cost",
            "max_grasp_width_m",
            "turning_radius_m",
            "pos_tol_m",
            "yaw_tol_rad",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(name, v, "a finite value > 0")
        for name in (
            "cost_per_m",
            "cost_per_rad",
            "palm_half_height_m",
            "table_clearance_m",
            "min_pull_face_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, v, "a finite value >= 0")
        bad = [p for p in self.primitives if p not in PRIMITIVES]
        if bad or not self.primitives:
            raise ConfigError("primitives", self.primitives, f"a non-empty subset of {PRIMITIVES}")
        if self.max_expansions < 1:
            raise ConfigError("max_expansions", self.max_expansions, ">= 1")


@dataclass(frozen=True)
class PlanStep:
    """One primitive of a plan: what, from where to where, with which arguments, at what cost."""

    primitive: str
    start: PlanarPose
    goal: PlanarPose
    cost: float
    args: dict[str, object] = field(default_factory=dict)

    def as_json(self) -> dict[str, object]:
        """JSON-ready dict (display units in the keys)."""
        return {
            "primitive": self.primitive,
            "start": self.start.as_json(),
            "goal": self.goal.as_json(),
            "cost": round(self.cost, 6),
            "args": self.args,
        }


@dataclass(frozen=True)
class Plan:
    """A primitive sequence from ``start`` to ``goal`` with its total cost."""

    start: PlanarPose
    goal: PlanarPose
    steps: tuple[PlanStep, ...]
    cost: float
    expansions: int

    def as_json(self) -> dict[str, object]:
        """JSON-ready dict."""
        return {
            "start": self.start.as_json(),
            "goal": self.goal.as_json(),
            "primitives": [s.primitive for s in self.steps],
            "steps": [s.as_json() for s in self.steps],
            "total_cost": round(self.cost, 6),
            "expansions": self.expansions,
        }


def grasp_feasible(box: Box, face: int, axis: int, config: PlannerConfig) -> bool:
    """True when palms can squeeze ``box`` along body ``axis`` on placement ``face``."""
    if not grasp_axis_ok(axis, face) or box.extent(axis) > config.max_grasp_width_m:
        return False
    return box.height_on(face) / 2 - config.palm_half_height_m >= config.table_clearance_m


def _grasp_axes(box: Box, f0: int, f1: int, config: PlannerConfig) -> list[int]:
    return [
        a
        for a in range(3)
        if grasp_axis_ok(a, f0, f1)
        and grasp_feasible(box, f0, a, config)
        and grasp_feasible(box, f1, a, config)
    ]


def reachable_faces(box: Box, start_face: int, config: PlannerConfig) -> set[int]:
    """Faces reachable from ``start_face`` with the enabled reorientation primitives."""
    seen, todo = {start_face}, [start_face]
    while todo:
        f = todo.pop()
        nxt: list[int] = []
        if "pivot" in config.primitives:
            nxt += adjacent_faces(f)
        if "grasp" in config.primitives:
            nxt += [g for g in range(6) if g != f and _grasp_axes(box, f, g, config)]
        for g in nxt:
            if g not in seen:
                seen.add(g)
                todo.append(g)
    return seen


def final_move(
    box: Box, pose: PlanarPose, goal: PlanarPose, config: PlannerConfig
) -> PlanStep | None:
    """Cheapest in-placement move (pull or push) from ``pose`` to ``goal``; ``None`` if none
    is needed; raises ``InfeasibleError`` when neither pull nor push is enabled/feasible."""
    dist = math.hypot(goal.x_m - pose.x_m, goal.y_m - pose.y_m)
    dyaw = abs(wrap_angle(goal.yaw_rad - pose.yaw_rad))
    if dist <= config.pos_tol_m and dyaw <= config.yaw_tol_rad:
        return None
    options: list[PlanStep] = []
    top = [box.extent(a) for a in range(3) if a != face_axis(goal.face)[0]]
    if "pull" in config.primitives and min(top) >= config.min_pull_face_m:
        cost = config.pull_cost + config.cost_per_m * dist + config.cost_per_rad * dyaw
        options.append(PlanStep("pull", pose, goal, cost))
    if "push" in config.primitives:
        path = dubins_path(
            (pose.x_m, pose.y_m, pose.yaw_rad),
            (goal.x_m, goal.y_m, goal.yaw_rad),
            config.turning_radius_m,
        )
        cost = config.push_cost + config.cost_per_m * path.length_m
        options.append(
            PlanStep(
                "push", pose, goal, cost, {"path": path.word, "length_m": round(path.length_m, 6)}
            )
        )
    if not options:
        raise InfeasibleError(
            "no in-placement primitive (pull/push) can reach the goal pose",
            problem=goal,
            status="unreachable",
        )
    return min(options, key=lambda s: s.cost)


def successors(
    box: Box, pose: PlanarPose, goal: PlanarPose, config: PlannerConfig
) -> Iterator[PlanStep]:
    """Reorientation steps (grasp, pivot) out of ``pose``."""
    if "grasp" in config.primitives:
        for f in range(6):
            if f == pose.face:
                continue
            axes = _grasp_axes(box, pose.face, f, config)
            if not axes:
                continue
            target = goal if f == goal.face else PlanarPose(pose.x_m, pose.y_m, pose.yaw_rad, f)
            dist = math.hypot(target.x_m - pose.x_m, target.y_m - pose.y_m)
            yield PlanStep(
                "grasp",
                pose,
                target,
                config.grasp_cost + config.cost_per_m * dist,
                {"axis": "xyz"[axes[0]]},
            )
    if "pivot" in config.primitives:
        for d in PIVOT_DIRECTIONS:
            after = pivot_result(box, pose, d)
            dist = math.hypot(after.x_m - pose.x_m, after.y_m - pose.y_m)
            yield PlanStep(
                "pivot", pose, after, config.pivot_cost + config.cost_per_m * dist, {"direction": d}
            )


def _key(pose: PlanarPose) -> tuple[int, int, int, int]:
    return (
        pose.face,
        round(pose.x_m * 1e4),
        round(pose.y_m * 1e4),
        round(wrap_angle(pose.yaw_rad) * 1e3),
    )


def plan(
    box: Box, start: PlanarPose, goal: PlanarPose, config: PlannerConfig | None = None
) -> Plan:
    """Cheapest primitive sequence taking the box from ``start`` to ``goal``.

    Raises:
        InfeasibleError: the goal face (or pose) cannot be reached with the enabled primitives.
        SolverError: the search budget ran out.
    """
    config = config or PlannerConfig()
    if goal.face not in reachable_faces(box, start.face, config):
        raise InfeasibleError(
            f"goal face {FACES[goal.face]} is unreachable from {FACES[start.face]} with "
            f"{config.primitives} for box {box.size_m}",
            problem=(start, goal),
            status="unreachable",
        )
    tie = count()
    queue: list[tuple[float, int, PlanarPose, tuple[PlanStep, ...], bool]] = [
        (0.0, next(tie), start, (), False)
    ]
    closed: set[tuple[int, int, int, int]] = set()
    expansions = 0
    while queue:
        cost, _, pose, steps, done = heapq.heappop(queue)
        if done:
            return Plan(start, goal, steps, cost, expansions)
        key = _key(pose)
        if key in closed:
            continue
        closed.add(key)
        expansions += 1
        if expansions > config.max_expansions:
            raise SolverError(
                "placement search ran out of budget",
                problem=(start, goal),
                status=f"{expansions} expansions",
            )
        if pose.face == goal.face:
            last = final_move(box, pose, goal, config)
            extra = () if last is None else (last,)
            heapq.heappush(
                queue,
                (cost + (0.0 if last is None else last.cost), next(tie), goal, steps + extra, True),
            )
        for step in successors(box, pose, goal, config):
            if _key(step.goal) not in closed:
                heapq.heappush(
                    queue, (cost + step.cost, next(tie), step.goal, (*steps, step), False)
                )
    raise InfeasibleError(
        "goal pose is unreachable", problem=(start, goal), status="unreachable"
    )  # pragma: no cover - guarded above


def exhaustive_plan_cost(
    box: Box, start: PlanarPose, goal: PlanarPose, depth: int, config: PlannerConfig | None = None
) -> float:
    """Cheapest cost over *every* sequence of up to ``depth`` reorientations (a brute-force
    baseline for :func:`plan`; exponential in ``depth``)."""
    config = config or PlannerConfig()
    best = math.inf

    def rec(pose: PlanarPose, cost: float, left: int) -> None:
        nonlocal best
        if cost >= best:
            return
        if pose.face == goal.face:
            last = final_move(box, pose, goal, config)
            best = min(best, cost + (0.0 if last is None else last.cost))
        if left > 0:
            for step in successors(box, pose, goal, config):
                rec(step.goal, cost + step.cost, left - 1)

    rec(start, 0.0, depth)
    return best


def step_trajectory(box: Box, step: PlanStep, config: PlannerConfig | None = None) -> PrimitivePlan:
    """Low-level trajectories (box and palms) of one plan step."""
    config = config or PlannerConfig()
    if step.primitive == "grasp":
        return grasp_plan(box, step.start, step.goal, "xyz".index(str(step.args["axis"])))
    if step.primitive == "pivot":
        return pivot_plan(box, step.start, str(step.args["direction"]))
    if step.primitive == "pull":
        return pull_plan(box, step.start, step.goal)
    if step.primitive == "push":
        return push_plan(box, step.start, step.goal, config.turning_radius_m)
    raise ConfigError("primitive", step.primitive, f"one of {PRIMITIVES}")
