"""Recording and plotting closed-loop runs: rerun ``.rrd`` files and matplotlib PNGs.

Both writers go to a temporary name in the target folder and rename when complete, so an
interrupted run never leaves a half-written file behind.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from tacdex.control.pusher_slider.loop import RunResult
from tacdex.control.pusher_slider.model import PusherSliderModel, rot
from tacdex.control.pusher_slider.params import MODE_NAMES

_MODE_COLORS = [(40, 160, 40), (220, 120, 20), (40, 90, 220), (150, 150, 150)]


def _tmp_for(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def slider_outline(model: PusherSliderModel, x: np.ndarray) -> np.ndarray:
    """Corners of the slider at state ``x`` (closed polygon, 5 x 2)."""
    a, b = 0.5 * model.slider.length_m, 0.5 * model.slider.width_m
    c = np.array([[a, b], [-a, b], [-a, -b], [a, -b], [a, b]])
    return x[:2] + c @ rot(float(x[2])).T


def write_rrd(path: str | Path, run: RunResult, model: PusherSliderModel) -> Path:
    """Log a run to a rerun recording: slider box, pusher, reference, errors, solve times."""
    import rerun as rr

    path = Path(path)
    tmp = _tmp_for(path)
    rec = rr.RecordingStream(f"tacdex_push_{run.controller}")
    rec.save(tmp)
    ref = run.reference
    n = run.inputs.shape[0]
    strip = np.c_[ref.x[: n + 1, :2], np.zeros(n + 1)]
    rec.log("world/reference", rr.LineStrips3D([strip], colors=[(200, 200, 200)]), static=True)
    hs = [0.5 * model.slider.length_m, 0.5 * model.slider.width_m, 0.5 * model.slider.height_m]
    _, lat = run.lateral_errors()
    te, err = run.position_errors()
    err_t = np.interp(run.t, te, err) if te.size else np.zeros_like(run.t)
    for i in range(n + 1):
        x = run.states[i]
        rec.set_time("step", sequence=i)
        rec.set_time("time", duration=float(run.t[i] - run.t[0]))
        mode = int(run.modes[min(i, n - 1)]) if n else -1
        rec.log(
            "world/slider",
            rr.Boxes3D(
                centers=[[x[0], x[1], hs[2]]],
                half_sizes=[hs],
                rotation_axis_angles=[rr.RotationAxisAngle(axis=[0, 0, 1], angle=float(x[2]))],
                colors=[_MODE_COLORS[mode if 0 <= mode < 3 else 3]],
            ),
        )
        cp = x[:2] + rot(float(x[2])) @ np.array([model.px, x[3]])
        rec.log("world/pusher", rr.Points3D([[cp[0], cp[1], hs[2]]], radii=[0.005]))
        nom = slider_outline(model, ref.x[i])
        rec.log(
            "world/nominal",
            rr.LineStrips3D([np.c_[nom, np.full(5, 0.001)]], colors=[(120, 120, 120)]),
        )
        rec.log("errors/position_mm", rr.Scalars([float(err_t[i] * 1e3)]))
        rec.log("errors/lateral_mm", rr.Scalars([float(lat[i] * 1e3)]))
        if i < n:
            if np.isfinite(run.solve_time_s[i]):
                rec.log("solver/solve_ms", rr.Scalars([float(run.solve_time_s[i] * 1e3)]))
            rec.log("solver/mode", rr.Scalars([float(run.modes[i])]))
            rec.log("input/pusher_speed_m_s", rr.Scalars([float(np.hypot(*run.pusher_vel[i]))]))
    rec.flush()
    rec.disconnect()
    tmp.replace(path)
    return path


def write_plot(path: str | Path, run: RunResult, model: PusherSliderModel, title: str = "") -> Path:
    """PNG with the path (slider outlines), position/lateral errors, modes and solve times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    tmp = _tmp_for(path).with_suffix(".png")
    ref = run.reference
    n = run.inputs.shape[0]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    ax = axes[0, 0]
    ax.plot(ref.x[: n + 1, 0], ref.x[: n + 1, 1], "--", color="0.6", label="reference")
    ax.plot(run.states[:, 0], run.states[:, 1], "-", color="C0", label=run.controller)
    for i in np.linspace(0, n, min(n + 1, 25)).astype(int):
        o = slider_outline(model, run.states[i])
        ax.plot(o[:, 0], o[:, 1], "-", color="C0", lw=0.5, alpha=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="best")
    ax.set_title(title or f"{run.controller} on {run.plant}, {ref.name}")
    ax = axes[0, 1]
    te, err = run.position_errors()
    ax.plot(te - run.t[0], err * 1e3, label="position error")
    _, lat = run.lateral_errors()
    ax.plot(run.t - run.t[0], np.abs(lat) * 1e3, label="|lateral error|")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("mm")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(loc="best")
    ax = axes[1, 0]
    tt = run.t[:-1] - run.t[0]
    ax.step(tt, run.modes, where="post")
    ax.set_yticks([-1, 0, 1, 2], ["fallback", *MODE_NAMES])
    ax.set_xlabel("t (s)")
    ax.set_title("first mode of the applied plan")
    ax = axes[1, 1]
    ax.plot(tt, run.solve_time_s * 1e3, ".", ms=2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("controller step (ms)")
    ax.set_yscale("log")
    finite = np.isfinite(run.solve_time_s)
    med = float(np.median(run.solve_time_s[finite]) * 1e3) if np.any(finite) else math.nan
    ax.set_title(f"solve time, median {med:.2f} ms")
    fig.tight_layout()
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    tmp.replace(path)
    return path
