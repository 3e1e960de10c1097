"""A PNG contact sheet of a tactile sequence: RGB, depth, marker flow and the true line.

Rows are chosen frames; columns: the camera image with the true contact line, the
indentation (mm), the marker flow (arrows, exaggerated) over the stick/slip masks.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tacdex.sim.frame import SlipState, TactileFrame
from tacdex.viz.rerun_log import line_segment_px


def contact_sheet(
    frames: list[TactileFrame],
    path: str | Path,
    rows: int = 4,
    flow_scale: float = 3.0,
    estimates: list[tuple[np.ndarray | None, int]] | None = None,
) -> Path:
    """Save a contact sheet of ``rows`` evenly spaced frames to ``path`` (PNG, atomic).

    ``estimates``: optional (contact line or None, slip state) per frame, drawn in red beside
    the true line and named in the title.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx = np.unique(np.linspace(0, len(frames) - 1, min(rows, len(frames))).round().astype(int))
    fig, axes = plt.subplots(len(idx), 3, figsize=(12, 3.1 * len(idx)), squeeze=False)
    for row, k in zip(axes, idx, strict=True):
        f = frames[k]
        row[0].imshow(f.rgb)
        seg = line_segment_px(f.contact_line, f.shape, f.mm_per_px)
        if seg is not None:
            row[0].plot(seg[:, 0], seg[:, 1], "-", color="lime", lw=1.5, label="true line")
        title = f"frame {k}  t={f.t_s * 1e3:.0f} ms  true {SlipState(f.slip_state).name}"
        if estimates is not None:
            est_line, est_slip = estimates[k]
            est = None if est_line is None else line_segment_px(est_line, f.shape, f.mm_per_px)
            if est is not None:
                row[0].plot(est[:, 0], est[:, 1], "--", color="red", lw=1.2, label="estimate")
            title += f" / est {SlipState(est_slip).name}"
        row[0].set_title(title, fontsize=9)
        im = row[1].imshow(f.depth_mm, cmap="magma")
        fig.colorbar(im, ax=row[1], fraction=0.035, label="depth (mm)")
        row[1].set_title(f"normal force {f.normal_force_n:.2f} N")
        masks = f.contact_mask.astype(np.uint8) + f.stick_mask.astype(np.uint8)
        row[2].imshow(masks, cmap="gray", vmin=0, vmax=2)
        d = (f.markers_px - f.markers_ref_px) * flow_scale
        row[2].quiver(
            f.markers_ref_px[:, 0],
            f.markers_ref_px[:, 1],
            d[:, 0],
            d[:, 1],
            color="orange",
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.003,
        )
        row[2].set_title(f"marker flow x{flow_scale:g} over stick (white) / slip (grey)")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.png")
    fig.savefig(tmp, dpi=80)
    plt.close(fig)
    os.replace(tmp, path)
    return path
