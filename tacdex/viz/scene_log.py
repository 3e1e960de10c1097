"""Rerun recording of the live dual-palm loop: 3D scene, tactile images, lines, signals.

Layout: ``world/table``, ``world/box`` (true pose), ``world/box_est`` (estimated pose,
wireframe), ``world/palm0``, ``world/palm1`` as :class:`rr.Boxes3D` under
:class:`rr.Transform3D`; per palm ``palm{j}`` the tactile frame through
:func:`tacdex.viz.rerun_log.log_frame` (image, marker flow, masks, true line) plus
``palm{j}/rgb/est_line`` (the estimated contact line: the belief's first visible box edge)
and ``palm{j}/rgb/true_edge`` (the same edge from the true pose, green); controller
signals (press depth, estimated force, slip state, pose-estimate error, controller status)
under ``signals``.
A blueprint lays out the 3D view, both tactile images and the time series. The file is
written to a temporary name and renamed when complete.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from tacdex.control.tactile_loop import line_of
from tacdex.errors import ConfigError
from tacdex.viz.rerun_log import line_segment_px, log_frame

_STATUS = {
    "approach": 0,
    "press": 1,
    "execute": 2,
    "ok": 2,
    "hold": 3,
    "fallback": 4,
    "release": 5,
    "settle": 6,
    "done": 6,
}


def scene_blueprint(n_palms: int = 2) -> rrb.Blueprint:
    """3D scene on the left; both tactile images and the controller signals on the right."""
    images = [
        rrb.Spatial2DView(origin=f"palm{j}/rgb", name=f"palm {j} GelSlim") for j in range(n_palms)
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="scene"),
            rrb.Vertical(
                rrb.Horizontal(*images),
                rrb.TimeSeriesView(origin="signals", name="controller signals"),
            ),
        ),
        collapse_panels=True,
    )


def _transform(rec: rr.RecordingStream, path: str, X: np.ndarray) -> None:
    rec.log(path, rr.Transform3D(translation=X[:3, 3], mat3x3=X[:3, :3]))


class SceneRecorder:
    """Collects ticks of :func:`tacdex.control.execution.execute` into an .rrd file.

    Poses and signals are logged every tick, the tactile images every ``image_every``-th
    tick (uncompressed images dominate the file size).
    """

    def __init__(self, path: str | Path, n_palms: int = 2, image_every: int = 4) -> None:
        if not (isinstance(image_every, int) and image_every >= 1):
            raise ConfigError("image_every", image_every, "an integer >= 1")
        self.image_every = image_every
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.rec = rr.RecordingStream("tacdex", recording_id=f"tacdex-run-{self.path.stem}")
        self.rec.save(str(self._tmp))
        self.rec.send_blueprint(scene_blueprint(n_palms))
        self.rec.log(
            "world/table",
            rr.Boxes3D(
                centers=[[0, 0, -0.025]], half_sizes=[[0.3, 0.3, 0.025]], colors=[[150, 150, 160]]
            ),
            static=True,
        )
        self.tick = 0
        self._size: tuple[float, ...] | None = None

    def log_tick(self, info: dict[str, object]) -> None:
        """Log one control tick (the dict :func:`execute` passes to its hook)."""
        rec = self.rec
        rec.set_time("tick", sequence=self.tick)
        rec.set_time("sim_time", duration=float(info["t_s"]))
        images = self.tick % self.image_every == 0
        self.tick += 1
        size = tuple(float(v) for v in info["size_m"])
        if size != self._size:
            half = [[v / 2 for v in size]]
            rec.log("world/box/shape", rr.Boxes3D(half_sizes=half, colors=[[220, 130, 50]]))
            rec.log(
                "world/box_est/shape",
                rr.Boxes3D(
                    half_sizes=half,
                    colors=[[60, 200, 255]],
                    fill_mode=rr.components.FillMode.MajorWireframe,
                ),
            )
            self._size = size
        _transform(rec, "world/box", np.asarray(info["truth"]))
        _transform(rec, "world/box_est", np.asarray(info["X_est"]))
        frames = info["frames"]
        for j, X in enumerate(info["X_WS"]):
            _transform(rec, f"world/palm{j}", np.asarray(X))
            if self.tick == 1:
                rec.log(
                    f"world/palm{j}/shape",
                    rr.Boxes3D(
                        centers=[[0, 0, -0.005]],
                        half_sizes=[[0.03, 0.02, 0.005]],
                        colors=[[120, 140, 120]],
                    ),
                    static=True,
                )
            f = frames[j]
            if f is None:
                continue
            if images:
                log_frame(rec, f, f"palm{j}")
            e = info["estimates"][j]
            seg = None
            if math.isfinite(e.angle_rad) and math.isfinite(e.offset_m):
                seg = line_segment_px(
                    np.array([e.angle_rad, e.offset_m, 0.03]), f.shape, f.mm_per_px
                )
            H, W = f.shape
            fp = (W * f.mm_per_px * 1e-3, H * f.mm_per_px * 1e-3)
            true = line_of(size, f.object_pose_in_sensor, fp)
            tseg = line_segment_px(np.array([true[0], true[1], 0.03]), f.shape, f.mm_per_px)
            if tseg is not None:
                rec.log(f"palm{j}/rgb/true_edge", rr.LineStrips2D([tseg], colors=[0, 255, 0]))
            else:
                rec.log(f"palm{j}/rgb/true_edge", rr.Clear(recursive=False))
            if seg is not None:
                rec.log(
                    f"palm{j}/rgb/est_line", rr.LineStrips2D([seg], colors=[255, 0, 255], radii=1.0)
                )
            else:
                rec.log(f"palm{j}/rgb/est_line", rr.Clear(recursive=False))
            rec.log(f"signals/palm{j}/press_mm", rr.Scalars(1e3 * info["press_m"][j]))
            force = e.normal_force_n if math.isfinite(e.normal_force_n) else 0.0
            rec.log(f"signals/palm{j}/est_force_n", rr.Scalars(force))
            rec.log(f"signals/palm{j}/est_slip", rr.Scalars(float(e.slip_state)))
        X_est, truth = np.asarray(info["X_est"]), np.asarray(info["truth"])
        rec.log(
            "signals/pose_est_err_mm",
            rr.Scalars(1e3 * float(np.linalg.norm(X_est[:2, 3] - truth[:2, 3]))),
        )
        rec.log("signals/status", rr.Scalars(float(_STATUS.get(str(info["status"]), -1))))

    def close(self) -> Path:
        """Finish the file (atomic rename) and return its path."""
        self.rec.flush()
        self.rec.disconnect()
        os.replace(self._tmp, self.path)
        return self.path
