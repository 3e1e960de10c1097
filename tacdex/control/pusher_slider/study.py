"""The thesis's sensitivity studies, each controller side by side.

Studies (value swept, task):

- ``initial_state``: initial lateral offset of the straight-line test (30 deg heading);
- ``contact_mode``: initial pusher offset along the face (the pusher must slide to recover);
- ``frequency``: controller period h, horizon scaled to keep ~1 s of preview (8-track);
- ``velocity``: tracking speed (8-track);
- ``horizon``: planning horizon N (straight-line test);
- ``friction``: the plant's pusher-slider friction against the controller's 0.3 (8-track);
- ``curvature``: radius of curvature of the race track (circle).

Every case is one closed loop (:func:`~tacdex.control.pusher_slider.runner.run_task`);
the table holds its figures, and one PNG per study plots RMS error and solve time against
the swept value. The LMS model is trained for one (h, N); cases with another horizon are
reported as skipped for LMS.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from tacdex.control.pusher_slider.params import MPCConfig, PusherParams
from tacdex.control.pusher_slider.runner import Task, run_task
from tacdex.errors import ConfigError, TacdexError

STUDIES = (
    "initial_state",
    "contact_mode",
    "frequency",
    "velocity",
    "horizon",
    "friction",
    "curvature",
)

_VALUES = {
    "initial_state": ([0.01, 0.03, 0.05, 0.08], [0.02, 0.05]),
    "contact_mode": ([-0.03, -0.015, 0.0, 0.015, 0.03], [-0.02, 0.02]),
    "frequency": ([0.01, 0.02, 0.03, 0.05], [0.02, 0.05]),
    "velocity": ([0.02, 0.05, 0.08, 0.12], [0.02, 0.1]),
    "horizon": ([5, 10, 20, 35], [10, 35]),
    "friction": ([0.1, 0.2, 0.3, 0.5], [0.15, 0.5]),
    "curvature": ([0.1, 0.15, 0.25, 0.5], [0.1, 0.3]),
}

_UNITS = {
    "initial_state": "y0 (m)",
    "contact_mode": "p_y0 (m)",
    "frequency": "h (s)",
    "velocity": "speed (m/s)",
    "horizon": "N",
    "friction": "plant mu_p",
    "curvature": "radius (m)",
}


def case_task(
    study: str, value: float, controller: str, plant: str, duration_s: float, cfg: MPCConfig
) -> Task:
    """The closed-loop task of one study case."""
    if study == "initial_state":
        return Task(
            controller,
            "line",
            plant=plant,
            duration_s=duration_s,
            cfg=cfg,
            x0=np.array([0.0, value, math.radians(30.0), 0.0]),
        )
    if study == "contact_mode":
        return Task(
            controller,
            "line",
            plant=plant,
            duration_s=duration_s,
            cfg=cfg,
            x0=np.array([0.0, 0.0, 0.0, value]),
        )
    if study == "frequency":
        n = max(2, round(1.05 / value))
        return Task(
            controller,
            "eight",
            plant=plant,
            duration_s=duration_s,
            cfg=cfg.with_(dt=value, horizon=n),
        )
    if study == "velocity":
        return Task(controller, "eight", plant=plant, duration_s=duration_s, cfg=cfg, speed=value)
    if study == "horizon":
        return Task(
            controller,
            "line",
            plant=plant,
            duration_s=duration_s,
            cfg=cfg.with_(horizon=int(value)),
        )
    if study == "friction":
        return Task(
            controller,
            "eight",
            plant=plant,
            duration_s=duration_s,
            cfg=cfg,
            plant_pusher=PusherParams(mu_pusher=value),
        )
    if study == "curvature":
        return Task(
            controller, "circle", plant=plant, duration_s=duration_s, cfg=cfg, radius_m=value
        )
    raise ConfigError("study", study, f"one of {STUDIES}")


def run_study(
    studies: tuple[str, ...] = STUDIES,
    controllers: tuple[str, ...] = ("fom", "lms", "miqp"),
    plant: str = "pybullet",
    out_dir: str | Path | None = None,
    quick: bool = False,
    duration_s: float | None = None,
    miqp_time_limit_s: float | None = None,
    log=None,
) -> dict:
    """Run the studies; returns ``{study: {"unit", "cases": [...]}}`` and writes files."""
    for s in studies:
        if s not in STUDIES:
            raise ConfigError("study", s, f"one of {STUDIES}")
    for c in controllers:
        if c not in ("fom", "lms", "miqp"):
            raise ConfigError("controller", c, "fom, lms or miqp")
    dur = duration_s if duration_s is not None else (3.0 if quick else 6.0)
    cfg = MPCConfig()
    if miqp_time_limit_s is not None:
        cfg = cfg.with_(
            miqp_time_limit_s=miqp_time_limit_s, miqp_bnb_time_limit_s=miqp_time_limit_s
        )
    elif quick:
        cfg = cfg.with_(miqp_time_limit_s=0.2)
    table: dict = {}
    for study in studies:
        values = _VALUES[study][1 if quick else 0]
        cases = []
        for value in values:
            for ctrl in controllers:
                task = case_task(study, value, ctrl, plant, dur, cfg)
                row: dict = {"value": value, "controller": ctrl}
                if ctrl == "lms" and (task.cfg.horizon != 35 or abs(task.cfg.dt - 0.03) > 1e-12):
                    row["skipped"] = "the LMS model is trained for h = 0.03 s, N = 35"
                else:
                    try:
                        _, met = run_task(task)
                        row.update(
                            {
                                k: met[k]
                                for k in (
                                    "rms_err_mm",
                                    "max_err_mm",
                                    "final_err_mm",
                                    "solve_ms_median",
                                    "solve_ms_p95",
                                    "mode_counts",
                                    "events",
                                )
                                if k in met
                            }
                        )
                        if "lateral_err_at_3s_mm" in met:
                            row["lateral_err_at_3s_mm"] = met["lateral_err_at_3s_mm"]
                    except TacdexError as exc:
                        row["error"] = f"{type(exc).__name__}: {exc}"
                cases.append(row)
                if log is not None:
                    log(
                        f"{study} {value} {ctrl}: "
                        + ", ".join(
                            f"{k}={row[k]:.3g}"
                            for k in ("rms_err_mm", "solve_ms_median")
                            if k in row
                        )
                        + (f" {row.get('skipped', row.get('error', ''))}")
                    )
        table[study] = {"unit": _UNITS[study], "plant": plant, "duration_s": dur, "cases": cases}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        tmp = out / f".study.json.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(table, indent=1))
        tmp.replace(out / "study.json")
        for study in table:
            plot_study(out / f"{study}.png", study, table[study])
    return table


def plot_study(path: Path, study: str, entry: dict) -> None:
    """RMS error and median solve time vs the swept value, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ctrls = sorted({c["controller"] for c in entry["cases"]})
    for ctrl in ctrls:
        rows = [c for c in entry["cases"] if c["controller"] == ctrl and "rms_err_mm" in c]
        if not rows:
            continue
        v = [r["value"] for r in rows]
        axes[0].plot(v, [r["rms_err_mm"] for r in rows], "o-", label=ctrl)
        axes[1].plot(v, [r["solve_ms_median"] for r in rows], "o-", label=ctrl)
    axes[0].set_ylabel("RMS position error (mm)")
    axes[1].set_ylabel("median controller step (ms)")
    axes[1].set_yscale("log")
    for ax in axes:
        ax.set_xlabel(entry["unit"])
        ax.legend()
    fig.suptitle(f"{study} ({entry['plant']} plant, {entry['duration_s']:.0f} s runs)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(path)


def format_table(table: dict) -> str:
    """Plain-text table of a study result."""
    lines = []
    for study, entry in table.items():
        lines.append(f"== {study} [{entry['unit']}], {entry['plant']} plant")
        lines.append(
            f"{'value':>10} {'ctrl':>5} {'rms_mm':>8} {'max_mm':>8} {'final_mm':>9} "
            f"{'med_ms':>8} {'p95_ms':>8}"
        )
        for c in entry["cases"]:
            if "rms_err_mm" not in c:
                lines.append(
                    f"{c['value']:>10} {c['controller']:>5}  {c.get('skipped', c.get('error', ''))}"
                )
                continue
            lines.append(
                f"{c['value']:>10} {c['controller']:>5} {c['rms_err_mm']:8.2f} "
                f"{c['max_err_mm']:8.2f} {c['final_err_mm']:9.2f} {c['solve_ms_median']:8.2f} "
                f"{c['solve_ms_p95']:8.2f}"
            )
    return "\n".join(lines)
