"""A ball of known size pressed into the gel, found in one image: the calibration press of
a GelSight-family sensor's photometric indentation map.

A real sensor cannot say how deep a press went, but a ball of known diameter fixes the
surface slope wherever it touches the gel: inside the contact circle the gel takes the
ball's shape, so the slope at distance rho from the circle's centre is
``rho / sqrt(R^2 - rho^2)`` (R the ball radius), whatever the press depth. So only the
circle must be found, from the image and its no-contact reference:

- the colour change (markers filled from their neighbours), smoothed, above the image noise
  gives the imprint, whose filled outline's centroid is the circle's centre (a ring is symmetric);
- the radial profile of the change about that centre peaks at the steepest slope, at the
  contact's edge or just inside it (the gel's skirt beyond it slopes less), so that radius
  bounds the pixels with a known slope from inside.

:func:`find_ball_press` returns a :class:`BallPress` with the slopes there and a ring of flat
gel far outside (slope 0); :func:`tacdex.perception.indentation.fit_gradient_model` fits the
colour-to-slope map to presses like these, as it does to simulated frames with a known
depth (:func:`calibrate_indentation` does both). The rim between the two, where the skirt's
slope is unknown, is left out.

Units: pixels (px) in the image, mm for the ball and the scale, slopes dimensionless.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from tacdex.errors import ConfigError, InputError
from tacdex.perception.indentation import IndentationEstimator, fit_gradient_model
from tacdex.perception.io import validate_mm_per_px, validate_pair
from tacdex.perception.markers import fill_hidden, marker_pixels

#: smoothing (px) of the colour images before their difference: the sensor noise
_BLUR_PX = 1.5
#: smoothing (px) that fills the marker dots from their neighbours
_FILL_PX = 2.0
#: the imprint's threshold: this many robust noise levels above the median change, and at
#: least this fraction of the change's 99.9th percentile
_NOISE_SIGMAS = 8.0
_PEAK_SHARE = 0.25
#: smoothing (px) of the change before the imprint's threshold
_IMPRINT_SMOOTH_PX = 2.5
#: pixels within this many px inside the steepest-change radius have a known slope
_EDGE_MARGIN_PX = 1.0
#: gel beyond this multiple of the imprint's equivalent radius is taken as flat
_FLAT_FACTOR = 1.5


@dataclass(frozen=True)
class BallPress:
    """A ball press found in one image, with the surface slopes it fixes.

    Attributes:
        rgb, rgb_ref: the image and its no-contact reference (H x W x 3 uint8).
        mm_per_px: image scale (mm per px).
        diameter_mm: the ball's diameter (mm).
        centre_px: the contact circle's centre (u, v) (px).
        radius_px: radius of the steepest colour change (px): at or just inside the
            contact circle's edge.
        imprint_radius_px: equivalent radius of the whole imprint, skirt included (px).
        du, dv: surface slopes (H x W float32, dimensionless; depth grows towards the
            centre) where ``known``, 0 elsewhere.
        known: H x W bool, pixels whose slope the ball fixes: inside the contact circle,
            and the flat gel beyond ``1.5 x imprint_radius_px``.
        inside: H x W bool, the pixels of ``known`` inside the contact circle.
    """

    rgb: np.ndarray
    rgb_ref: np.ndarray
    mm_per_px: float
    diameter_mm: float
    centre_px: tuple[float, float]
    radius_px: float
    imprint_radius_px: float
    du: np.ndarray
    dv: np.ndarray
    known: np.ndarray
    inside: np.ndarray

    def to_json(self) -> dict[str, object]:
        """The press's geometry as plain JSON types (no images)."""
        return {
            "centre_px": [round(float(c), 3) for c in self.centre_px],
            "radius_px": round(float(self.radius_px), 3),
            "radius_mm": round(float(self.radius_px * self.mm_per_px), 4),
            "imprint_radius_px": round(float(self.imprint_radius_px), 3),
            "pixels_inside": int(self.inside.sum()),
        }


