"""Randomised trials of one primitive: the issue's robustness protocol.

Each trial draws, from ``numpy.random.default_rng([seed, i])``: the box-gel and box-table
friction (+-30 %), the box size (+-20 %, one factor for all extents) and mass (+-50 %), and
the box's initial pose error (up to 5 mm in a uniformly drawn direction, up to 5 deg of
yaw); sensor image noise is on. The robot plans with the nominal box at the nominal start;
only feedback can recover the difference. Trial ``i`` is the same in every feedback mode,
so the modes are compared on identical draws.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from tacdex.control.execution import ExecutionConfig, ExecutionResult, execute
from tacdex.control.placements import PlanarPose
from tacdex.control.tactile_loop import FEEDBACK_MODES
from tacdex.control.tasks import PRIMITIVES, Task, default_task
from tacdex.errors import ConfigError


@dataclass(frozen=True)
class TrialConfig:
    """Trial protocol.

    Attributes:
        primitive: one of :data:`~tacdex.control.execution.PRIMITIVES`.
        n: number of trials (>= 1).
        feedback: ``tactile``, ``none`` or ``oracle``.
        seed: master seed.
        friction, size, mass: relative half-ranges of the uniform randomisation.
        pos_err_m: largest initial position error (m).
        yaw_err_rad: largest initial yaw error (rad).
        image_noise: render noisy sensor images.
    """

    primitive: str = "pull"
    n: int = 10
    feedback: str = "tactile"
    seed: int = 0
    friction: float = 0.3
    size: float = 0.2
    mass: float = 0.5
    pos_err_m: float = 0.005
    yaw_err_rad: float = math.radians(5.0)
    image_noise: bool = True

    def __post_init__(self) -> None:
        if self.primitive not in PRIMITIVES:
            raise ConfigError("primitive", self.primitive, f"one of {PRIMITIVES}")
        if self.feedback not in FEEDBACK_MODES:
            raise ConfigError("feedback", self.feedback, f"one of {FEEDBACK_MODES}")
        if not (isinstance(self.n, int) and 1 <= self.n <= 10000):
            raise ConfigError("n", self.n, "an integer in [1, 10000]")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ConfigError("seed", self.seed, "an integer >= 0")
        for name in ("friction", "size", "mass"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(name, v, "a fraction in [0, 1)")
        if not (math.isfinite(self.pos_err_m) and 0.0 <= self.pos_err_m <= 0.02):
            raise ConfigError("pos_err_m", self.pos_err_m, "[0, 0.02] m")
        if not (math.isfinite(self.yaw_err_rad) and 0.0 <= self.yaw_err_rad <= 0.35):
            raise ConfigError("yaw_err_rad", self.yaw_err_rad, "[0, 0.35] rad")


def run_one(
    primitive: str,
    feedback: str = "tactile",
    seed: int = 0,
    perturb: TrialConfig | None = None,
    trial: int = 0,
    hook=None,
) -> ExecutionResult:
    """One execution of ``primitive``'s default task.

    ``perturb`` None: the nominal box at the nominal start, clean images (``tacdex run``);
    otherwise trial ``trial`` of that protocol (``tacdex trial``).
    """
    from tacdex.control.placements import Box
    from tacdex.sim.palm_world import PalmWorld

    task = default_task(primitive)
    base, start = trial_world(task, seed, perturb, trial)
    true_box = Box(tuple(base.box_size_m), base.box_mass_kg)
    with PalmWorld(base, X_WO=start.matrix(true_box)) as world:
        world.step(24)  # let the box settle on the table
        return execute(world, task, ExecutionConfig(feedback=feedback), hook=hook)


def trial_world(task: Task, seed: int = 0, perturb: TrialConfig | None = None, trial: int = 0):
    """The world :func:`run_one` builds for ``task`` (a primitive's default task):
    (``PalmWorldConfig``, the box's true start :class:`~tacdex.control.placements.PlanarPose`),
    drawn for trial ``trial`` of ``perturb`` (the nominal box and start, clean images, when
    ``perturb`` is None)."""
    from tacdex.sim.palm_world import PalmWorldConfig

    base = PalmWorldConfig(
        box_size_m=task.box.size_m,
        box_mass_kg=task.box.mass_kg,
        seed=seed,
        image_noise=perturb.image_noise if perturb is not None else True,
    )
    start = task.start
    if perturb is not None:
        rng = np.random.default_rng([perturb.seed, trial])
        base = base.randomised(rng, perturb.friction, perturb.size, perturb.mass)
        r = perturb.pos_err_m * math.sqrt(rng.uniform())
        phi = rng.uniform(-math.pi, math.pi)
        dyaw = rng.uniform(-1.0, 1.0) * perturb.yaw_err_rad
        start = PlanarPose(
            start.x_m + r * math.cos(phi),
            start.y_m + r * math.sin(phi),
            start.yaw_rad + dyaw,
            start.face,
        )
        base = _reseed(base, perturb.seed * 100003 + trial)
    return base, start


def _reseed(cfg, seed: int):
    from dataclasses import replace

    return replace(cfg, seed=int(seed))


def summarise(results: list[ExecutionResult]) -> dict[str, object]:
    """The ``tacdex trial --json`` summary of a list of results."""

    def stats(values: list[float], scale: float) -> dict[str, float | None]:
        v = np.array([x for x in values if math.isfinite(x)]) * scale
        if not len(v):
            return {"median": None, "p95": None}
        return {
            "median": round(float(np.median(v)), 4),
            "p95": round(float(np.percentile(v, 95)), 4),
        }

    deg = 180.0 / math.pi
    return {
        "n": len(results),
        "success_rate": round(float(np.mean([r.success for r in results])), 4),
        "pos_err_mm": stats([r.pos_err_m for r in results], 1e3),
        "rot_err_deg": stats([r.rot_err_rad for r in results], deg),
        "pose_est_err_mm": {"median": stats([r.pose_est_err_m for r in results], 1e3)["median"]},
        "pose_est_err_deg": {"median": stats([r.pose_est_err_rad for r in results], deg)["median"]},
        "loop_hz": {"median": stats([r.loop_hz for r in results], 1.0)["median"]},
        # simulated over wall-clock seconds: > 1 is faster than real time
        "real_time_factor": {
            "median": stats([r.sim_time_s / max(r.wall_s, 1e-9) for r in results], 1.0)["median"]
        },
        "drop_rate": round(float(np.mean([r.dropped for r in results])), 4),
        "abort_rate": round(float(np.mean([r.aborted for r in results])), 4),
        "slip_events": {"median": stats([float(r.slip_events) for r in results], 1.0)["median"]},
    }


def _trial(config: TrialConfig, i: int) -> ExecutionResult:
    """Trial ``i`` of ``config``."""
    return run_one(config.primitive, config.feedback, config.seed, config, i)


def _trial_task(task: tuple[TrialConfig, int]) -> ExecutionResult:
    """:func:`_trial` of a ``(config, i)`` task (a top-level function, for worker processes)."""
    return _trial(*task)


def run_trials(
    config: TrialConfig,
    progress: Callable[[int, ExecutionResult], None] | None = None,
    workers: int = 1,
) -> tuple[dict[str, object], list[ExecutionResult]]:
    """Run ``config.n`` randomised trials; returns (summary, per-trial results).

    ``workers`` > 1 runs them in that many processes (each loop on one core, as with one);
    trial ``i`` draws from its own seed ``[seed, i]``, so the results are the same for any
    number of workers. ``progress`` is called in trial order.
    """
    if not (isinstance(workers, int) and 1 <= workers <= 256):
        raise ConfigError("workers", workers, "an integer in [1, 256]")
    results = []
    if workers == 1:
        done: Iterator[ExecutionResult] = (_trial(config, i) for i in range(config.n))
    else:
        from tacdex.workers import run_in_workers

        tasks = [(config, i) for i in range(config.n)]
        done = run_in_workers(_trial_task, tasks, workers, ordered=True)
    for i, r in enumerate(done):
        results.append(r)
        if progress is not None:
            progress(i, r)
    out = summarise(results)
    out.update({"primitive": config.primitive, "feedback": config.feedback, "seed": config.seed})
    return out, results
