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
from typing import NamedTuple

import cv2
import numpy as np
from numba import njit

from tacdex.errors import ConfigError, SimulationError
from tacdex.sim import gel
from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.contact_truth import contact_line, slip_state
from tacdex.sim.frame import TactileFrame
from tacdex.sim.image_effects import ImageEffects
from tacdex.sim.markers import (
    FieldSampler,
    marker_grid_px,
    marker_layer,
    pixel_grid,
)
from tacdex.sim.shading import Shader
from tacdex.sim.shapes import Shape
from tacdex.sim.shear import ShearMemory
from tacdex.sim.transforms import invert

Roi = tuple[slice, slice]


class Region(NamedTuple):
    """Where an object may touch the gel: a bounding ROI (image rows, columns) and the mask
    of candidate pixels in it (uint8, 0 / 1)."""

    roi: Roi
    mask: np.ndarray


#: Band cover of a contact: strips of about this length (px), at most this many, used
#: when they cover less than this fraction of the bounding box.
_STRIP_PX = 30
_MAX_STRIPS = 12
_BAND_GAIN = 0.85
#: A penetrated pixel touches the object where its penetration reaches this fraction of
#: the blurred skirt (1 - 1e-4: 0.05 um on a 0.5 mm press).
_TOUCH_TOLERANCE = np.float32(1.0 - 1e-4)
_GROW = np.array([[-1.5, -1.5], [-1.5, 1.5], [1.5, -1.5], [1.5, 1.5]])


