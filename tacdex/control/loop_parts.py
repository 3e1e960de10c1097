"""Helpers of the live loop (:func:`tacdex.control.execution.execute`): pose errors, the
object-state correction, touch measurements, the stage clock, safe sensor reads.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable

import numpy as np

from tacdex.control.setups import grasp_setup, pivot_setup, pull_setup
from tacdex.control.tasks import Task
from tacdex.control.timeline import view_shifts
from tacdex.sim.transforms import matrix_from_rotvec, rotation_angle, rotvec_from_matrix


def tz(x: float, y: float, z: float) -> np.ndarray:
    """Pure translation (4 x 4) by (x, y, z) (m)."""
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def pose_error(X_a: np.ndarray, X_b: np.ndarray, planar: bool = True) -> tuple[float, float]:
    """(position error (m), rotation angle error (rad)); planar: position in x-y only."""
    d = X_a[:3, 3] - X_b[:3, 3]
    pos = float(np.linalg.norm(d[:2] if planar else d))
    rot = rotation_angle(X_a[:3, :3] @ X_b[:3, :3].T)
    return pos, rot


def controller_setup(task: Task, world_cfg) -> object | None:
    """The contact-state controller's setup for the task (nominal box), None for push."""
    b = task.box
    h = b.height_on(task.start.face)
    if task.primitive == "pull":
        return pull_setup(b.size_m[0], h, b.mass_kg, 0.5, 0.15)
    if task.primitive == "grasp":
        return grasp_setup(b.size_m[0], h, b.mass_kg, 0.5)
    if task.primitive == "pivot":
        return pivot_setup(b.size_m[0], h, b.mass_kg, mu_palm=0.5, mu_table=0.15)
    return None


def correction(X_est: np.ndarray, X_plan: np.ndarray, gain: float, planar: bool) -> np.ndarray:
    """World transform moving the palms a ``gain`` fraction so the box goes from the
    estimated pose towards the planned one: x, y and the rotation (planar: yaw only)."""
    R = X_plan[:3, :3] @ X_est[:3, :3].T
    d = X_plan[:3, 3] - X_est[:3, 3]
    rv = rotvec_from_matrix(R)
    if planar:
        rv = np.array([0.0, 0.0, rv[2]])
    d = np.array([d[0], d[1], 0.0])  # heights are set by the table and the plan
    C = np.eye(4)
    C[:3, :3] = matrix_from_rotvec(gain * rv)
    p = X_est[:3, 3]
    C[:3, 3] = p - C[:3, :3] @ p + gain * d
    return C


Hook = Callable[[dict[str, object]], None]


def face_prior(X_SO: np.ndarray, size_m: tuple[float, float, float]) -> np.ndarray:
    """Shift a prior belief along the sensor normal so the box face touches the gel."""
    R = X_SO[:3, :3]
    nb = R.T @ np.array([0.0, 0.0, -1.0])
    axis = int(np.argmax(np.abs(nb)))
    p = np.zeros(3)
    p[axis] = math.copysign(0.5 * size_m[axis], nb[axis])
    out = X_SO.copy()
    out[2, 3] -= (X_SO @ np.append(p, 1.0))[2]
    return out


def touch_scale(task: Task, surface: list[float]) -> float:
    """Box scale factor from the guarded approach: where the palms found the box.

    ``surface[j]`` is how far past its planned contact surface palm ``j`` moved before it
    touched (m). Pull: the top palm measures the height; pivot: the top palm (palm 1);
    grasp: the two palms measure the width along the grasp axis; push: no measurement (1).
    Assumes the nominal proportions (the protocol scales all extents by one factor).
    """
    h = task.box.height_on(task.start.face)
    if task.primitive == "pull":
        return max(0.5, (h - surface[0]) / h)
    if task.primitive == "pivot":
        return max(0.5, (h - surface[1]) / h)
    if task.primitive == "grasp":  # the grasp axis: palm 0's normal in the box frame
        axis = int(np.argmax(np.abs(task.plan.palm_in_object(0)[0][:3, 2])))
        w = task.box.extent(axis)
        return max(0.5, (w - surface[0] - surface[1]) / w)
    return 1.0


def balanced(task: Task, ests: list) -> list:
    """Grasp: the two opposing palms' normal forces are equal at equilibrium, so QP1 gets
    their mean (measured forces that differ make its fixed-force balance infeasible)."""
    if task.primitive != "grasp" or not all(e.has_force for e in ests):
        return ests
    from dataclasses import replace

    mean = float(np.mean([e.normal_force_n for e in ests]))
    return [replace(e, normal_force_n=mean) for e in ests]


def touching(e, frame, mode: str) -> bool:
    """Whether a palm feels the box: its estimate (tactile) or the true force (oracle)."""
    if mode == "oracle":
        return frame is not None and float(frame.normal_force_n) > 0.05
    return e.in_contact


class StageClock:
    """Wall time (s) spent per stage of the loop, for the profile in the result."""

    STAGES = ("render", "estimate", "belief", "qp", "physics")

    def __init__(self) -> None:
        self.s = dict.fromkeys(self.STAGES, 0.0)

    def fractions(self, wall_s: float) -> dict[str, float]:
        """Share of ``wall_s`` per stage, plus ``other`` (the rest)."""
        out = {k: v / max(wall_s, 1e-12) for k, v in self.s.items()}
        out["other"] = max(0.0, 1.0 - sum(out.values()))
        return out


def pull_view_shift(task: Task, scale: float) -> np.ndarray:
    """Palm-frame view shift (4 x 4) of a pull on the task's box scaled by ``scale``."""
    from tacdex.control.placements import Box

    box = Box(tuple(v * scale for v in task.box.size_m), task.box.mass_kg)
    x, y = view_shifts(task.plan, box)[0]
    return tz(x, y, 0.0)


def belief_config(wcfg):
    """Object-belief settings for a world config: the sensor's calibrated skirt bias."""
    from tacdex.control.object_belief import BeliefConfig
    from tacdex.control.tactile_loop import calibrate_edge_bias

    key = (wcfg.sensor_scale, wcfg.image_noise)
    if key not in _BIAS_CACHE:
        _BIAS_CACHE[key] = calibrate_edge_bias(wcfg.sensor, wcfg.options)
    return BeliefConfig(edge_bias_m=_BIAS_CACHE[key])


_BIAS_CACHE: dict[tuple[int, bool], float] = {}


def safe_read(palm, counts: Counter[str]):
    """The palm's frame, or None (counted as ``sensor_error``) when rendering fails."""
    from tacdex.errors import TacdexError

    try:
        return palm.read()
    except (TacdexError, ValueError) as exc:
        counts["sensor_error"] += 1
        del exc
        return None
