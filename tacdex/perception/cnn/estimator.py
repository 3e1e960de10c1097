"""The CNN estimator: the learned contact and slip models behind the estimator interface.

:class:`CNNEstimator` implements :class:`tacdex.perception.estimator.Estimator` like the
OpenCV estimator: images in (RGB, no-contact reference, ``mm_per_px``, optionally tracked
markers), :class:`~tacdex.perception.estimator.Estimate` out. The contact model gives
presence, type, line (with 1-sigma uncertainties), centroid and area from one frame; the
contact region (:attr:`ContactEstimate.mask`) is drawn from that geometry (a rectangle
along the line, or a disc of the predicted area), not segmented. The slip model reads
the last three frames' grey differences and marker displacement field; markers are
tracked with :class:`tacdex.perception.markers.MarkerTracker` unless given. Call
:meth:`CNNEstimator.reset` between sequences.

:func:`load_estimator` picks a family by name (``opencv`` or ``cnn``), as the
``--estimator`` flag of ``tacdex estimate`` / ``eval`` / ``dataset process`` does.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import torch

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn.checkpoint import load_checkpoint
from tacdex.perception.cnn.losses import split_contact
from tacdex.perception.cnn.models import CONTACT_TYPES
from tacdex.perception.cnn.preprocess import (
    CONTACT_SIZE,
    canvas_to_m,
    contact_input,
    decode_line,
    grid_pitch,
    px_to_canvas,
    slip_frame_features,
    slip_input,
)
from tacdex.perception.cnn.refine import LineRefiner
from tacdex.perception.contact import ContactEstimate, EllipseEstimate, LineEstimate
from tacdex.perception.estimator import Estimate, Estimator
from tacdex.perception.io import validate_inputs, validate_mm_per_px, validate_pair
from tacdex.perception.markers import (
    MarkerTrack,
    MarkerTracker,
    detect_markers,
    detect_markers_with_mask,
)
from tacdex.perception.slip import SlipEstimate
from tacdex.sim.frame import SlipState

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: the shipped checkpoints (``benchmarks/train_shipped_cnn.sh`` produces them)
SHIPPED = {"contact": WEIGHTS_DIR / "contact.pt", "slip": WEIGHTS_DIR / "slip.pt"}
ESTIMATOR_NAMES: tuple[str, ...] = ("opencv", "cnn")
_MASK_SCALE = 2


def load_estimator(name: str) -> Estimator:
    """A fresh estimator of family ``name``: ``opencv`` or ``cnn`` (shipped weights)."""
    if name == "opencv":
        from tacdex.perception.estimator import OpenCVEstimator

        return OpenCVEstimator()
    if name == "cnn":
        return CNNEstimator()
    raise ConfigError("estimator", name, f"one of {list(ESTIMATOR_NAMES)}")


def _region_mask(
    shape: tuple[int, int],
    centre_px: tuple[float, float],
    axes_px: tuple[float, float],
    angle_rad: float,
    rectangle: bool,
) -> np.ndarray:
    """Contact region drawn on the reduced grid: a rotated rectangle or an ellipse."""
    h, w = shape[0] // _MASK_SCALE, shape[1] // _MASK_SCALE
    m = np.zeros((h, w), np.uint8)
    c = ((centre_px[0] + 0.5) / _MASK_SCALE - 0.5, (centre_px[1] + 0.5) / _MASK_SCALE - 0.5)
    ax = (max(axes_px[0] / _MASK_SCALE, 1.0), max(axes_px[1] / _MASK_SCALE, 1.0))
    if rectangle:
        box = cv2.boxPoints((c, ax, math.degrees(angle_rad)))
        cv2.fillPoly(m, [np.round(box).astype(np.int32)], 1)
    else:
        cv2.ellipse(m, (c, ax, math.degrees(angle_rad)), 1, -1)
    return m.astype(bool)


class CNNEstimator(Estimator):
    """Contact geometry and slip state from the learned models.

    Args:
        contact_path: contact-model checkpoint (default: the shipped weights).
        slip_path: slip-model checkpoint (default: the shipped weights).
        min_markers: fewer reference markers than this means a gel without markers.
        refine: sharpen the CNN line on the image (:mod:`tacdex.perception.cnn.refine`);
            False gives the network's own line.
    """

    name = "cnn"

    def __init__(
        self,
        contact_path: str | Path | None = None,
        slip_path: str | Path | None = None,
        min_markers: int = 9,
        refine: bool = True,
    ) -> None:
        self.contact_model, self.contact_meta = load_checkpoint(
            contact_path or SHIPPED["contact"], "contact"
        )
        self.slip_model, self.slip_meta = load_checkpoint(slip_path or SHIPPED["slip"], "slip")
        self.min_markers = min_markers
        self.refiner = LineRefiner() if refine else None
        self._marker_mask: np.ndarray | None = None
        self._tracker: MarkerTracker | None = None
        self._pitch: float | None = None
        self._ref_key: tuple | None = None
        self._hist: deque[np.ndarray] = deque(maxlen=3)

    def reset(self) -> None:
        """Forget marker motion and the slip clip."""
        if self._tracker is not None:
            self._tracker.reset()
        self._hist.clear()

    def _tracker_for(self, rgb_ref: np.ndarray) -> MarkerTracker | None:
        key = (rgb_ref.ctypes.data, rgb_ref.shape, rgb_ref[::17, ::13].tobytes())
        if key != self._ref_key:
            ref = detect_markers(rgb_ref)
            self._tracker = MarkerTracker(ref) if len(ref) >= self.min_markers else None
            self._pitch = grid_pitch(ref) if self._tracker is not None else None
            self._ref_key = key
            self._hist.clear()
        return self._tracker

    def _track(
        self, rgb: np.ndarray, rgb_ref: np.ndarray, markers_px: np.ndarray | None
    ) -> MarkerTrack | None:
        tracker = self._tracker_for(rgb_ref)
        if tracker is None:
            return None
        if markers_px is not None:
            pts = np.asarray(markers_px, np.float64)
            if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
                raise InputError(f"markers_px must be a finite (M, 2) array, got {pts.shape}")
            if len(pts) == len(tracker.ref_px):
                return MarkerTrack(
                    tracker.ref_px.astype(np.float32),
                    pts.astype(np.float32),
                    np.ones(len(pts), bool),
                )
            return tracker.track(pts)
        det = detect_markers_with_mask(rgb)
        self._marker_mask = det.mask
        return tracker.track(det.centroids_px)

    def contact_outputs(self, inputs: np.ndarray) -> torch.Tensor:
        """Raw contact-model outputs for a (B, 4, 96, 96) batch of preprocessed inputs."""
        with torch.inference_mode():
            return self.contact_model(torch.from_numpy(np.ascontiguousarray(inputs, np.float32)))

    def decode_contact(
        self, out: torch.Tensor, shape: tuple[int, int], mm_per_px: float
    ) -> ContactEstimate:
        """A :class:`ContactEstimate` from one row of contact-model outputs."""
        pres, typ, reg, lv = (t[0].numpy().astype(np.float64) for t in split_contact(out[None]))
        std = np.exp(0.5 * lv)
        H, W = shape
        k = float(px_to_canvas(1.0, shape, CONTACT_SIZE))  # canvas units per px
        present = float(pres) > 0.0
        order = np.argsort(-typ)
        ctype = CONTACT_TYPES[int(order[0])]
        if present and ctype == "none":
            ctype = CONTACT_TYPES[int(order[1])]
        if not present:
            return ContactEstimate(
                False,
                "none",
                None,
                0.0,
                0.0,
                None,
                None,
                np.zeros((H // _MASK_SCALE, W // _MASK_SCALE), bool),
                _MASK_SCALE,
                shape,
            )
        centroid = (reg[5] / k + (W - 1) / 2, reg[6] / k + (H - 1) / 2)
        area_px = max(math.exp(reg[7]) - 1e-4, 0.0) / (k * k)
        line = None
        if ctype == "line":
            a, off = decode_line(reg[0], reg[1], reg[2], reg[3])
            r = max(math.hypot(reg[0], reg[1]), 1e-6)
            s2, c2 = math.sin(2 * a), math.cos(2 * a)
            a_std = 0.5 * math.hypot(std[0] * c2, std[1] * s2) / r
            n = np.array([-math.sin(a), math.cos(a)])
            o_std = math.sqrt(float((n**2) @ (std[2:4] ** 2)))
            to_m = lambda v: float(canvas_to_m(v, shape, CONTACT_SIZE, mm_per_px))  # noqa: E731
            line = LineEstimate(a, to_m(off), to_m(max(reg[4], 0.0)), a_std, to_m(o_std))
            length_px = max(reg[4], 0.0) / k
            width_px = area_px / max(length_px, 1.0)
            axes, ang, rect = (length_px, width_px), a, True
        else:
            d = 2.0 * math.sqrt(area_px / math.pi)
            axes, ang, rect = (d, d), 0.0, False
        mask = _region_mask(shape, centroid, axes, ang, rect)
        return ContactEstimate(
            True,
            ctype,
            (float(centroid[0]), float(centroid[1])),
            float(area_px),
            float(area_px * mm_per_px**2),
            line,
            EllipseEstimate(centroid, axes, ang),
            mask,
            _MASK_SCALE,
            shape,
        )

    def _refined(
        self, contact: ContactEstimate, rgb: np.ndarray, rgb_ref: np.ndarray, mm_per_px: float
    ) -> ContactEstimate:
        if self.refiner is None or contact.line is None:
            return contact
        line = contact.line
        width_m = contact.area_mm2 * 1e-6 / max(line.length_m, 1e-4)
        contact.line = self.refiner.refine(
            rgb, rgb_ref, mm_per_px, line, width_m, self._marker_mask
        )
        return contact

    def _slip(
        self, contact: ContactEstimate, feats: np.ndarray, track: MarkerTrack | None
    ) -> SlipEstimate:
        self._hist.append(feats)
        disp = None if track is None else track.displacement_px
        if not contact.contact:
            self._hist.clear()
            return SlipEstimate(SlipState.NONE, 1.0, displacement_px=disp)
        x = torch.from_numpy(slip_input(list(self._hist))[None])
        with torch.inference_mode():
            p = torch.softmax(self.slip_model(x), dim=1)[0].numpy()
        p[SlipState.NONE] = 0.0  # the contact model decides whether there is contact
        state = SlipState(int(np.argmax(p)))
        conf = float(p[state] / max(p.sum(), 1e-9))
        n_in = int(contact.mask_at(track.markers_px[track.found]).sum()) if track is not None else 0
        return SlipEstimate(state, conf, n_contact_markers=n_in, displacement_px=disp)

    def estimate_images(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> Estimate:
        """See :meth:`Estimator.estimate_images`; ``markers_px`` (M x 2, u v) skips detection."""
        rgb, rgb_ref, mm_per_px = validate_inputs(rgb, rgb_ref, mm_per_px, t_s)
        t0 = time.perf_counter()
        self._marker_mask = None
        track = self._track(rgb, rgb_ref, markers_px)
        t1 = time.perf_counter()
        out = self.contact_outputs(contact_input(rgb, rgb_ref)[None])[0]
        contact = self._refined(
            self.decode_contact(out, rgb.shape[:2], mm_per_px), rgb, rgb_ref, mm_per_px
        )
        t2 = time.perf_counter()
        pts = None
        if track is not None:
            pts = np.where(track.found[:, None], track.markers_px, np.nan)
        feats = slip_frame_features(
            rgb, rgb_ref, pts, None if track is None else track.ref_px, pitch_px=self._pitch
        )
        slip = self._slip(contact, feats, track)
        t3 = time.perf_counter()
        lat = {"markers": (t1 - t0) * 1e3, "contact": (t2 - t1) * 1e3, "slip": (t3 - t2) * 1e3}
        return Estimate(contact, slip, track, lat, float(t_s))

    def estimate_contacts(
        self,
        rgbs: np.ndarray | list[np.ndarray],
        rgb_ref: np.ndarray,
        mm_per_px: float,
        batch: int = 256,
    ) -> list[ContactEstimate]:
        """Contact geometry of many frames of one sensor at once (batched, stateless)."""
        mm_per_px = validate_mm_per_px(mm_per_px)
        frames = list(rgbs)
        if not frames:
            return []
        inputs = np.stack([contact_input(f, rgb_ref) for f in frames])
        shape = validate_pair(frames[0], rgb_ref)[0].shape[:2]
        outs = [self.contact_outputs(inputs[i : i + batch]) for i in range(0, len(inputs), batch)]
        self._marker_mask = None
        return [
            self._refined(self.decode_contact(o, shape, mm_per_px), f, rgb_ref, mm_per_px)
            for o, f in zip(torch.cat(outs), frames, strict=True)
        ]
