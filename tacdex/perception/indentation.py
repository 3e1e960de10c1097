"""Indentation map by photometric reconstruction: colour -> surface slope -> depth.

On a GelSight-family sensor the colour of a gel pixel under the coloured LEDs is a function
of the surface slope there (Lambertian shading, see :mod:`tacdex.sim.shading`). Like the
calibration of a real sensor, :func:`fit_gradient_model` learns the inverse map from frames
with a known indentation (balls pressed into the gel: :func:`calibration_frames` renders
them with the simulator): a quadratic polynomial in the three channels' changes relative to
the no-contact reference, fitted by least squares to the slopes (dh/du, dh/dv) of the known
depth. :class:`IndentationEstimator` then maps a frame's colours to slopes, fills the marker
dots (which hide the shading) from the surrounding slopes, and integrates the slope field
into depth by a Poisson solve with zero depth on the image border (the gel is at rest
there), or, when the contact runs off the image, with no slope across the border and the
median height zero: ``python benchmarks/bench_indentation.py`` measures the accuracy against
the simulator's depth on held-out presses of other shapes.

Units: slopes are dimensionless (mm of depth per mm along the gel); depth maps in mm.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import cv2
import numpy as np
from scipy.fft import dctn, dstn, idctn, idstn

from tacdex.errors import ConfigError, InputError
from tacdex.perception.io import reference_key, validate_mm_per_px, validate_pair
from tacdex.perception.markers import detect_markers_with_mask, fill_hidden, marker_pixels
from tacdex.sim.frame import TactileFrame

if TYPE_CHECKING:
    from tacdex.sim.config import ImageOptions, SensorConfig

#: number of polynomial terms of the colour features (1, 3 linear, 6 quadratic)
N_TERMS = 10
#: smoothing of the colour images before the ratio (px): the sensor noise
BLUR_PX = 1.0
#: smoothing (px) that fills the marker dots from the surrounding slopes
FILL_PX = 1.2
#: depth (mm) above which a calibration pixel counts as indented
_INDENTED_MM = 1e-3
#: slope under which the gel counts as flat, and the share of sloped border pixels beyond
#: which the indentation counts as running off the image (:func:`touches_border`)
FLAT_SLOPE = 0.05
BORDER_SHARE = 0.03


def _colour_change(rgb: np.ndarray, rgb_ref: np.ndarray) -> np.ndarray:
    """Per-channel relative change ``rgb / rgb_ref - 1`` (H x W x 3 float32), smoothed."""
    a = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), BLUR_PX)
    b = cv2.GaussianBlur(rgb_ref.astype(np.float32), (0, 0), BLUR_PX)
    return a / np.maximum(b, np.float32(8.0)) - np.float32(1.0)


def _terms(d: np.ndarray) -> np.ndarray:
    """The quadratic polynomial terms (..., ``N_TERMS``) of colour changes (..., 3)."""
    r, g, b = d[..., 0], d[..., 1], d[..., 2]
    one = np.ones_like(r)
    return np.stack([one, r, g, b, r * r, g * g, b * b, r * g, r * b, g * b], axis=-1)


@dataclass(frozen=True)
class GradientModel:
    """Map from a pixel's colour change to its surface slope.

    Attributes:
        coef: ``N_TERMS`` x 2 polynomial coefficients, (du, dv) slope columns.
        rms_slope_error: fit residual on the calibration pixels (dimensionless), for
            information.
    """

    coef: np.ndarray
    rms_slope_error: float = math.nan

    def __post_init__(self) -> None:
        c = np.asarray(self.coef, np.float64)
        if c.shape != (N_TERMS, 2) or not np.all(np.isfinite(c)):
            raise ConfigError("coef", c.shape, f"a finite ({N_TERMS}, 2) array")
        object.__setattr__(self, "coef", c)

    def slopes(self, rgb: np.ndarray, rgb_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface slopes (du, dv) (H x W float32 each) of a validated image pair, before
        the marker dots are filled."""
        g = _terms(_colour_change(rgb, rgb_ref)) @ self.coef.astype(np.float32)
        return np.ascontiguousarray(g[..., 0]), np.ascontiguousarray(g[..., 1])

    def save(self, path: str | Path) -> Path:
        """Write the model as an npz (plain arrays), via a temporary name."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, coef=self.coef, rms_slope_error=np.float64(self.rms_slope_error))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> GradientModel:
        """Read a model written by :meth:`save` (no pickle)."""
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                return cls(z["coef"], float(z["rms_slope_error"]))
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"cannot read a gradient model from {path}: {exc}") from None


class KnownSlopes(Protocol):
    """A press whose surface slopes are known on some pixels, not its depth (e.g. a ball
    found in a real image, :class:`tacdex.perception.ball_press.BallPress`)."""

    rgb: np.ndarray  #: the image (H x W x 3 uint8)
    rgb_ref: np.ndarray  #: its no-contact reference
    du: np.ndarray  #: slopes along u and v (H x W, dimensionless) where ``known``
    dv: np.ndarray
    known: np.ndarray  #: H x W bool: pixels of known slope (``inside`` and flat gel)
    inside: np.ndarray  #: H x W bool: the known pixels in the contact


def fit_gradient_model(
    frames: Iterable[TactileFrame | KnownSlopes], rng: np.random.Generator | None = None
) -> GradientModel:
    """Fit the colour-to-slope map to presses with known slopes.

    Each item is either a simulated frame with its true indentation (``depth_mm``: every
    indented pixel and its 4-pixel rim are used) or a :class:`KnownSlopes` press (the pixels
    ``inside`` its contact). Pixels covered by a marker are left out; a random 2 % of the
    flat gel (slope 0; for a :class:`KnownSlopes` press, of its flat ``known`` pixels) is
    added, drawn from ``rng`` (default: seed 0).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    xs, ys = [], []
    rim = np.ones((9, 9), np.uint8)
    for f in frames:
        rgb, ref = validate_pair(f.rgb, f.rgb_ref)
        known = getattr(f, "known", None)
        if known is not None:  # a ball press: slopes inside its circle, flat far outside
            du, dv = f.du, f.dv
            near = f.inside
            flat = known & ~near
        else:
            mm = validate_mm_per_px(f.mm_per_px)
            depth = np.asarray(f.depth_mm, np.float64)
            if depth.shape != rgb.shape[:2] or not np.all(np.isfinite(depth)):
                raise InputError(f"depth_mm must be a finite {rgb.shape[:2]} map")
            dv, du = np.gradient(depth)  # mm per px
            du, dv = du / mm, dv / mm  # dimensionless slopes
            near = cv2.dilate((depth > _INDENTED_MM).astype(np.uint8), rim) > 0
            flat = None
        clear = ~marker_pixels(rgb, ref)
        sample = rng.random(near.shape) < 0.02
        use = (near | (sample if flat is None else sample & flat)) & clear
        xs.append(_terms(_colour_change(rgb, ref))[use])
        ys.append(np.stack([du[use], dv[use]], axis=-1))
    if not xs or not any((np.abs(y) > 1e-6).any() for y in ys):
        raise InputError("calibration needs frames with an indentation (depth_mm > 0)")
    x, y = np.concatenate(xs).astype(np.float64), np.concatenate(ys)
    coef, *_ = np.linalg.lstsq(x, y, rcond=None)
    rms = float(np.sqrt(np.mean((x @ coef - y) ** 2)))
    return GradientModel(coef, rms)


