"""Execute a planned primitive chain (``tacdex run --plan``) on one dual-palm world."""

from __future__ import annotations

import math

from tacdex.control.execution import ExecutionConfig, execute, pose_error
from tacdex.control.placements import Box
from tacdex.control.tasks import Task


def run_chain(
    start_text: str,
    goal_text: str,
    feedback: str = "tactile",
    seed: int = 0,
    rrd: str | None = None,
    max_frames: int | None = None,
) -> dict[str, object]:
    """Plan from ``start_text`` to ``goal_text`` (``X,Y,YAW_DEG,FACE``) and execute each step.

    ``max_frames`` (optional) stops the chain after that many sensor frames in all (a
    preview; the result then says ``complete: false``). Returns the plan, the per-step
    results and the final error against the goal.
    """
    from tacdex.control.cli import parse_pose
    from tacdex.control.planner import plan, step_trajectory
    from tacdex.sim.palm_world import PalmWorld, PalmWorldConfig

    box = Box()
    start = parse_pose(start_text, "start")
    goal = parse_pose(goal_text, "goal")
    p = plan(box, start, goal)
    recorder = None
    if rrd:
        from tacdex.viz.scene_log import SceneRecorder

        recorder = SceneRecorder(rrd)
    steps = []
    cfg = PalmWorldConfig(box_size_m=box.size_m, box_mass_kg=box.mass_kg, seed=seed)
    with PalmWorld(cfg, X_WO=start.matrix(box)) as world:
        world.step(24)
        left = max_frames
        for step in p.steps:
            if left is not None and left <= 0:
                break
            task = Task(step.primitive, box, step.start, step.goal, step_trajectory(box, step))
            r = execute(
                world,
                task,
                ExecutionConfig(feedback=feedback, max_frames=left or 0),
                hook=recorder.log_tick if recorder else None,
            )
            steps.append({"primitive": step.primitive, **r.as_json()})
            if left is not None:
                left -= r.frames
        pos, rot = pose_error(world.box_pose(), goal.matrix(box))
    complete = len(steps) == len(p.steps) and all(
        not s["events"].get("stopped_early") for s in steps
    )
    out: dict[str, object] = {
        "plan": p.as_json(),
        "steps": steps,
        "pos_err_mm": round(pos * 1e3, 4),
        "rot_err_deg": round(math.degrees(rot), 4),
        "complete": complete,
        "success": bool(
            complete
            and pos <= 0.003
            and rot <= math.radians(2.0)
            and all(not (s["dropped"] or s["aborted"]) for s in steps)
        ),
        "loop_hz": round(sum(float(s["loop_hz"]) for s in steps) / max(len(steps), 1), 2),
    }
    if recorder is not None:
        out["rrd"] = str(recorder.close())
    return out
