"""One-call closed-loop tasks: build model, reference, controller and plant, run, measure.

Used by the CLI (``tacdex push track``), the sensitivity study and the benchmark.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tacdex.control.pusher_slider.base import HybridMPC
from tacdex.control.pusher_slider.loop import RunResult, run_closed_loop
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import MPCConfig, PusherParams, SliderParams
from tacdex.control.pusher_slider.trajectories import (
    Reference,
    make_reference,
    read_reference_csv,
    reference_from_samples,
)
from tacdex.errors import ConfigError

CONTROLLERS = ("miqp", "fom", "lms")
PLANTS = ("pybullet", "model")


@dataclass
class Task:
    """Everything that defines a closed-loop run."""

    controller: str = "fom"
    trajectory: str | None = "eight"
    reference_csv: str | None = None
    plant: str = "pybullet"
    speed: float = 0.05
    duration_s: float | None = None
    x0: np.ndarray | None = None
    slider: SliderParams = field(default_factory=SliderParams)
    pusher: PusherParams = field(default_factory=PusherParams)
    cfg: MPCConfig = field(default_factory=MPCConfig)
    plant_slider: SliderParams | None = None
    plant_pusher: PusherParams | None = None
    miqp_backend: str | None = None
    lms_model: str | None = None
    agreement_every: int | None = None
    radius_m: float | None = None

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ConfigError("controller", self.controller, f"one of {CONTROLLERS}")
        if self.plant not in PLANTS:
            raise ConfigError("plant", self.plant, f"one of {PLANTS}")
        if (self.trajectory is None) == (self.reference_csv is None):
            raise ConfigError(
                "trajectory", self.trajectory, "exactly one of a trajectory or a reference CSV"
            )
        if self.x0 is not None:
            x0 = np.asarray(self.x0, dtype=float)
            if x0.shape != (4,) or not np.all(np.isfinite(x0)):
                raise ConfigError("x0", self.x0, "4 finite numbers X_M,Y_M,THETA_RAD,PY_M")
            if abs(x0[3]) > 0.5 * self.slider.width_m:
                raise ConfigError("x0.p_y", x0[3], f"|p_y| <= {0.5 * self.slider.width_m} m")


def make_model(task: Task) -> PusherSliderModel:
    """The controller's model."""
    return PusherSliderModel(task.slider, task.pusher)


def make_task_reference(task: Task, model: PusherSliderModel) -> Reference:
    """The task's nominal trajectory."""
    cfg = task.cfg
    if task.reference_csv is not None:
        samples = read_reference_csv(task.reference_csv)
        return reference_from_samples(samples, model, dt=cfg.dt, horizon=cfg.horizon)
    return make_reference(
        task.trajectory,
        model,
        speed=task.speed,
        dt=cfg.dt,
        horizon=cfg.horizon,
        duration_s=task.duration_s,
        radius_m=task.radius_m,
    )


def make_controller(task: Task, model: PusherSliderModel, ref: Reference) -> HybridMPC:
    """The task's controller."""
    if task.controller == "fom":
        from tacdex.control.pusher_slider.fom import FOMController

        return FOMController(model, task.cfg, ref)
    if task.controller == "miqp":
        from tacdex.control.pusher_slider.miqp import MIQPController

        return MIQPController(model, task.cfg, ref, backend=task.miqp_backend)
    from tacdex.control.pusher_slider.lms import LMSController, LMSModel

    lms = LMSModel.load(task.lms_model) if task.lms_model else LMSModel.load()
    return LMSController(model, task.cfg, ref, lms)


def make_plant(task: Task):
    """The task's plant (its physics may differ from the controller's model)."""
    slider = task.plant_slider or task.slider
    pusher = task.plant_pusher or task.pusher
    if task.plant == "model":
        from tacdex.control.pusher_slider.plants import ModelPlant

        return ModelPlant(PusherSliderModel(slider, pusher))
    from tacdex.control.pusher_slider.plants import PybulletPlant

    return PybulletPlant(slider, pusher)


def run_task(task: Task, progress=None) -> tuple[RunResult, dict]:
    """Run a task; returns the run and its JSON-ready metrics."""
    model = make_model(task)
    ref = make_task_reference(task, model)
    ctrl = make_controller(task, model, ref)
    x0 = ref.x0 if task.x0 is None else np.asarray(task.x0, dtype=float)
    shadow = None
    agreement: list[bool] = []
    if task.controller == "lms":
        from tacdex.control.pusher_slider.lms import nearest_member
        from tacdex.control.pusher_slider.miqp import MIQPController

        # the agreement is measured against the solver that labelled the LMS training set
        # (SCIP, every step's mode free) unless a backend is asked for
        shadow = MIQPController(model, task.cfg, ref, backend=task.miqp_backend or "scip")
        every = task.agreement_every or max(1, math.ceil(ref.n_run / 40))
        fam = ctrl.lms.family

        def on_step(k, x, step):
            if step is None or k % every:
                return
            try:
                ms = shadow.step(k, x)
            except Exception:
                return
            cls, _ = ctrl.classify(k, ctrl.error(k, x))
            from tacdex.control.pusher_slider.lms import features, mirror_modes, nominal_curvature

            _, mirrored = features(ctrl.error(k, x), nominal_curvature(ref, k))
            sched = mirror_modes(ms.schedule) if mirrored else ms.schedule
            agreement.append(nearest_member(fam, sched) == cls)
            if progress is not None:
                progress(k, ref.n_run)
    else:

        def on_step(k, x, step):
            if progress is not None and k % 50 == 0:
                progress(k, ref.n_run)

    plant = make_plant(task)
    try:
        run = run_closed_loop(ctrl, plant, model, ref, x0, on_step=on_step)
    finally:
        plant.close()
    met = run.metrics()
    met = {
        "controller": task.controller,
        "plant": task.plant,
        "trajectory": task.trajectory if task.trajectory else "csv",
        **met,
    }
    if task.controller == "lms":
        met["mode_agreement_with_miqp"] = float(np.mean(agreement)) if agreement else math.nan
        met["mode_agreement_samples"] = len(agreement)
    if task.controller == "miqp":
        met["miqp_backend"] = ctrl.backend_name
        met["miqp_mode_steps"] = ctrl.mode_steps
        met["miqp_time_limit_s"] = (
            task.cfg.miqp_bnb_time_limit_s
            if ctrl.backend_name == "bnb"
            else task.cfg.miqp_time_limit_s
        )
    met["dt_s"] = task.cfg.dt
    met["horizon"] = task.cfg.horizon
    met["speed_m_s"] = task.speed if task.reference_csv is None else None
    return run, met