#: the calibration presses: ball diameter (mm), press (mm), centre (x, y) in S (mm)
CALIBRATION_BALLS: tuple[tuple[float, float, tuple[float, float]], ...] = (
    (8.0, 0.4, (0.0, 0.0)),
    (12.0, 0.6, (4.0, -3.0)),
    (15.0, 0.8, (-5.0, 4.0)),
    (10.0, 0.5, (6.0, 5.0)),
    (20.0, 0.7, (-3.0, -5.0)),
    (4.0, 0.8, (5.0, 0.0)),
    (5.0, 1.0, (-6.0, -2.0)),
    (3.0, 0.7, (0.0, 6.0)),
    (6.0, 1.2, (0.0, -6.0)),
)


def calibration_frames(
    config: SensorConfig | None = None, options: ImageOptions | None = None, seed: int = 0
) -> list[TactileFrame]:
    """One simulated frame per :data:`CALIBRATION_BALLS` press on sensor ``config``
    (default GelSlim 3.0) with image ``options`` (default: noisy); a real sensor is
    calibrated the same way from presses of a ball of known size."""
    from tacdex.sim.config import ImageOptions, gelslim3
    from tacdex.sim.scripted import ScriptedPress
    from tacdex.sim.sensor_model import GelSlimModel

    config = config or gelslim3()
    options = options or ImageOptions.noisy()
    out = []
    for i, (dia, press, (x, y)) in enumerate(CALIBRATION_BALLS):
        sc = ScriptedPress(
            "sphere", (dia,), (0.0, 0.0, 0.0), offset_m=(x * 1e-3, y * 1e-3), press_m=press * 1e-3
        )
        model = GelSlimModel(config, options, seed=seed * 1000 + i)
        out.append(model.render(sc.shape, sc.poses()[-1], sc.friction))
    return out


