"""The GelSlim sensor model: a pure function of (sensor config, object geometry and pose in
the sensor frame, contact memory), engine-agnostic.

:class:`GelSlimModel` renders one :class:`~tacdex.sim.frame.TactileFrame` per call from an
object shape and its pose X_SO. Physics engines only supply poses (see
:mod:`tacdex.sim.pybullet_sensor`). All the work happens on the region of the image the
contact can influence (contact box + the gel kernel's reach), so a frame costs far less than
a camera render.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from tacdex.errors import ConfigError, SimulationError
from tacdex.sim import gel
from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.contact_truth import contact_line, slip_state
from tacdex.sim.frame import TactileFrame
from tacdex.sim.image_effects import ImageEffects
from tacdex.sim.markers import marker_grid_px, marker_layer, sample_field, warp_layer
from tacdex.sim.shading import Shader
from tacdex.sim.shapes import Shape
from tacdex.sim.shear import ShearMemory
from tacdex.sim.transforms import invert

Roi = tuple[slice, slice]
_DILATE = np.ones((5, 5), np.uint8)


def _union(a: Roi | None, b: Roi | None) -> Roi | None:
    if a is None:
        return b
    if b is None:
        return a
    return (
        slice(min(a[0].start, b[0].start), max(a[0].stop, b[0].stop)),
        slice(min(a[1].start, b[1].start), max(a[1].stop, b[1].stop)),
    )


class GelSlimModel:
    """Simulated GelSlim: depth, shaded RGB with markers, marker positions, ground truth.

    Args:
        config: the sensor (default GelSlim 3.0).
        options: seeded image randomisation (default: clean images).
        seed: seed of every random choice (lighting variation, noise); same seed, same bytes.

    The model is stateful only through its shear memory: call :meth:`render` once per
    camera frame, in time order, and :meth:`reset` between independent episodes.
    """

    def __init__(
        self, config: SensorConfig | None = None, options: ImageOptions | None = None, seed: int = 0
    ) -> None:
        self.config = config or gelslim3()
        self.options = options or ImageOptions()
        cfg = self.config
        H, W = cfg.shape
        self.m_per_px = cfg.m_per_px
        self.x_m = ((np.arange(W) - (W - 1) / 2) * self.m_per_px).astype(np.float32)
        self.y_m = ((np.arange(H) - (H - 1) / 2) * self.m_per_px).astype(np.float32)
        self.sigma_px = cfg.kernel_sigma_mm / cfg.mm_per_px
        self._reach = gel.kernel_radius_px(self.sigma_px) + 2
        rng = np.random.default_rng(seed)
        self.effects = ImageEffects(cfg.shape, len(cfg.lights), self.options, rng)
        self.shader = Shader(cfg, self.effects.light_scale)
        # Image formation in 8 bits: colour (LUT) x gain / 128, gain = illumination x the
        # markers' transmission; the gain's 1/128 steps sit far below the sensor noise.
        self._illum128 = np.clip(self.effects.illumination * 128.0 + 0.5, 0, 255).astype(np.uint8)
        self.markers_ref_px = marker_grid_px(cfg)
        coverage = marker_layer(
            cfg.shape, self.markers_ref_px, cfg.marker_radius_mm / cfg.mm_per_px
        )
        self._layer = np.clip(255.0 * (1.0 - cfg.marker_darkness * coverage) + 0.5, 0, 255).astype(
            np.uint8
        )
        flat = np.ascontiguousarray(np.broadcast_to(self.shader.flat_color, (H, W, 3)))
        self._clean_ref = self._compose(flat, self._layer, (slice(0, H), slice(0, W)))
        self.rgb_ref = self.effects.add_noise(self._clean_ref, reference=True)
        self.shear = ShearMemory(
            cfg.shape, self.x_m, self.y_m, cfg.shear_stiffness_n_per_m3, self.m_per_px**2
        )
        self._field: tuple[Roi, np.ndarray, np.ndarray] | None = None
        self._prev_X: np.ndarray | None = None
        self._prev_roi: Roi | None = None

    def reset(self) -> None:
        """Release the object: clear the shear memory (the gel returns to rest)."""
        self.shear.reset()
        self._field = None
        self._prev_X = None
        self._prev_roi = None

    def _compose(self, shade: np.ndarray, transmission: np.ndarray, roi: Roi) -> np.ndarray:
        """Camera image (uint8) from the shading and the markers' transmission (uint8)."""
        gain = cv2.multiply(self._illum128[roi], transmission, scale=1.0 / 255.0)
        return cv2.multiply(shade, cv2.merge([gain, gain, gain]), scale=1.0 / 128.0)

    def _contact_region(self, shape: Shape, X_SO: np.ndarray) -> tuple[Roi, np.ndarray] | None:
        """Bounding ROI of the pixels the object may penetrate, and a mask of them in it."""
        pts = shape.footprint_below(X_SO, 0.0)
        if pts is None:
            return None
        H, W = self.config.shape
        uv = pts / self.m_per_px + np.array([(W - 1) / 2, (H - 1) / 2])
        u0, v0 = np.floor(uv.min(0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(0)).astype(int) + 3
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W), min(v1, H)
        if u1 <= u0 or v1 <= v0:
            return None
        hull = cv2.convexHull(np.round((uv - [u0, v0]) * 16).astype(np.int32))
        mask = np.zeros((v1 - v0, u1 - u0), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 4)
        mask = cv2.dilate(mask, _DILATE)
        return (slice(v0, v1), slice(u0, u1)), mask

    def _padded(self, roi: Roi) -> Roi:
        H, W = self.config.shape
        r = self._reach
        return (
            slice(max(roi[0].start - r, 0), min(roi[0].stop + r, H)),
            slice(max(roi[1].start - r, 0), min(roi[1].stop + r, W)),
        )

    def _penetration(
        self, shape: Shape, X_SO: np.ndarray, region: tuple[Roi, np.ndarray] | None, work: Roi
    ) -> np.ndarray:
        """Geometric penetration (m) of the object into the undeformed gel, over ``work``."""
        rs, cs = work
        pen = np.zeros((rs.stop - rs.start, cs.stop - cs.start), np.float32)
        if region is None:
            return pen
        (crs, ccs), cmask = region
        cr, cc = np.divmod(np.flatnonzero(cmask), cmask.shape[1])
        cr += crs.start
        cc += ccs.start
        z = shape.lowest_surface_z(X_SO, self.x_m[cc], self.y_m[cr])
        hit = np.isfinite(z) & (z < 0)
        pen[cr[hit] - rs.start, cc[hit] - cs.start] = -z[hit]
        peak_mm = float(pen.max()) * 1e3
        if peak_mm >= self.config.gel_thickness_mm:
            raise SimulationError(
                f"object penetrates {peak_mm:.3f} mm, through the "
                f"{self.config.gel_thickness_mm} mm gel"
            )
        return pen

    def _carried(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Surface displacement (m) the last frame's elastic field gave these pixels."""
        out = np.zeros((len(rows), 2), np.float32)
        if self._field is None:
            return out
        (rs, cs), fx, fy = self._field
        r, c = rows - rs.start, cols - cs.start
        h, w = fx.shape
        inside = len(r) == 0 or (r.min() >= 0 and r.max() < h and c.min() >= 0 and c.max() < w)
        sel = slice(None) if inside else (r >= 0) & (r < h) & (c >= 0) & (c < w)
        flat = (r * w + c)[sel]
        out[sel, 0] = fx.ravel()[flat]
        out[sel, 1] = fy.ravel()[flat]
        return out * np.float32(self.m_per_px)
        out[:, 0] = fx.ravel()[flat]
        out[:, 1] = fy.ravel()[flat]
        return out * np.float32(self.m_per_px)

    def _surface_field(
        self, u_m: np.ndarray, local: np.ndarray, contact: np.ndarray, work: Roi
    ) -> tuple[np.ndarray, np.ndarray]:
        """Gel surface displacement (px) over ``work``: the contact's, spread by the gel."""
        h, w = contact.shape
        to_px = np.float32(1.0 / self.m_per_px)
        ux = np.zeros((h, w), np.float32)
        uy = np.zeros((h, w), np.float32)
        ux.ravel()[local] = u_m[:, 0] * to_px
        uy.ravel()[local] = u_m[:, 1] * to_px
        fx, fy = gel.spread(ux, uy, contact, self.sigma_px)
        self._field = (work, fx, fy)
        return fx, fy

    def render(
        self,
        shape: Shape,
        X_SO: np.ndarray,
        friction: float = 0.5,
        t_s: float = 0.0,
        normal_force_n: float | None = None,
    ) -> TactileFrame:
        """Render the frame for ``shape`` at pose ``X_SO`` (4 x 4, m) touching the gel.

        Args:
            shape: the object's geometry.
            X_SO: pose of the object in the sensor frame (4 x 4, m).
            friction: object-gel Coulomb coefficient.
            t_s: the frame's time stamp (s).
            normal_force_n: the contact's total normal force (N) when a physics engine
                resolves it; the pressure field keeps its shape and is scaled to that total.
                None: the gel's own stiffness sets it (k_n x penetration).

        Raises :class:`~tacdex.errors.SimulationError` if the object reaches the gel's backing.
        """
        X_SO = np.asarray(X_SO, dtype=np.float64)
        if X_SO.shape != (4, 4) or not np.all(np.isfinite(X_SO)):
            raise ConfigError("X_SO", X_SO, "a finite 4 x 4 pose")
        if not (math.isfinite(friction) and friction > 0):
            raise ConfigError("friction", friction, "a finite coefficient > 0")
        cfg = self.config
        H, W = cfg.shape
        region = self._contact_region(shape, X_SO)
        croi = self._padded(region[0]) if region is not None else None
        work = _union(croi, self._prev_roi)
        delta = np.eye(4) if self._prev_X is None else X_SO @ invert(self._prev_X)
        self._prev_X, self._prev_roi = X_SO, croi
        depth_mm = np.zeros((H, W), np.float32)
        contact_mask = np.zeros((H, W), bool)
        stick_mask = np.zeros((H, W), bool)
        markers_px = self.markers_ref_px.copy()
        rgb = self._clean_ref.copy()
        normal_force, shear_force, n_contact, n_slip = 0.0, np.zeros(2), 0, 0
        line = np.full(3, np.nan)
        if work is not None:
            rs, cs = work
            pen = self._penetration(shape, X_SO, region, work)
            depth, contact = gel.indentation(pen, self.sigma_px)
            local = np.flatnonzero(contact)
            lr, lc = np.divmod(local, cs.stop - cs.start)
            rows, cols = lr + rs.start, lc + cs.start
            p = pen.ravel()[local] * np.float32(cfg.normal_stiffness_n_per_m3)
            if normal_force_n is not None and len(p):
                if not (math.isfinite(normal_force_n) and normal_force_n >= 0):
                    raise ConfigError("normal_force_n", normal_force_n, "a finite force >= 0 (N)")
                p *= np.float32(
                    normal_force_n / (float(p.sum(dtype=np.float64)) * self.m_per_px**2)
                )
            idx = rows * W + cols
            sh = self.shear.update(idx, p, friction, delta, self._carried(rows, cols))
            dx_px, dy_px = self._surface_field(sh.u_m, local, contact, work)
            inside = (
                (markers_px[:, 0] >= cs.start)
                & (markers_px[:, 0] <= cs.stop - 1)
                & (markers_px[:, 1] >= rs.start)
                & (markers_px[:, 1] <= rs.stop - 1)
            )
            local_px = self.markers_ref_px[inside] - np.array([cs.start, rs.start], np.float32)
            markers_px[inside, 0] += sample_field(dx_px, local_px)
            markers_px[inside, 1] += sample_field(dy_px, local_px)
            layer = warp_layer(self._layer, dx_px, dy_px, work)
            rgb[rs, cs] = self._compose(self.shader.shade(depth), layer, work)
            np.multiply(depth, np.float32(1e3), out=depth_mm[rs, cs])
            contact_mask[rs, cs] = contact
            stick_mask.reshape(-1)[idx[~sh.slip]] = True
            normal_force = float(p.sum(dtype=np.float64)) * self.m_per_px**2
            shear_force = sh.force_n
            n_contact, n_slip = len(idx), int(np.count_nonzero(sh.slip))
            if n_contact:
                line = contact_line(shape, X_SO, rows, cols, self.m_per_px)
        return TactileFrame(
            rgb=self.effects.add_noise(rgb),
            rgb_ref=self.rgb_ref,
            mm_per_px=cfg.mm_per_px,
            markers_px=markers_px,
            markers_ref_px=self.markers_ref_px,
            t_s=float(t_s),
            depth_mm=depth_mm,
            contact_mask=contact_mask,
            stick_mask=stick_mask,
            slip_state=int(slip_state(n_contact, n_slip)),
            contact_line=line,
            normal_force_n=normal_force,
            tangential_force_n=shear_force,
            object_pose_in_sensor=X_SO.copy(),
        )
