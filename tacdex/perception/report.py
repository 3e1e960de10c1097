"""PNG report of ``tacdex eval``: error histograms, slip confusion matrix, worst cases."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from tacdex.sim.frame import SlipState, TactileFrame


def write_report(
    path: str | Path,
    metrics: dict[str, object],
    angle_err_deg: list[float],
    offset_err_mm: list[float],
    confusion: np.ndarray,
    worst: list[tuple[float, int, int]],
    episodes: list[list[TactileFrame]],
) -> None:
    """Write the evaluation report PNG (temporary name, then rename)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.viz.confusion import draw_confusion

    fig, axes = plt.subplots(2, 3, figsize=(15, 9))
    ax = axes[0, 0]
    ax.hist(angle_err_deg or [0.0], bins=40, color="tab:blue")
    ax.set_title("line angle error (deg)")
    ax = axes[0, 1]
    ax.hist(offset_err_mm or [0.0], bins=40, color="tab:orange")
    ax.set_title("line offset error (mm)")
    accuracy = metrics.get("slip_accuracy")
    draw_confusion(
        axes[0, 2],
        confusion,
        [s.name.lower() for s in SlipState],
        title="slip accuracy "
        + (f"{accuracy:.3f}" if isinstance(accuracy, int | float) else str(accuracy)),
        xlabel="estimate",
        ylabel="truth",
    )
    for ax, (err, ci, k) in zip(axes[1], sorted(worst, reverse=True)[:3], strict=False):
        f = episodes[ci][k]
        est = OpenCVEstimator()
        e = est.estimate(f)
        ax.imshow(f.rgb)
        h, w = f.shape
        for line, colour in ((f.contact_line, "lime"), (e.contact.line, "red")):
            if line is None:
                continue
            a, off = (
                (line[0], line[1])
                if isinstance(line, np.ndarray)
                else (line.angle_rad, line.offset_m)
            )
            if not math.isfinite(a):
                continue
            c = np.array([(w - 1) / 2, (h - 1) / 2]) + off / (f.mm_per_px * 1e-3) * np.array(
                [-math.sin(a), math.cos(a)]
            )
            d = np.array([math.cos(a), math.sin(a)]) * 120
            ax.plot([c[0] - d[0], c[0] + d[0]], [c[1] - d[1], c[1] + d[1]], color=colour, lw=1)
        ax.set_title(f"episode {ci} frame {k}: {err:.2f} deg (green truth, red estimate)")
        ax.axis("off")
    fig.tight_layout()
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, p)
