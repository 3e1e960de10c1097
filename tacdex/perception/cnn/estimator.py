"""The CNN estimator: the learned contact and slip models behind the estimator interface.

:class:`CNNEstimator` implements :class:`tacdex.perception.estimator.Estimator` like the
OpenCV estimator: images in (RGB, no-contact reference, ``mm_per_px``, optionally tracked
markers), :class:`~tacdex.perception.estimator.Estimate` out. The contact model gives
presence, type, line (with 1-sigma uncertainties), centroid and area from one frame; the
contact region (:attr:`ContactEstimate.mask`) is drawn from that geometry (a rectangle
along the line, or a disc of the predicted area), not segmented; a line is sharpened on
the image by :mod:`tacdex.perception.cnn.refine` and reported only when the image confirms
it (``verify_lines``: else the contact stays a line contact without a ``line``). The slip
model reads the grey differences of the last ``CLIP`` frames; no marker detection runs for
it, unless it was trained with the markers' flow (``tacdex train slip --marker-flow``): the
estimator then tracks the markers on the half-resolution frames itself
(:mod:`tacdex.perception.cnn.flow`). Markers passed in as ``markers_px`` are matched to the
reference grid and returned. Call :meth:`CNNEstimator.reset` between sequences.

Speed: both images are reduced once per frame (:func:`~tacdex.perception.cnn.preprocess.halve`
feeds the refinement and the model canvas), the reference once per sensor, and the models
run under ONNX Runtime (or as frozen TorchScript traces without it; convolution and batch
norm folded, see :mod:`tacdex.perception.cnn.runtime`). Batches of frames
(:meth:`CNNEstimator.estimate_contacts`, :meth:`CNNEstimator.estimate_sequence`, the
``dataset process`` path) run the models over the whole batch at once.

:func:`~tacdex.perception.load_estimator` picks a family by
name (``opencv`` or ``cnn``), as the ``--estimator`` flag of ``tacdex estimate`` / ``eval`` /
``dataset process`` does; it imports this module only for ``cnn``. torch is imported only
to build a model: on ONNX Runtime a checkpoint run before starts from its cached graph
(:func:`~tacdex.perception.cnn.runtime.load_model`), with numpy arrays in and out.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn.flow import MarkerFlow
from tacdex.perception.cnn.layout import check_input_shape, shape_logit, split_contact
from tacdex.perception.cnn.preprocess import (
    CLIP,
    CONTACT_SIZE,
    Preprocessor,
    canvas_to_m,
    decode_line,
    halve,
    px_to_canvas,
    slip_input,
)
from tacdex.perception.cnn.refine import LineRefiner
from tacdex.perception.cnn.runtime import LoadedModel, load_model
from tacdex.perception.cnn.slip_temporal import TemporalSlip
from tacdex.perception.contact import (
    CONTACT_TYPES,
    ContactEstimate,
    EllipseEstimate,
    LineEstimate,
)
from tacdex.perception.estimator import Estimate, Estimator
from tacdex.perception.io import reference_key, validate_inputs, validate_mm_per_px, validate_pair
from tacdex.perception.markers import MarkerTrack, MarkerTracker, detect_markers
from tacdex.perception.slip import SlipEstimate
from tacdex.sim.frame import SlipState

if TYPE_CHECKING:  # the models run as numpy arrays in and out; torch only builds them
    import torch

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: the shipped checkpoints (``benchmarks/train_shipped_cnn.sh`` produces them)
SHIPPED = {"contact": WEIGHTS_DIR / "contact.pt", "slip": WEIGHTS_DIR / "slip.pt"}
#: the shipped temporal slip head (``python -m tacdex.perception.cnn.slip_temporal_fit``)
TEMPORAL_PATH = WEIGHTS_DIR / "slip_temporal.npz"
_MASK_SCALE = 2
#: default per-frame switch probability of the slip-state filter (1: no filtering; see
#: CNNEstimator)
SLIP_SWITCH = 1.0
#: weights of the slip model's class probabilities (none, stick, partial, gross): a prior
#: shift from the training set's label mix (fast slides: short partial phases) to slower
#: slides with long partial phases, chosen on held-out development seed 555 of the eval
#: scenarios (not on the seeds the tests and reports use)
SLIP_CLASS_WEIGHTS = (1.0, 1.0, 2.0, 0.5)
#: offsets added to the contact model's type logits (none, point, line, patch) before the
#: arg-max: +1 on line, chosen on development seeds 2000-2001 of the eval scenarios (20
#: episodes, each as rendered and under ``--hard``) as the offset in {0, 0.5, ..., 3} with
#: the best contact-type accuracy over both: under ``--hard`` 0.786 -> 0.827 (line contacts
#: called patches, 12 % -> 1 %), as rendered 0.841 -> 0.839
CONTACT_TYPE_BIAS = (0.0, 0.0, 1.0, 0.0)
#: the same on noisy images (at and beyond the second of :data:`PRESENCE_NOISE`, linear
#: from :data:`CONTACT_TYPE_BIAS` at the first): +1.5 on line. Under ``--hard`` the
#: model's line logit falls behind its patch logit on blurred, noisy edges (29 of 900
#: line frames called patches on development seeds 2003-2005, all within 0.5 of the
#: line), while true faces and spheres called patches sit lower (99th percentile -0.52).
#: Chosen on seeds 2000-2005 (12 episodes each, under ``--hard``; the clean images keep
#: +1) from {1, 1.1, 1.2, 1.25, 1.3, 1.4, 1.5, 1.75, 2, 2.5} by the contact-type accuracy,
#: flat at 0.780-0.781 over 1.2-1.5 (0.773 at 1): line frames typed line 0.947 -> 0.961,
#: faces and spheres typed line 0.034 -> 0.038; +1.25 was chosen. With the shape row
#: (twenty-third session) and the refinement's wider band (twenty-fourth) the type accuracy
#: stayed flat up to +1.5 (0.9286 -> 0.9282, mean of the six seeds) while the line
#: detection rate rose (0.9325 -> 0.9380): +1.5, the largest bias within 0.001 of the best
#: type accuracy among {1.25, 1.5, 1.75, 2, 2.5, 3}
CONTACT_TYPE_BIAS_NOISY = (0.0, 0.0, 1.5, 0.0)
#: the contact model's presence logit above which a frame shows contact, at the image
#: noise levels :data:`PRESENCE_NOISE` (linear between them, held beyond): on clean
#: images a faint first touch is more likely than a phantom, on noisy ones the reverse.
#: Chosen on development seeds 2000-2005 of the eval scenarios (12 episodes each, as
#: rendered and under ``--hard``) from {-1, -0.6, -0.3, 0} and {0, 0.5, 1, 1.5}: as
#: rendered -0.6 is the lowest with no clear frame called contact (slip accuracy 0.857 ->
#: 0.870 against a threshold of 0); under ``--hard`` 1.0 calls 0.05 of the clear frames
#: contact against 0.22 (slip accuracy 0.834 -> 0.817) and still flags 0.965 of the
#: gross-slip events early (1.5: 0.92)
PRESENCE_LOGITS = (-0.6, 1.0)
#: the frame noise levels (:meth:`~tacdex.perception.cnn.preprocess.Preprocessor.noise`)
#: of the two :data:`PRESENCE_LOGITS`: near the top of the simulator's images (median
#: 0.0045, 99th percentile 0.0083 on seeds 2000-2005) and among the ``--hard`` ones (0.018-
#: 0.042, median 0.031)
PRESENCE_NOISE = (0.008, 0.024)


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
        min_markers: fewer reference markers than this means a gel without markers
            (only used for ``markers_px`` given to :meth:`estimate_images`).
        refine: sharpen the CNN line on the image (:mod:`tacdex.perception.cnn.refine`);
            False gives the network's own line.
        verify_lines: with ``refine``, report a line only when the image confirms it
            (the refinement finds the line's signal in its band and refits it within
            ``max_turn_deg``, or, for a line the network is unsure of, a second refit on a
            strip of its own agrees with the first: :class:`~tacdex.perception.cnn.refine
            .RefineConfig`); otherwise the contact stays a ``"line"`` contact with
            ``line`` None. The unconfirmed lines are the network's guesses on faint or
            corrupted contacts (median angle errors of 3.5-11.4 deg on development seeds
            2000-2003 of the eval scenarios, against 0.06-0.48 deg for the confirmed ones:
            ``benchmarks/bench_cnn.py``'s ``cnn_unconfirmed_lines``). False keeps the
            network's line there.
        slip_switch: per-frame probability of a change of slip state in the temporal
            filter over the slip model's outputs (a forward pass of a hidden Markov model
            whose transitions keep the state with probability ``1 - slip_switch``); 1
            leaves the per-frame outputs as they are (the default).
        slip_class_weights: weights of the slip model's class probabilities (none,
            stick, partial, gross), see :data:`SLIP_CLASS_WEIGHTS`.
        type_bias: offsets of the contact-type logits (none, point, line, patch): four
            numbers for every noise level, or a pair of four (clean, noisy) at the two
            :data:`PRESENCE_NOISE` levels (linear between them, held beyond), see
            :data:`CONTACT_TYPE_BIAS` and :data:`CONTACT_TYPE_BIAS_NOISY`.
        presence_logits: the contact model's presence logits above which a frame shows
            contact on clean and on noisy images, see :data:`PRESENCE_LOGITS` (equal
            values: one threshold at every noise level).
        temporal: the slip state from the temporal head over the slip model's outputs
            (:mod:`~tacdex.perception.cnn.slip_temporal`): True uses the shipped one when
            its file is there, a path loads that one, False reports the arg-max of the
            slip model's (filtered) probabilities per frame.
        backend: the models' inference runtime (:mod:`~tacdex.perception.cnn.runtime`):
            ``auto`` (ONNX Runtime when installed, else TorchScript), ``onnxruntime`` or
            ``torchscript``; the chosen one is :attr:`backend` (``contact+slip`` runtimes
            if ``auto`` had to fall back for one model only).
    """

    name = "cnn"

    def __init__(
        self,
        contact_path: str | Path | None = None,
        slip_path: str | Path | None = None,
        min_markers: int = 9,
        refine: bool = True,
        verify_lines: bool = True,
        slip_switch: float = SLIP_SWITCH,
        slip_class_weights: tuple[float, float, float, float] = SLIP_CLASS_WEIGHTS,
        type_bias: Sequence[float] | Sequence[Sequence[float]] = (
            CONTACT_TYPE_BIAS,
            CONTACT_TYPE_BIAS_NOISY,
        ),
        presence_logits: tuple[float, float] = PRESENCE_LOGITS,
        temporal: bool | str | Path = True,
        backend: str = "auto",
    ) -> None:
        b = np.asarray(type_bias, np.float64)
        nt = len(CONTACT_TYPES)
        if b.shape == (nt,):
            b = np.stack([b, b])
        if b.shape != (2, nt) or not np.all(np.isfinite(b)):
            raise ConfigError(
                "type_bias", type_bias, f"{nt} finite numbers, or a pair of {nt} (clean, noisy)"
            )
        self._type_bias = b
        t = np.asarray(presence_logits, np.float64)
        if t.shape != (2,) or not np.all(np.isfinite(t)):
            raise ConfigError("presence_logits", presence_logits, "2 finite numbers")
        self.presence_logits = (float(t[0]), float(t[1]))
        w = np.asarray(slip_class_weights, np.float64)
        if w.shape != (4,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ConfigError("slip_class_weights", slip_class_weights, "4 positive numbers")
        self._class_weights = w
        if not (isinstance(slip_switch, float | int) and 0.0 < slip_switch <= 1.0):
            raise ConfigError("slip_switch", slip_switch, "a probability in (0, 1]")
        self.slip_switch = float(slip_switch)
        self._belief: np.ndarray | None = None
        self._contact: LoadedModel = load_model(
            contact_path or SHIPPED["contact"], "contact", backend
        )
        self._slip: LoadedModel = load_model(slip_path or SHIPPED["slip"], "slip", backend)
        self.contact_meta = self._contact.info.meta
        self.slip_meta = self._slip.info.meta
        # ``auto`` falls back per model; name both when they ended up on different runtimes
        contact_rt, slip_rt = self._contact.backend, self._slip.backend
        self.backend = contact_rt if contact_rt == slip_rt else f"{contact_rt}+{slip_rt}"
        self.min_markers = min_markers
        self.refiner = LineRefiner() if refine else None
        self.verify_lines = bool(verify_lines)
        self.pre = Preprocessor(CONTACT_SIZE)
        # the slip model's marker-flow channels, tracked on the half-resolution frames
        self._flow = MarkerFlow(CONTACT_SIZE, min_markers) if self._slip.info.flow else None
        self._tracker: MarkerTracker | None = None
        self._ref_key: tuple | None = None
        self._ref_half: np.ndarray | None = None
        self._half_key: tuple | None = None
        self._hist: deque[np.ndarray] = deque(maxlen=CLIP)
        self._temporal: TemporalSlip | None = None
        if temporal is not False:
            from tacdex.perception.slip_sequence import SlipGRU

            path = TEMPORAL_PATH if temporal is True else Path(temporal)
            if temporal is not True or path.is_file():
                self._temporal = TemporalSlip(SlipGRU.load(path))

    def reset(self) -> None:
        """Forget the slip clip, the slip filter's belief (and marker motion)."""
        if self._tracker is not None:
            self._tracker.reset()
        if self._flow is not None:
            self._flow.reset()
        self._hist.clear()
        self._belief = None
        if self._temporal is not None:
            self._temporal.reset()

    def _filter(self, p: np.ndarray, belief: np.ndarray | None) -> np.ndarray:
        """One forward step of the slip-state filter: belief from model output ``p``."""
        if belief is None or self.slip_switch >= 1.0:
            return p
        e = self.slip_switch
        prior = (1.0 - e) * belief + e / len(belief)
        b = p * prior
        return b / max(float(b.sum()), 1e-12)

    def _reference(self, rgb_ref: np.ndarray) -> np.ndarray:
        """Prepare a (validated) reference once; returns it at half resolution."""
        key = reference_key(rgb_ref)
        self.pre.set_reference(rgb_ref)
        if key != self._half_key or self._ref_half is None:
            self._ref_half = halve(rgb_ref) if min(rgb_ref.shape[:2]) >= 64 else rgb_ref
            self._half_key = key
            self._hist.clear()
            if self._flow is not None:
                self._flow.set_reference(self._ref_half, self.pre.canvas_points)
        return self._ref_half

    def _half(self, rgb: np.ndarray) -> np.ndarray:
        return halve(rgb) if min(rgb.shape[:2]) >= 64 else rgb

    def _track(self, rgb_ref: np.ndarray, markers_px: np.ndarray | None) -> MarkerTrack | None:
        """Markers given by the caller, matched to the reference grid (no detection)."""
        if markers_px is None:
            return None
        pts = np.asarray(markers_px, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise InputError(f"markers_px must be a finite (M, 2) array, got {pts.shape}")
        key = reference_key(rgb_ref)
        if key != self._ref_key:
            ref = detect_markers(rgb_ref)
            self._tracker = MarkerTracker(ref) if len(ref) >= self.min_markers else None
            self._ref_key = key
        tracker = self._tracker
        if tracker is None:
            return None
        if len(pts) == len(tracker.ref_px):
            return MarkerTrack(
                tracker.ref_px.astype(np.float32), pts.astype(np.float32), np.ones(len(pts), bool)
            )
        return tracker.track(pts)

    @property
    def contact_model(self) -> torch.nn.Module:
        """The contact model as a torch module (built, and torch imported, on first use)."""
        return self._contact.module()

    @property
    def slip_model(self) -> torch.nn.Module:
        """The slip model as a torch module (built, and torch imported, on first use)."""
        return self._slip.module()

    def contact_inputs(self, rgb: np.ndarray, rgb_ref: np.ndarray) -> np.ndarray:
        """The contact model's input (4, S, S) float32 for one frame, as :meth:`estimate`
        prepares it (the frame halved, the reference reduced once)."""
        rgb, rgb_ref = validate_pair(rgb, rgb_ref)
        self._reference(rgb_ref)
        return self.pre.inputs(self._half(rgb))[0]

    def contact_outputs(self, inputs: np.ndarray) -> np.ndarray:
        """Raw contact-model outputs (B, ``CONTACT_OUTPUTS``, one more with the shape row)
        float32 for a (B, 4, S, S) batch of preprocessed inputs."""
        x = np.ascontiguousarray(inputs, np.float32)
        info = self._contact.info
        check_input_shape(x.shape, info.channels, info.size, "ContactCNN")
        return self._contact.run(x)

    def slip_probabilities(self, inputs: np.ndarray) -> np.ndarray:
        """Slip-state probabilities (B, 4) for a (B, C, S, S) batch of slip inputs.

        The model's softmax reweighted by ``slip_class_weights`` and renormalised.
        """
        logits = self._slip.run(np.ascontiguousarray(inputs, np.float32)).astype(np.float64)
        e = np.exp(logits - logits.max(axis=1, keepdims=True))  # softmax
        p = e * self._class_weights
        return p / np.maximum(p.sum(axis=1, keepdims=True), 1e-12)

    @staticmethod
    def noisy(noise: float) -> float:
        """How noisy a frame of this noise level is, from 0 (clean, at and below the first
        of :data:`PRESENCE_NOISE`) to 1 (at and beyond the second), linear in between: the
        weight of the noisy-image settings (type bias, line refinement)."""
        return float(np.interp(noise, PRESENCE_NOISE, (0.0, 1.0)))

    def type_bias(self, noise: float) -> np.ndarray:
        """The offsets of the contact-type logits (none, point, line, patch) for a frame of
        this noise level (see ``type_bias`` of the constructor)."""
        w = self.noisy(noise)
        return (1.0 - w) * self._type_bias[0] + w * self._type_bias[1]

    def presence_threshold(self, noise: float) -> float:
        """The presence logit above which a frame of this noise level
        (:meth:`~tacdex.perception.cnn.preprocess.Preprocessor.noise`) shows contact."""
        return float(np.interp(noise, PRESENCE_NOISE, self.presence_logits))

    def decode_contact(
        self, out: np.ndarray, shape: tuple[int, int], mm_per_px: float, noise: float = 0.0
    ) -> ContactEstimate:
        """A :class:`ContactEstimate` from one row of contact-model outputs of a frame of
        ``noise`` level (:meth:`presence_threshold`; 0: a clean image)."""
        row = np.asarray(out, np.float64)[None]
        pres, typ, reg, lv = (t[0] for t in split_contact(row))
        std = np.exp(0.5 * lv)
        H, W = shape
        k = float(px_to_canvas(1.0, shape, CONTACT_SIZE))  # canvas units per px
        present = float(pres) > self.presence_threshold(noise)
        order = np.argsort(-(typ + self.type_bias(noise)))
        ctype = CONTACT_TYPES[int(order[0])]
        if present and ctype == "none":
            ctype = CONTACT_TYPES[int(order[1])]
        rounded = shape_logit(row)  # point versus patch, for a model with the output
        if rounded is not None and ctype in ("point", "patch"):
            ctype = "point" if float(rounded[0]) > 0.0 else "patch"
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
        self,
        contact: ContactEstimate,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        half: np.ndarray,
        ref_half: np.ndarray,
        noise: float = 0.0,
    ) -> ContactEstimate:
        if self.refiner is None or contact.line is None:
            return contact
        line = contact.line
        width_m = contact.area_mm2 * 1e-6 / max(line.length_m, 1e-4)
        refined = self.refiner.refine(
            rgb,
            rgb_ref,
            mm_per_px,
            line,
            width_m,
            half,
            ref_half,
            contact.centroid_px,
            self.noisy(noise),
        )
        if refined is not None or self.verify_lines:
            contact.line = refined
        return contact

    def _slip_state(
        self,
        contact: ContactEstimate,
        p: np.ndarray,
        track: MarkerTrack | None,
        state_id: int | None = None,
    ) -> SlipEstimate:
        disp = None if track is None else track.displacement_px
        if not contact.contact:
            return SlipEstimate(SlipState.NONE, 1.0, displacement_px=disp)
        p = p.copy()
        p[SlipState.NONE] = 0.0  # the contact model decides whether there is contact
        state = SlipState(int(np.argmax(p)) if state_id is None else state_id)
        conf = float(p[state] / max(p.sum(), 1e-9))
        n_in = int(contact.mask_at(track.markers_px[track.found]).sum()) if track is not None else 0
        q = p[1:] / max(float(p[1:].sum()), 1e-12)
        return SlipEstimate(
            state,
            conf,
            n_contact_markers=n_in,
            displacement_px=disp,
            probabilities=(float(q[0]), float(q[1]), float(q[2])),
        )

    def estimate_images(
        self,
        rgb: np.ndarray,
        rgb_ref: np.ndarray,
        mm_per_px: float,
        markers_px: np.ndarray | None = None,
        t_s: float = 0.0,
    ) -> Estimate:
        """See :meth:`Estimator.estimate_images`; ``markers_px`` (M x 2, u v) are passed through."""
        rgb, rgb_ref, mm_per_px = validate_inputs(rgb, rgb_ref, mm_per_px, t_s)
        t0 = time.perf_counter()
        track = self._track(rgb_ref, markers_px)
        ref_half = self._reference(rgb_ref)
        half = self._half(rgb)
        x, feats = self.pre.inputs(half)
        if self._flow is not None:
            feats = np.concatenate([feats, self._flow.features(half)])
        t1 = time.perf_counter()
        out = self.contact_outputs(x[None])[0]
        noise = self.pre.noise(feats)
        contact = self._refined(
            self.decode_contact(out, rgb.shape[:2], mm_per_px, noise),
            rgb,
            rgb_ref,
            mm_per_px,
            half,
            ref_half,
            noise,
        )
        t2 = time.perf_counter()
        state = None
        if contact.contact:
            self._hist.append(feats)
            p = self.slip_probabilities(slip_input(list(self._hist))[None])[0]
            p = self._belief = self._filter(p, self._belief)
            if self._temporal is not None:
                state, p = self._temporal.step(contact, p)
        else:
            self._hist.clear()
            self._belief = None
            if self._temporal is not None:
                self._temporal.reset()
            p = np.zeros(4)
        slip = self._slip_state(contact, p, track, state)
        t3 = time.perf_counter()
        lat = {"markers": (t1 - t0) * 1e3, "contact": (t2 - t1) * 1e3, "slip": (t3 - t2) * 1e3}
        return Estimate(contact, slip, track, lat, float(t_s))

    def _batch_inputs(
        self, rgbs: np.ndarray | list[np.ndarray], rgb_ref: np.ndarray, flow: bool
    ) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """Frames, their halves, the reference's, contact inputs and per-frame slip
        features (with the marker flow when ``flow``: tracked from the reference on)."""
        frames = [validate_pair(f, rgb_ref)[0] for f in rgbs]
        ref_half = self._reference(validate_pair(rgb_ref, rgb_ref)[1])
        halves = [self._half(f) for f in frames]
        S = self.pre.size
        tracker = self._flow.fork() if flow and self._flow is not None else None
        xs = np.empty((len(frames), 4, S, S), np.float32)
        feats = np.empty((len(frames), 2 if tracker is None else 5, S, S), np.float32)
        for i, h in enumerate(halves):
            xs[i], feats[i, :2] = self.pre.inputs(h)
            if tracker is not None:
                feats[i, 2:] = tracker.features(h)
        return frames, halves, ref_half, xs, feats

    def _contacts(
        self,
        rgbs: np.ndarray | list[np.ndarray],
        rgb_ref: np.ndarray,
        mm_per_px: float,
        batch: int,
        flow: bool = False,
    ) -> tuple[list[ContactEstimate], np.ndarray]:
        frames, halves, ref_half, xs, feats = self._batch_inputs(rgbs, rgb_ref, flow)
        ref = validate_pair(rgb_ref, rgb_ref)[1]
        outs = np.concatenate(
            [self.contact_outputs(xs[i : i + batch]) for i in range(0, len(xs), batch)]
        )
        shape = frames[0].shape[:2]
        noise = [self.pre.noise(fe) for fe in feats]
        contacts = [
            self._refined(
                self.decode_contact(o, shape, mm_per_px, nz), f, ref, mm_per_px, h, ref_half, nz
            )
            for o, f, h, nz in zip(outs, frames, halves, noise, strict=True)
        ]
        return contacts, feats

    def estimate_contacts(
        self,
        rgbs: np.ndarray | list[np.ndarray],
        rgb_ref: np.ndarray,
        mm_per_px: float,
        batch: int = 256,
    ) -> list[ContactEstimate]:
        """Contact geometry of many frames of one sensor at once (batched, stateless)."""
        mm_per_px = validate_mm_per_px(mm_per_px)
        if len(rgbs) == 0:
            return []
        return self._contacts(rgbs, rgb_ref, mm_per_px, batch)[0]

    def estimate_sequence(
        self,
        rgbs: np.ndarray | list[np.ndarray],
        rgb_ref: np.ndarray,
        mm_per_px: float,
        t_s: np.ndarray | list[float] | None = None,
        batch: int = 256,
    ) -> list[Estimate]:
        """Estimates of a whole sequence (one episode, frames in order) with batched models.

        The same results as :meth:`estimate_images` frame by frame after :meth:`reset`
        (contact and slip), but both models run over the batch at once; the estimator's
        own sequence state (slip clip, filter and marker tracking) is not used.
        """
        mm_per_px = validate_mm_per_px(mm_per_px)
        n = len(rgbs)
        if n == 0:
            return []
        times = np.zeros(n) if t_s is None else np.asarray(t_s, np.float64).reshape(n)
        t0 = time.perf_counter()
        contacts, feats = self._contacts(rgbs, rgb_ref, mm_per_px, batch, flow=True)
        t1 = time.perf_counter()
        clips, rows, hist = [], [], []
        for i, c in enumerate(contacts):
            if c.contact:
                hist = [*hist[-(CLIP - 1) :], feats[i]]
                clips.append(slip_input(hist))
                rows.append(i)
            else:
                hist = []
        probs = np.zeros((n, 4))
        for k in range(0, len(clips), batch):
            probs[rows[k : k + batch]] = self.slip_probabilities(np.stack(clips[k : k + batch]))
        belief = None
        temporal = (
            None
            if self._temporal is None
            else TemporalSlip(
                self._temporal.model, self._temporal.weights, self._temporal.slipping_weights
            )
        )
        states: list[int | None] = [None] * n
        for i, c in enumerate(contacts):
            belief = self._filter(probs[i], belief) if c.contact else None
            if belief is not None:
                probs[i] = belief
            if temporal is not None and c.contact:
                states[i], probs[i] = temporal.step(c, probs[i])
            elif temporal is not None:
                temporal.reset()
        t2 = time.perf_counter()
        lat = {"markers": 0.0, "contact": (t1 - t0) * 1e3 / n, "slip": (t2 - t1) * 1e3 / n}
        return [
            Estimate(
                c, self._slip_state(c, probs[i], None, states[i]), None, dict(lat), float(times[i])
            )
            for i, c in enumerate(contacts)
        ]