#: one calibration ball's presses: contact centre (x, y) in S (mm) and press depth (mm)
BALL_SPOTS: tuple[tuple[tuple[float, float], float], ...] = (
    ((0.0, 0.0), 0.5),
    ((5.0, -4.0), 0.7),
    ((-6.0, 3.0), 0.9),
    ((4.0, 5.0), 0.6),
    ((-4.0, -5.0), 0.8),
)


def ball_press_frames(
    diameter_mm: float = 5.0,
    config: SensorConfig | None = None,
    options: ImageOptions | None = None,
    seed: int = 0,
    spots: tuple[tuple[tuple[float, float], float], ...] = BALL_SPOTS,
) -> list[TactileFrame]:
    """A real sensor's calibration session, simulated: one ball of ``diameter_mm`` pressed
    at each of ``spots`` into one sensor ``config`` (default GelSlim 3.0; so one reference
    image) with image ``options`` (default: noisy), the gel at rest between presses."""
    from tacdex.sim.config import ImageOptions, gelslim3
    from tacdex.sim.scripted import ScriptedPress
    from tacdex.sim.sensor_model import GelSlimModel

    model = GelSlimModel(config or gelslim3(), options or ImageOptions.noisy(), seed=seed)
    out = []
    for (x, y), press in spots:
        sc = ScriptedPress(
            "sphere", (diameter_mm,), offset_m=(x * 1e-3, y * 1e-3), press_m=press * 1e-3
        )
        model.reset()
        out.append(model.render(sc.shape, sc.poses()[-1], sc.friction))
    return out


