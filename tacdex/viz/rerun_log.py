"""Log tactile frames to a rerun recording (.rrd).

Layout, per sensor under ``{prefix}``: ``rgb`` (camera image), ``rgb/markers`` (flow
arrows from rest to current marker positions), ``rgb/true_line`` (ground-truth contact
line), ``depth`` (indentation, mm), ``masks`` (0 free, 1 slipping contact, 2 sticking
contact) and scalar time series under ``signals`` (normal force, shear force, slip state).
Recordings are written to a temporary file and renamed when complete.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tacdex.sim.frame import TactileFrame


def line_segment_px(
    line: np.ndarray, shape: tuple[int, int], mm_per_px: float
) -> np.ndarray | None:
    """End points (2 x 2, (u, v) px) of a contact line (angle_rad, offset_m, length_m)."""
    if line is None or not np.all(np.isfinite(line)):
        return None
    theta, offset, length = (float(v) for v in line)
    H, W = shape
    m_per_px = mm_per_px * 1e-3
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    n = np.array([-math.sin(theta), math.cos(theta)])
    t = np.array([math.cos(theta), math.sin(theta)])
    mid = c + n * offset / m_per_px
    half = 0.5 * length / m_per_px
    return np.stack([mid - half * t, mid + half * t])


def sensor_blueprint(prefixes: Iterable[str]) -> rrb.Blueprint:
    """A blueprint laying out, for each sensor, its image with overlays, depth and signals."""
    cols = []
    for p in prefixes:
        cols.append(
            rrb.Vertical(
                rrb.Spatial2DView(origin=f"{p}/rgb", name=f"{p} rgb + markers"),
                rrb.Horizontal(
                    rrb.Spatial2DView(origin=f"{p}/depth", name=f"{p} depth"),
                    rrb.Spatial2DView(origin=f"{p}/masks", name=f"{p} stick/slip"),
                ),
                rrb.TimeSeriesView(origin=f"{p}/signals", name=f"{p} signals"),
            )
        )
    return rrb.Blueprint(rrb.Horizontal(*cols), collapse_panels=True)


def log_estimate(
    rec: rr.RecordingStream,
    frame: TactileFrame,
    line: np.ndarray | None,
    slip_state: int,
    prefix: str = "sensor",
) -> None:
    """Log an estimator's contact line (red, beside the true one) and slip state."""
    seg = None if line is None else line_segment_px(line, frame.shape, frame.mm_per_px)
    if seg is not None:
        rec.log(f"{prefix}/rgb/est_line", rr.LineStrips2D([seg], colors=[255, 40, 40], radii=1.0))
    else:
        rec.log(f"{prefix}/rgb/est_line", rr.Clear(recursive=False))
    rec.log(f"{prefix}/signals/slip_state_est", rr.Scalars(float(slip_state)))


def log_frame(rec: rr.RecordingStream, frame: TactileFrame, prefix: str = "sensor") -> None:
    """Log one frame (images, marker flow, masks, true contact line, signals)."""
    rec.log(f"{prefix}/rgb", rr.Image(frame.rgb))
    if frame.markers_px is not None and frame.markers_ref_px is not None:
        rec.log(
            f"{prefix}/rgb/markers",
            rr.Arrows2D(
                origins=frame.markers_ref_px,
                vectors=(frame.markers_px - frame.markers_ref_px) * 3.0,
                colors=[255, 255, 0],
                radii=0.5,
            ),
        )
    if frame.depth_mm is not None:
        rec.log(f"{prefix}/depth", rr.DepthImage(frame.depth_mm, meter=1000.0))
    if frame.contact_mask is not None:
        masks = frame.contact_mask.astype(np.uint8) + frame.stick_mask.astype(np.uint8)
        rec.log(f"{prefix}/masks", rr.SegmentationImage(masks))
        seg = line_segment_px(frame.contact_line, frame.shape, frame.mm_per_px)
        if seg is not None:
            rec.log(
                f"{prefix}/rgb/true_line", rr.LineStrips2D([seg], colors=[0, 255, 0], radii=1.0)
            )
        else:
            rec.log(f"{prefix}/rgb/true_line", rr.Clear(recursive=False))
        rec.log(f"{prefix}/signals/normal_force_n", rr.Scalars(frame.normal_force_n))
        shear = float(np.linalg.norm(frame.tangential_force_n))
        rec.log(f"{prefix}/signals/shear_force_n", rr.Scalars(shear))
        rec.log(f"{prefix}/signals/slip_state", rr.Scalars(float(frame.slip_state)))


def write_recording(
    frames: list[TactileFrame],
    path: str | Path,
    prefix: str = "sensor",
    estimates: list[tuple[np.ndarray | None, int]] | None = None,
) -> Path:
    """Write ``frames`` to a rerun recording at ``path`` (atomic: temp file, then rename).

    ``estimates``, when given, holds one (contact line or None, slip state) per frame, logged
    beside the truth.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    rec = rr.RecordingStream("tacdex", recording_id=f"tacdex-{path.stem}")
    rec.save(str(tmp))
    rec.send_blueprint(sensor_blueprint([prefix]))
    for i, f in enumerate(frames):
        rec.set_time("frame", sequence=i)
        rec.set_time("time", duration=float(f.t_s))
        log_frame(rec, f, prefix)
        if estimates is not None:
            log_estimate(rec, f, estimates[i][0], estimates[i][1], prefix)
    rec.flush()
    rec.disconnect()
    os.replace(tmp, path)
    return path


def recording_rows(path: str | Path) -> dict[str, int]:
    """Rows logged per entity path in an .rrd file (for checks and tests)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    for line in RrdReader(str(path)).stream().collect().summary().splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].startswith("rows="):
            rows[parts[0]] = rows.get(parts[0], 0) + int(parts[1].removeprefix("rows="))
    return rows
