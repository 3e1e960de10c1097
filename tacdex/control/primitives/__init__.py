"""Low-level planners of the tactile-dexterity primitives (pure numpy).

Each returns a :class:`~tacdex.control.primitives.trajectory.PrimitivePlan` with the box
and palm pose trajectories: :func:`push_plan` (Dubins path), :func:`pull_plan` (linear +
slerp), :func:`pivot_plan` (rotation about a bottom edge), :func:`grasp_plan` (squeeze,
lift, move + rotate, place).
"""

from tacdex.control.primitives.grasp import grasp_plan
from tacdex.control.primitives.pivot import pivot_plan, pivot_result
from tacdex.control.primitives.pull import pull_plan
from tacdex.control.primitives.push import dubins_path, push_path, push_plan
from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan

__all__ = [
    "PoseTrajectory",
    "PrimitivePlan",
    "dubins_path",
    "grasp_plan",
    "pivot_plan",
    "pivot_result",
    "pull_plan",
    "push_path",
    "push_plan",
]