def integrate_slopes(du: np.ndarray, dv: np.ndarray, boundary: str = "zero") -> np.ndarray:
    """Height map (px, the slopes' px per px times px) whose gradient best fits the slopes
    ``(du, dv)`` sampled at the pixel centres.

    The slopes are averaged to the half-pixel points between neighbours, where the discrete
    Poisson equation (5-point Laplacian = backward-difference divergence of those slopes)
    pairs them with the heights; a sine (``boundary="zero"``: height 0 on the image border)
    or cosine transform (``"free"``: no slope across the border, the median height 0)
    solves it exactly.
    """
    du = np.asarray(du, np.float64)
    dv = np.asarray(dv, np.float64)
    if du.shape != dv.shape or du.ndim != 2 or min(du.shape) < 3:
        raise InputError(f"slope maps must be two equal 2-D arrays of >= 3 x 3, got {du.shape}")
    if boundary not in ("zero", "free"):
        raise ConfigError("boundary", boundary, "'zero' or 'free'")
    h, w = du.shape
    su = np.zeros((h, w))  # slope between columns j and j + 1
    sv = np.zeros((h, w))  # slope between rows i and i + 1
    su[:, :-1] = 0.5 * (du[:, 1:] + du[:, :-1])
    sv[:-1, :] = 0.5 * (dv[1:, :] + dv[:-1, :])
    div = np.zeros((h, w))
    div[:, 0] = su[:, 0]
    div[:, 1:] += su[:, 1:] - su[:, :-1]
    div[0, :] += sv[0, :]
    div[1:, :] += sv[1:, :] - sv[:-1, :]
    if boundary == "free":
        ky, kx = np.arange(h)[:, None], np.arange(w)[None, :]
        eig = 2.0 * np.cos(np.pi * kx / w) + 2.0 * np.cos(np.pi * ky / h) - 4.0
        eig[0, 0] = 1.0
        c = dctn(div, type=2, norm="ortho") / eig
        c[0, 0] = 0.0  # the free solve fixes heights up to a constant
        z = idctn(c, type=2, norm="ortho")
        return z - np.median(z)
    ky, kx = np.arange(1, h - 1)[:, None], np.arange(1, w - 1)[None, :]
    eig = 2.0 * np.cos(np.pi * kx / (w - 1)) + 2.0 * np.cos(np.pi * ky / (h - 1)) - 4.0
    z = np.zeros((h, w))
    z[1:-1, 1:-1] = idstn(dstn(div[1:-1, 1:-1], type=1) / eig, type=1)
    return z


def touches_border(du: np.ndarray, dv: np.ndarray, band_px: int = 3) -> bool:
    """Whether the indentation reaches the image border: over ``BORDER_SHARE`` of the
    pixels within ``band_px`` of it slope by more than ``FLAT_SLOPE``."""
    s = np.hypot(du, dv)
    b = band_px
    band = np.concatenate([s[:b].ravel(), s[-b:].ravel(), s[:, :b].ravel(), s[:, -b:].ravel()])
    return bool(np.mean(band > FLAT_SLOPE) > BORDER_SHARE)


class IndentationEstimator:
    """Indentation maps (mm) of frames of one sensor from a :class:`GradientModel`."""

    def __init__(self, model: GradientModel) -> None:
        self.model = model
        self._ref_key: tuple | None = None
        self._ref_markers = np.zeros((0, 0), bool)

    @classmethod
    def calibrated(cls, config: SensorConfig | None = None, seed: int = 0) -> IndentationEstimator:
        """An estimator fitted on :func:`calibration_frames` of the simulated ``config``."""
        return cls(fit_gradient_model(calibration_frames(config, seed=seed)))

    def estimate(self, rgb: np.ndarray, rgb_ref: np.ndarray, mm_per_px: float) -> np.ndarray:
        """Indentation (mm, >= 0) at every pixel (H x W float32)."""
        rgb, rgb_ref = validate_pair(rgb, rgb_ref)
        mm = validate_mm_per_px(mm_per_px)
        key = reference_key(rgb_ref)
        if key != self._ref_key:
            self._ref_markers = detect_markers_with_mask(rgb_ref).mask > 0
            self._ref_key = key
        hidden = (detect_markers_with_mask(rgb).mask > 0) | self._ref_markers
        du, dv = self.model.slopes(rgb, rgb_ref)
        for s in (du, dv):  # marker dots: the clear neighbours' mean slope
            fill_hidden(s, hidden, FILL_PX)
        # the gel is at rest on the border, unless the contact runs off the image
        boundary = "free" if touches_border(du, dv) else "zero"
        depth = integrate_slopes(du, dv, boundary) * mm
        return np.maximum(depth, 0.0).astype(np.float32)
