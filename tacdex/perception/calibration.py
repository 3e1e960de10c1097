"""Sensor calibration from one no-contact frame: marker grid, rectifying homography, scale.

A real GelSlim camera sees the gel through a mirror at an angle with a wide-angle lens, so
the marker grid appears as a distorted trapezoid. :func:`calibrate` detects the markers,
assigns them to grid rows and columns by growing the grid from the marker nearest the
image centre with a locally updated lattice basis (which follows perspective), fits the
homography from image pixels to the metric grid (least squares), and derives ``mm_per_px``
of the rectified image from the marker pitch. :meth:`Calibration.rectify` warps frames.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from tacdex.errors import ConfigError, EstimationError, InputError
from tacdex.perception.io import validate_rgb
from tacdex.perception.markers import MarkerDetectorConfig, detect_markers


@dataclass
class Calibration:
    """Result of :func:`calibrate`.

    Attributes:
        homography: 3 x 3 map from raw image px to rectified image px (same size as raw).
        mm_per_px: scale of the rectified image (mm per px).
        image_size: (width, height) px of raw and rectified images.
        grid: (rows, cols) of the assigned marker grid.
        markers: number of markers assigned to the grid.
        rms_residual_px: RMS distance (raw px) between detected and fitted grid positions.
        pitch_mm: marker pitch used (mm).
    """

    homography: np.ndarray
    mm_per_px: float
    image_size: tuple[int, int]
    grid: tuple[int, int]
    markers: int
    rms_residual_px: float
    pitch_mm: float

    def to_json(self) -> dict[str, object]:
        """The ``tacdex calibrate --json`` fields."""
        return {
            "markers": int(self.markers),
            "grid": [int(self.grid[0]), int(self.grid[1])],
            "rms_residual_px": float(self.rms_residual_px),
            "mm_per_px": float(self.mm_per_px),
            "homography": [[float(x) for x in row] for row in self.homography],
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "pitch_mm": float(self.pitch_mm),
        }

    def save(self, path: str | Path) -> None:
        """Write the calibration JSON (temporary name, then rename)."""
        p = Path(path)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        tmp.replace(p)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration JSON written by :meth:`save` (``tacdex calibrate --out``)."""
        p = Path(path)
        try:
            d = json.loads(p.read_text())
            h = np.asarray(d["homography"], np.float64)
            cal = cls(
                homography=h,
                mm_per_px=float(d["mm_per_px"]),
                image_size=(int(d["image_size"][0]), int(d["image_size"][1])),
                grid=(int(d["grid"][0]), int(d["grid"][1])),
                markers=int(d["markers"]),
                rms_residual_px=float(d["rms_residual_px"]),
                pitch_mm=float(d.get("pitch_mm", float("nan"))),
            )
        except FileNotFoundError:
            raise InputError(f"calibration file not found: {p}") from None
        except KeyError as exc:
            raise InputError(
                f"cannot read calibration file {p}: no {exc} field (not written by "
                "tacdex calibrate --out?)"
            ) from None
        except (OSError, ValueError, TypeError, IndexError) as exc:
            raise InputError(f"cannot read calibration file {p}: {exc}") from None
        if h.shape != (3, 3) or not np.all(np.isfinite(h)):
            raise InputError(f"calibration file {p}: homography must be a finite 3 x 3 matrix")
        return cal

    def rectify(self, rgb: np.ndarray) -> np.ndarray:
        """Warp a raw image into the rectified frame (same size, ``mm_per_px`` scale)."""
        rgb = validate_rgb(rgb, "image")
        w, h = self.image_size
        if rgb.shape[:2] != (h, w):
            raise InputError(
                f"image is {rgb.shape[1]} x {rgb.shape[0]} px but the calibration is for "
                f"{w} x {h} px"
            )
        return cv2.warpPerspective(
            rgb, self.homography, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def rectify_points(self, points_px: np.ndarray) -> np.ndarray:
        """Map raw (u, v) points (N x 2) into the rectified image."""
        pts = np.asarray(points_px, np.float64).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(pts, self.homography).reshape(-1, 2)


def image_scale(mm_per_px: float | None, calibration: Calibration | None) -> float:
    """A sensor image's scale (mm per px): the one given, else the calibration's, else
    GelSlim 3.0's."""
    if mm_per_px is not None:
        return float(mm_per_px)
    if calibration is not None:
        return float(calibration.mm_per_px)
    from tacdex.sim.config import gelslim3

    return gelslim3().mm_per_px


def assign_grid(points_px: np.ndarray, gate: float = 0.35) -> dict[int, tuple[int, int]]:
    """Assign detected marker centres to integer grid (row, col) cells.

    The grid grows breadth-first from the point nearest the centroid; each step predicts a
    neighbour from the local lattice basis (updated at every accepted marker, so the grid
    may bend under perspective and lens distortion) and accepts the nearest detection
    within ``gate`` x the local spacing. Returns {point index: (row, col)}, rows and cols
    starting at 0.
    """
    pts = np.asarray(points_px, np.float64)
    if len(pts) < 9:
        raise EstimationError(f"need at least 9 markers to assign a grid, found {len(pts)}")
    tree = cKDTree(pts)
    seed = int(np.argmin(np.linalg.norm(pts - pts.mean(axis=0), axis=1)))
    _, nb = tree.query(pts[seed], k=min(9, len(pts)))
    vecs = pts[nb[1:]] - pts[seed]
    e1 = vecs[np.argmax(np.abs(vecs[:, 0]) - np.abs(vecs[:, 1]))]
    e1 = e1 if e1[0] > 0 else -e1
    e2 = vecs[np.argmax(np.abs(vecs[:, 1]) - np.abs(vecs[:, 0]))]
    e2 = e2 if e2[1] > 0 else -e2
    cell: dict[int, tuple[int, int]] = {seed: (0, 0)}
    taken: dict[tuple[int, int], int] = {(0, 0): seed}
    basis: dict[int, tuple[np.ndarray, np.ndarray]] = {seed: (e1, e2)}
    queue = deque([seed])
    while queue:
        i = queue.popleft()
        r, c = cell[i]
        b1, b2 = basis[i]
        for dr, dc in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            key = (r + dr, c + dc)
            if key in taken:
                continue
            step = dc * b1 + dr * b2
            d, j = tree.query(pts[i] + step, k=1)
            if d > gate * np.linalg.norm(step) or j in cell:
                continue
            j = int(j)
            v = pts[j] - pts[i]
            nb1, nb2 = (v * dc, b2) if dc else (b1, v * dr)
            cell[j] = key
            taken[key] = j
            basis[j] = (0.5 * (b1 + nb1), 0.5 * (b2 + nb2))
            queue.append(j)
    rows = np.array([rc[0] for rc in cell.values()])
    cols = np.array([rc[1] for rc in cell.values()])
    r0, c0 = int(rows.min()), int(cols.min())
    return {i: (rc[0] - r0, rc[1] - c0) for i, rc in cell.items()}


def calibrate(
    rgb_ref: np.ndarray,
    pitch_mm: float,
    detector: MarkerDetectorConfig | None = None,
) -> Calibration:
    """Calibrate a sensor from one no-contact frame with a marker grid of ``pitch_mm``.

    The rectified image keeps the raw size; its scale ``mm_per_px`` is the pitch over the
    marker spacing at the image centre, and the grid centre maps to the image centre.
    """
    rgb = validate_rgb(rgb_ref, "reference image")
    if not (isinstance(pitch_mm, int | float) and math.isfinite(pitch_mm) and pitch_mm > 0):
        raise ConfigError("pitch_mm", pitch_mm, "a finite number > 0 (mm)")
    pts = detect_markers(rgb, detector).astype(np.float64)
    if len(pts) < 9:
        raise EstimationError(
            f"found only {len(pts)} markers in the reference image; calibration needs a "
            "visible marker grid (at least 9 markers)"
        )
    cells = assign_grid(pts)
    idx = np.fromiter(cells.keys(), np.int64)
    rc = np.array([cells[i] for i in idx], np.float64)
    img = pts[idx]
    grid_mm = rc[:, ::-1] * pitch_mm  # (x = col, y = row) in mm
    if len(idx) < 9:
        raise EstimationError(f"only {len(idx)} markers could be assigned to a grid")
    h_img_to_mm, _ = cv2.findHomography(img, grid_mm, 0)
    if h_img_to_mm is None:
        raise EstimationError("homography fit failed (degenerate marker layout)")
    h_mm_to_img = np.linalg.inv(h_img_to_mm)
    fitted = cv2.perspectiveTransform(grid_mm.reshape(-1, 1, 2), h_mm_to_img).reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((fitted - img) ** 2, axis=1))))
    height, width = rgb.shape[:2]
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    # local scale of the fitted map at the image centre: sqrt |det J| (mm per raw px)
    probe = (centre + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])).reshape(-1, 1, 2)
    q = cv2.perspectiveTransform(probe, h_img_to_mm).reshape(-1, 2)
    jac = np.stack([q[1] - q[0], q[2] - q[0]], axis=1)
    mm_per_px = float(math.sqrt(abs(np.linalg.det(jac))))
    g_centre = (rc.min(axis=0) + rc.max(axis=0))[::-1] / 2 * pitch_mm
    s = 1.0 / mm_per_px
    to_px = np.array(
        [[s, 0, centre[0] - s * g_centre[0]], [0, s, centre[1] - s * g_centre[1]], [0, 0, 1]]
    )
    hom = to_px @ h_img_to_mm
    hom = hom / hom[2, 2]
    n_rows, n_cols = int(rc[:, 0].max()) + 1, int(rc[:, 1].max()) + 1
    return Calibration(hom, mm_per_px, (width, height), (n_rows, n_cols), len(idx), rms, pitch_mm)