def _change_magnitude(rgb: np.ndarray, rgb_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Colour change magnitude (H x W float32, grey levels) with the marker dots filled from
    their neighbours, and the mask of pixels clear of any marker (H x W bool)."""
    a = cv2.GaussianBlur(rgb.astype(np.float32), (0, 0), _BLUR_PX)
    b = cv2.GaussianBlur(rgb_ref.astype(np.float32), (0, 0), _BLUR_PX)
    d = a - b
    mag = np.sqrt(np.einsum("hwc,hwc->hw", d, d))
    hidden = marker_pixels(rgb, rgb_ref)
    return fill_hidden(mag, hidden, _FILL_PX), ~hidden


def find_ball_press(
    rgb: np.ndarray, rgb_ref: np.ndarray, mm_per_px: float, diameter_mm: float
) -> BallPress:
    """Find the press of a ball of ``diameter_mm`` in ``rgb`` (against ``rgb_ref``).

    Raises :class:`~tacdex.errors.InputError` when no imprint stands out of the noise, when
    it touches the image border (the circle would be cut), or when the contact circle comes
    out wider than the ball (a wrong diameter or scale).
    """
    rgb, rgb_ref = validate_pair(rgb, rgb_ref)
    mm = validate_mm_per_px(mm_per_px)
    if not (isinstance(diameter_mm, (int, float)) and math.isfinite(diameter_mm)):
        raise ConfigError("diameter_mm", diameter_mm, "a finite ball diameter > 0 (mm)")
    if diameter_mm <= 0:
        raise ConfigError("diameter_mm", diameter_mm, "a finite ball diameter > 0 (mm)")
    mag, clear = _change_magnitude(rgb, rgb_ref)
    # the imprint is found on a smoother copy: the change is smooth at the ring's scale, the
    # sensor noise is not
    smooth = cv2.GaussianBlur(mag, (0, 0), _IMPRINT_SMOOTH_PX)
    v = smooth[clear]
    med = float(np.median(v))
    noise = 1.4826 * float(np.median(np.abs(v - med)))
    peak = float(np.percentile(smooth, 99.9))
    thresh = max(med + _NOISE_SIGMAS * noise, _PEAK_SHARE * peak)
    binary = (smooth > thresh).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1 or peak <= med + _NOISE_SIGMAS * noise:
        raise InputError("no ball press found: the image does not differ from the reference")
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    x0, y0, w, h = (int(stats[k, i]) for i in range(4))
    H, W = mag.shape
    if x0 == 0 or y0 == 0 or x0 + w == W or y0 + h == H:
        raise InputError("the ball's imprint touches the image border: press it nearer the centre")
    region = (labels == k).astype(np.uint8)
    outline, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(region)
    cv2.drawContours(filled, outline, -1, 1, thickness=-1)
    m = cv2.moments(filled, binaryImage=True)
    cu, cv_ = m["m10"] / m["m00"], m["m01"] / m["m00"]
    r_imprint = math.sqrt(m["m00"] / math.pi)
    vv, uu = np.mgrid[0:H, 0:W]
    r = np.hypot(uu - cu, vv - cv_)
    ri = np.rint(r).astype(np.intp)
    profile = np.bincount(ri[clear], weights=mag[clear]) / np.maximum(np.bincount(ri[clear]), 1)
    lo, hi = max(1, int(0.3 * r_imprint)), int(1.1 * r_imprint) + 1
    r_edge = float(lo + int(np.argmax(profile[lo:hi])))
    R_px = 0.5 * diameter_mm / mm
    if r_edge >= R_px:
        raise InputError(
            f"the contact circle ({r_edge * mm:.2f} mm radius) is wider than a "
            f"{diameter_mm} mm ball: check the ball diameter and the scale (mm per px)"
        )
    inside = r < r_edge - _EDGE_MARGIN_PX
    flat = r > _FLAT_FACTOR * r_imprint
    du = np.zeros((H, W), np.float32)
    dv = np.zeros((H, W), np.float32)
    root = np.sqrt(R_px * R_px - r[inside] ** 2)  # px, as the offsets
    du[inside] = -(uu[inside] - cu) / root
    dv[inside] = -(vv[inside] - cv_) / root
    return BallPress(
        rgb,
        rgb_ref,
        mm,
        float(diameter_mm),
        (float(cu), float(cv_)),
        r_edge,
        r_imprint,
        du,
        dv,
        inside | flat,
        inside,
    )


def calibrate_indentation(
    images: Iterable[np.ndarray], rgb_ref: np.ndarray, mm_per_px: float, diameter_mm: float
) -> tuple[IndentationEstimator, list[BallPress]]:
    """An indentation estimator calibrated on a real sensor's images of a ball of
    ``diameter_mm`` pressed into its gel (one press per image, clear of the border), against
    the no-contact ``rgb_ref``; also returns the presses found."""
    presses = [find_ball_press(im, rgb_ref, mm_per_px, diameter_mm) for im in images]
    if not presses:
        raise InputError("calibration needs at least one image of a ball press")
    return IndentationEstimator(fit_gradient_model(presses)), presses