def _zeros_outside(shape: tuple[int, int], roi: Roi | None) -> np.ndarray:
    """A new float32 image, zero outside ``roi`` and left unset inside it."""
    if roi is None:
        return np.zeros(shape, np.float32)
    out = np.empty(shape, np.float32)
    rs, cs = roi
    out[: rs.start] = 0.0
    out[rs.stop :] = 0.0
    out[rs, : cs.start] = 0.0
    out[rs, cs.stop :] = 0.0
    return out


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
        saturate: what an object pushed through the whole gel does. False: the render
            raises :class:`~tacdex.errors.SimulationError` (a kinematic scene asked for the
            impossible). True: the gel bottoms out against its rigid backing, so the
            indentation saturates at the gel thickness and frames keep coming (dynamic
            scenes, where a soft-contact engine may let a hard push overshoot the gel).

    The model is stateful only through its shear memory: call :meth:`render` once per
    camera frame, in time order, and :meth:`reset` between independent episodes.
    """

    def __init__(
        self,
        config: SensorConfig | None = None,
        options: ImageOptions | None = None,
        seed: int = 0,
        saturate: bool = False,
    ) -> None:
        self.config = config or gelslim3()
        self.saturate = bool(saturate)
        self.options = options or ImageOptions()
        cfg = self.config
        H, W = cfg.shape
        self._shape = (H, W)
        self._centre = np.array([(W - 1) / 2, (H - 1) / 2])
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
        self._sampler = FieldSampler(self.markers_ref_px)
        coverage = marker_layer(
            cfg.shape, self.markers_ref_px, cfg.marker_radius_mm / cfg.mm_per_px
        )
        self._layer = np.clip(255.0 * (1.0 - cfg.marker_darkness * coverage) + 0.5, 0, 255).astype(
            np.uint8
        )
        self._flat = np.ascontiguousarray(np.broadcast_to(self.shader.flat_color, (H, W, 3)))
        self._clean_ref = self._compose(self._flat, self._layer, (slice(0, H), slice(0, W)))
        self.rgb_ref = self.effects.add_noise(self._clean_ref, reference=True)
        self.shear = ShearMemory(
            cfg.shape, self.x_m, self.y_m, cfg.shear_stiffness_n_per_m3, self.m_per_px**2
        )
        self._grid = pixel_grid(cfg.shape)
        # Zero scratch images (penetration; spread field and weight), zero between frames.
        self._pen_buf = np.zeros((H, W), np.float32)
        self._stack_buf = np.zeros((H, W, 3), np.float32)
        self._field: Region | None = None
        self._prev_X: np.ndarray | None = None
        self._prev_roi: Roi | None = None

    def reset(self) -> None:
        """Release the object: clear the shear memory (the gel returns to rest)."""
        self.shear.reset()
        self._field = None
        self._prev_X = None
        self._prev_roi = None

    def _compose(
        self, shade: np.ndarray, transmission: np.ndarray, roi: Roi, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Camera image (uint8) from the shading and the markers' transmission (uint8).

        Written into ``out`` (h x w x 3 uint8, e.g. a view of the frame) when given.
        """
        gain = cv2.multiply(self._illum128[roi], transmission, scale=1.0 / 255.0)
        gain3 = cv2.cvtColor(gain, cv2.COLOR_GRAY2RGB)
        if out is None:
            return cv2.multiply(shade, gain3, scale=1.0 / 128.0)
        return cv2.multiply(shade, gain3, dst=out, scale=1.0 / 128.0)

    def _contact_region(self, shape: Shape, X_SO: np.ndarray) -> Region | None:
        """Bounding ROI of the pixels the object may penetrate, and a mask of them in it."""
        pts = shape.footprint_below(X_SO, 0.0)
        if pts is None:
            return None
        H, W = self._shape
        uv = pts / self.m_per_px + self._centre
        (umin, vmin), (umax, vmax) = uv.min(0).tolist(), uv.max(0).tolist()
        u0, v0 = max(math.floor(umin) - 2, 0), max(math.floor(vmin) - 2, 0)
        u1, v1 = min(math.ceil(umax) + 3, W), min(math.ceil(vmax) + 3, H)
        if u1 <= u0 or v1 <= v0:
            return None
        # The footprint's hull grown by 1.5 px each way: every pixel whose centre the object
        # can reach is a candidate (the ray cast decides).
        grown = ((uv - [u0, v0])[:, None, :] + _GROW).reshape(-1, 2)
        hull = cv2.convexHull(np.round(grown * 16).astype(np.int32))
        mask = np.zeros((v1 - v0, u1 - u0), np.uint8)
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 4)
        return Region((slice(v0, v1), slice(u0, u1)), mask)

    def _band(self, shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray) -> list[Roi]:
        """Rectangles in a ROI of ``shape`` that cover every pixel within the kernel's reach
        of the penetrated pixels (``rows`` ascending, ``cols``): a diagonal contact's band
        rather than its whole bounding box.

        Beyond the reach the gel is at rest (flat shading, markers in place), as it is
        outside the ROI. The cover is a stack of full-height row strips, each as wide as
        it needs: from the leftmost to the rightmost penetrated pixel within reach of the
        strip's rows, plus the reach (image filters pay per row, so rows are kept long).
        """
        h, w = shape
        full = [(slice(0, h), slice(0, w))]
        n = min(_MAX_STRIPS, round(h / _STRIP_PX))
        if n < 2 or len(rows) == 0:
            return full
        r = self._reach
        cuts = np.rint(np.arange(n + 1) * (h / n)).astype(np.int64)
        # Pixels within reach of strip k: rows in [cut_k - r, cut_k+1 + r), an index range
        # of the sorted rows, and their column extremes.
        c0, c1 = _strip_columns(np.asarray(rows, np.int64), np.asarray(cols, np.int64), cuts, r)
        cuts, c0, c1 = cuts.tolist(), c0.tolist(), c1.tolist()
        rects, area = [], 0
        for k in range(n):
            if c1[k] < c0[k]:
                continue  # nothing penetrated within reach of these rows
            a, b = cuts[k], cuts[k + 1]
            lo, hi = max(c0[k] - r, 0), min(c1[k] + r + 1, w)
            rects.append((slice(a, b), slice(lo, hi)))
            area += (b - a) * (hi - lo)
        return rects if area < _BAND_GAIN * h * w else full

    def _draw(
        self,
        rgb: np.ndarray,
        depth_mm: np.ndarray,
        field: np.ndarray,
        work: Roi,
        rows: np.ndarray,
        cols: np.ndarray,
    ) -> list[Roi]:
        """Shade the deformed gel, warp the markers and compose them into ``rgb`` over
        the band of ``work`` within the reach of the penetrated pixels (``rows``, ``cols``
        in ``work``); beyond it the gel keeps its rest image, as outside ``work``.

        Only the surface slopes (which need each pixel's neighbours) are computed over the
        whole ROI. Returns the band's rectangles (in ``work``) that were drawn.
        """
        rs, cs = work
        u, v = self.shader.table_coords(depth_mm, 1e-3)
        grid, out = self._grid[rs, cs], rgb[rs, cs]
        border = cv2.BORDER_REPLICATE
        bands = self._band(depth_mm.shape, rows, cols)
        for sr, sc in bands:
            inverse_map = cv2.subtract(grid[sr, sc], field[sr, sc])
            layer = cv2.remap(self._layer, inverse_map, None, cv2.INTER_LINEAR, None, border)
            shade = self.shader.lookup(u[sr, sc], v[sr, sc])
            roi = (
                slice(rs.start + sr.start, rs.start + sr.stop),
                slice(cs.start + sc.start, cs.start + sc.stop),
            )
            self._compose(shade, layer, roi, out=out[sr, sc])
        return bands

    def _padded(self, roi: Roi) -> Roi:
        H, W = self.config.shape
        r = self._reach
        return (
            slice(max(roi[0].start - r, 0), min(roi[0].stop + r, H)),
            slice(max(roi[1].start - r, 0), min(roi[1].stop + r, W)),
        )

    def _penetration(
        self, shape: Shape, X_SO: np.ndarray, region: Region | None, work: Roi
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Geometric penetration (m) of the object into the undeformed gel.

        Returns ``(rows, cols, depth)`` of the pixels the object penetrates (row-major
        order): rows and columns in ``work`` and the penetration (m, float32, > 0).
        """
        if region is None:
            return np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros(0, np.float32)
        rs, cs = work
        (crs, ccs), cmask = region
        r, c, d = shape.penetrating_pixels(
            X_SO, cmask, (crs.start, ccs.start), self.x_m, self.y_m, (rs.start, cs.start)
        )
        peak_mm = float(d.max()) * 1e3 if len(d) else 0.0
        if peak_mm >= self.config.gel_thickness_mm:
            if self.saturate:  # bottomed out: the backing stops the indentation
                np.minimum(d, np.float32(self.config.gel_thickness_mm * 1e-3), out=d)
                return r, c, d
            raise SimulationError(
                f"object penetrates {peak_mm:.3f} mm, through the "
                f"{self.config.gel_thickness_mm} mm gel"
            )
        return r, c, d

    def _indentation(
        self,
        work: Roi,
        rows: np.ndarray,
        cols: np.ndarray,
        pen_mm: np.ndarray,
        support: gel.Box | None,
        depth_mm: np.ndarray,
    ) -> np.ndarray:
        """Gel indentation over ``work`` from the penetrated pixels (``rows``, ``cols`` in
        ``work``, penetration ``pen_mm``): written into the frame's ``depth_mm`` (mm); returns
        the skirt (the blurred penetration, mm) over ``work``."""
        rs, cs = work
        at = (rows + rs.start) * self._shape[1] + (cols + cs.start)
        flat = self._pen_buf.reshape(-1)
        flat[at] = pen_mm
        try:
            pen = self._pen_buf[rs, cs]
            skirt = gel.gaussian(pen, self.sigma_px, support)
            np.maximum(pen, skirt, out=depth_mm[rs, cs])
        finally:
            flat[at] = 0.0  # the buffer stays zero between frames
        return skirt

    def _carried(self, rows: np.ndarray, cols: np.ndarray, bounds: Roi) -> np.ndarray:
        """Surface displacement (m) the last frame's elastic field gave these pixels.

        ``bounds`` is a box (image rows, columns) that holds every (rows, cols).
        """
        if self._field is None:
            return np.zeros((len(rows), 2), np.float32)
        (rs, cs), field = self._field
        r, c = rows - rs.start, cols - cs.start
        h, w = field.shape[:2]
        flat_field = field.reshape(-1, 2)
        to_m = np.float32(self.m_per_px)
        if (
            bounds[0].start >= rs.start
            and bounds[0].stop <= rs.stop
            and bounds[1].start >= cs.start
            and bounds[1].stop <= cs.stop
        ):
            return flat_field[r * w + c] * to_m
        out = np.zeros((len(rows), 2), np.float32)
        sel = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out[sel] = flat_field[(r * w + c)[sel]]
        return out * to_m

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

        Raises :class:`~tacdex.errors.SimulationError` if the object reaches the gel's backing
        (unless the model was built with ``saturate=True``).
        """
        X_SO = np.asarray(X_SO, dtype=np.float64)
        if X_SO.shape != (4, 4) or not np.isfinite(X_SO).all():
            raise ConfigError("X_SO", X_SO, "a finite 4 x 4 pose")
        if not (math.isfinite(friction) and friction > 0):
            raise ConfigError("friction", friction, "a finite coefficient > 0")
        cfg = self.config
        H, W = self._shape
        region = self._contact_region(shape, X_SO)
        croi = self._padded(region[0]) if region is not None else None
        work = _union(croi, self._prev_roi)
        delta = np.eye(4) if self._prev_X is None else X_SO @ invert(self._prev_X)
        self._prev_X, self._prev_roi = X_SO, croi
        depth_mm = _zeros_outside((H, W), work)
        contact_mask = np.zeros((H, W), bool)
        stick_mask = np.zeros((H, W), bool)
        markers_px = self.markers_ref_px.copy()
        # The contact is drawn on a copy of the rest image; the sensor noise goes on last.
        rgb = self._clean_ref.copy()
        normal_force, shear_force, n_contact, n_slip = 0.0, np.zeros(2), 0, 0
        stiffness = math.nan
        line = None
        if work is not None:
            rs, cs = work
            hr, hc, hit_pen = self._penetration(shape, X_SO, region, work)
            # Every penetrated pixel lies in the candidate region's box.
            support = None
            if region is not None:
                crs, ccs = region.roi
                support = (
                    crs.start - rs.start,
                    crs.stop - rs.start,
                    ccs.start - cs.start,
                    ccs.stop - cs.start,
                )
            hit_mm = hit_pen * np.float32(1e3)
            skirt = self._indentation(work, hr, hc, hit_mm, support, depth_mm)
            # In contact: penetrated pixels that reach the deformed surface (see gel.py).
            # Inside a flat face the skirt equals the penetration, so the test allows the
            # blur's float32 rounding (and the pyramid's 1e-7 relative error) there.
            lr, lc, p = _touching(
                hr, hc, hit_pen, hit_mm, skirt, np.float32(cfg.normal_stiffness_n_per_m3)
            )
            rows, cols = lr + rs.start, lc + cs.start
            if normal_force_n is not None and len(p):
                if not (math.isfinite(normal_force_n) and normal_force_n >= 0):
                    raise ConfigError("normal_force_n", normal_force_n, "a finite force >= 0 (N)")
                p *= np.float32(
                    normal_force_n / (float(p.sum(dtype=np.float64)) * self.m_per_px**2)
                )
            idx = rows * W + cols
            bounds = region[0] if region is not None else work

            def carried(new: np.ndarray) -> np.ndarray:
                return self._carried(rows[new], cols[new], bounds)

            sh = self.shear.update(idx, p, friction, delta, carried, (rows, cols))
            field = gel.spread_points(
                skirt.shape,
                lr,
                lc,
                sh.u_m * np.float32(1.0 / self.m_per_px),
                self.sigma_px,
                support=support,
                scratch=(self._stack_buf, rs.start, cs.start),
            )
            self._field = (work, field)
            inside, moved = self._sampler.sample(field, work)
            markers_px[inside] += moved
            if len(hr):
                self._draw(rgb, depth_mm[rs, cs], field, work, hr, hc)
            contact_mask.reshape(-1)[idx] = True
            stick_mask.reshape(-1)[idx[~sh.slip]] = True
            normal_force = float(p.sum(dtype=np.float64)) * self.m_per_px**2
            shear_force = sh.force_n
            n_contact, n_slip = len(idx), int(np.count_nonzero(sh.slip))
            stiffness = sh.stiffness_ratio
            if n_contact:
                line = contact_line(shape, X_SO, rows, cols, self.m_per_px)
        return TactileFrame(
            rgb=self.effects.add_noise_inplace(rgb),
            rgb_ref=self.rgb_ref,
            mm_per_px=cfg.mm_per_px,
            markers_px=markers_px,
            markers_ref_px=self.markers_ref_px,
            t_s=float(t_s),
            depth_mm=depth_mm,
            contact_mask=contact_mask,
            stick_mask=stick_mask,
            slip_state=int(slip_state(n_contact, n_slip, stiffness)),
            contact_line=np.full(3, np.nan) if line is None else line,
            normal_force_n=normal_force,
            tangential_force_n=shear_force,
            object_pose_in_sensor=X_SO.copy(),
        )


@njit(
    "Tuple((i8[::1], i8[::1], f4[::1]))(i8[:], i8[:], f4[:], f4[:], f4[:, :], f4)",
    cache=True,
    nogil=True,
)
def _touching(rows, cols, pen_m, pen_mm, skirt_mm, k_n):
    """The penetrated pixels that reach the deformed surface (``pen_mm >= skirt_mm *
    _TOUCH_TOLERANCE``, float32 as numpy's), in their order: their rows, columns and
    Winkler pressure ``k_n pen_m`` (Pa)."""
    n = len(rows)
    keep = np.empty(n, np.bool_)
    m = 0
    for i in range(n):
        keep[i] = pen_mm[i] >= skirt_mm[rows[i], cols[i]] * _TOUCH_TOLERANCE
        m += keep[i]
    r = np.empty(m, np.int64)
    c = np.empty(m, np.int64)
    p = np.empty(m, np.float32)
    j = 0
    for i in range(n):
        if keep[i]:
            r[j], c[j], p[j] = rows[i], cols[i], pen_m[i] * k_n
            j += 1
    return r, c, p


@njit("Tuple((i8[::1], i8[::1]))(i8[:], i8[:], i8[::1], i8)", cache=True, nogil=True)
def _strip_columns(rows, cols, cuts, reach):
    """Per strip ``[cuts[k], cuts[k + 1])``: the least and greatest column of the pixels
    (``rows`` ascending) within ``reach`` rows of it; (0, -1) where there are none."""
    n = len(cuts) - 1
    c0 = np.zeros(n, np.int64)
    c1 = np.full(n, -1, np.int64)
    for k in range(n):
        lo = np.searchsorted(rows, cuts[k] - reach)
        hi = np.searchsorted(rows, cuts[k + 1] + reach)
        if hi <= lo:
            continue
        a, b = cols[lo], cols[lo]
        for i in range(lo + 1, hi):
            a, b = min(a, cols[i]), max(b, cols[i])
        c0[k], c1[k] = a, b
    return c0, c1
