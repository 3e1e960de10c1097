"""Domain randomisation for training: camera and gel changes drawn from an explicit Generator.

:class:`AugmentConfig` sets the strengths; :func:`draw_augment` draws one
:class:`Augment` (the parameters of one episode: the same sensor look for the reference and
every frame) and :meth:`Augment.apply` changes a frame. Effects, applied to full-resolution
uint8 images in this order:

* **marker size**: a grey-level erosion (markers grow) or dilation (markers shrink) by
  one pixel, on the image and the reference alike;
* **marker pitch / scale**: a zoom about the image centre by a factor near 1 (the marker
  grid's pitch and the contact's size change together; geometric labels scale with it:
  :attr:`Augment.zoom`);
* **lighting**: per-channel gains (light jitter), a linear illumination gradient and
  vignetting, the same for the image and the reference;
* **blur**: a Gaussian blur;
* **noise**: Gaussian sensor noise, drawn afresh for every image (reference included);
* **JPEG**: encode and decode at a random quality;
* **missing markers**: a random fraction of each frame's markers painted out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from tacdex.errors import ConfigError
from tacdex.sim.config import check_range

if TYPE_CHECKING:
    from tacdex.perception.scenarios import EvalCase

_PAD = 32
#: share of each frame's markers that the ``--hard`` look paints out
HARD_HIDE_FRACTION = 0.15


@dataclass(frozen=True)
class AugmentConfig:
    """Strengths of the randomisation (probabilities in [0, 1]; intensities 0-255).

    Attributes:
        noise_std_max: largest Gaussian noise standard deviation (0-255 units).
        gain_jitter: per-channel gain drawn from 1 +- this.
        gradient_max: largest linear illumination gradient (fraction across the half-image).
        vignetting_max: largest corner darkening (fraction).
        blur_prob, blur_sigma_max: probability and largest sigma (px) of a Gaussian blur.
        jpeg_prob, jpeg_quality_min: probability and lowest quality of JPEG compression.
        marker_size_prob: probability of growing or shrinking the markers by one pixel.
        zoom_max: largest relative zoom (marker pitch change), e.g. 0.08 = +-8 %.
        hide_prob, hide_fraction_max: probability that an episode has missing markers, and
            the largest fraction painted out of each frame (:func:`hide_markers`).
        clear_prob: probability that a contact-model sample is a no-contact frame of the
            episode's sensor: its reference imaged again through the episode's look (fresh
            noise, its own missing markers), labelled as no contact. A rendered frame
            without contact is that reference plus noise, so this shows the model the
            sensor's own no-contact look under every randomisation, not only in the few
            episodes that press beside the gel.
        hard_prob: probability that an episode's look is instead the ``--hard`` one of
            the evaluation (:func:`hard_augment`, with :data:`HARD_HIDE_FRACTION` of the
            markers painted out): the ranges above reach each of its corruptions, but
            rarely all of them at once. No draw when 0, so the looks stay as they were.
    """

    noise_std_max: float = 10.0
    gain_jitter: float = 0.2
    gradient_max: float = 0.35
    vignetting_max: float = 0.5
    blur_prob: float = 0.4
    blur_sigma_max: float = 1.5
    jpeg_prob: float = 0.5
    jpeg_quality_min: int = 25
    marker_size_prob: float = 0.3
    zoom_max: float = 0.06
    hide_prob: float = 0.5
    hide_fraction_max: float = 0.25
    clear_prob: float = 0.0
    hard_prob: float = 0.0

    def __post_init__(self) -> None:
        check_range("noise_std_max", self.noise_std_max, 0.0, 64.0)
        check_range("gain_jitter", self.gain_jitter, 0.0, 0.9)
        check_range("gradient_max", self.gradient_max, 0.0, 0.9)
        check_range("vignetting_max", self.vignetting_max, 0.0, 0.95)
        check_range("blur_sigma_max", self.blur_sigma_max, 0.0, 10.0)
        check_range("zoom_max", self.zoom_max, 0.0, 0.5)
        for name in (
            "blur_prob",
            "jpeg_prob",
            "marker_size_prob",
            "hide_prob",
            "hide_fraction_max",
            "clear_prob",
            "hard_prob",
        ):
            check_range(name, getattr(self, name), 0.0, 1.0)
        if not (isinstance(self.jpeg_quality_min, int) and 5 <= self.jpeg_quality_min <= 100):
            raise ConfigError("jpeg_quality_min", self.jpeg_quality_min, "an integer in [5, 100]")


@dataclass
class Augment:
    """The drawn look of one episode; :meth:`apply` is deterministic given its generator."""

    gains: np.ndarray
    illumination_dir: float
    gradient: float
    vignetting: float
    blur_sigma: float
    jpeg_quality: int
    marker_op: int
    zoom: float
    noise_std: float
    rng: np.random.Generator
    hide_fraction: float = 0.0
    _bank: np.ndarray | None = None
    _illum: np.ndarray | None = None

    def _illumination(self, shape: tuple[int, int]) -> np.ndarray:
        if self._illum is not None and self._illum.shape[:2] == shape:
            return self._illum
        H, W = shape
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        xn = (xx - (W - 1) / 2) / ((W - 1) / 2)
        yn = (yy - (H - 1) / 2) / ((H - 1) / 2)
        illum = 1.0 - self.vignetting * 0.5 * (xn**2 + yn**2)
        c, s = math.cos(self.illumination_dir), math.sin(self.illumination_dir)
        illum = illum * (1.0 + self.gradient * (c * xn + s * yn))
        self._illum = illum[:, :, None] * self.gains[None, None, :].astype(np.float32)
        return self._illum

    def _noise(self, shape: tuple[int, ...]) -> np.ndarray:
        """Noise image: a random crop of a bank drawn once per episode (fast per frame)."""
        H, W = shape[:2]
        bank = self._bank
        if bank is None or bank.shape[1] < H + _PAD or bank.shape[2] < W + _PAD:
            bank = self.rng.standard_normal((2, H + _PAD, W + _PAD, 3), dtype=np.float32)
            self._bank = bank = bank * np.float32(self.noise_std)
        k = int(self.rng.integers(len(bank)))
        dv, du = (int(v) for v in self.rng.integers(0, _PAD, 2))
        return bank[k, dv : dv + H, du : du + W]

    def apply(
        self,
        img: np.ndarray,
        markers_px: np.ndarray | None = None,
        radius_px: float = 0.0,
        fill_kernel_max: int = 31,
    ) -> np.ndarray:
        """Return an augmented copy of one uint8 (H, W, 3) image (reference or frame).

        With ``markers_px`` (the frame's marker centres after :meth:`apply_markers`) and a
        drawn ``hide_fraction``, that fraction of the markers is painted out last
        (:func:`hide_markers`, its median filter at most ``fill_kernel_max`` px wide).
        """
        out = img
        if self.marker_op:
            k = np.ones((3, 3), np.uint8)
            out = cv2.erode(out, k) if self.marker_op > 0 else cv2.dilate(out, k)
        H, W = out.shape[:2]
        if abs(self.zoom - 1.0) > 1e-9:
            m = cv2.getRotationMatrix2D(((W - 1) / 2, (H - 1) / 2), 0.0, self.zoom)
            out = cv2.warpAffine(
                out, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
            )
        f = out.astype(np.float32) * self._illumination((H, W))
        if self.blur_sigma > 0:
            f = cv2.GaussianBlur(f, (0, 0), self.blur_sigma)
        if self.noise_std > 0:
            f += self._noise(f.shape)
        out = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        if self.jpeg_quality < 100:
            ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if ok:
                out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if markers_px is not None and self.hide_fraction > 0:
            out = hide_markers(
                out, markers_px, self.hide_fraction, radius_px, self.rng, fill_kernel_max
            )
        return out

    def apply_markers(self, markers_px: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Marker positions (M, 2) after the zoom about the image centre."""
        H, W = shape
        c = np.array([(W - 1) / 2, (H - 1) / 2])
        return ((np.asarray(markers_px, np.float64) - c) * self.zoom + c).astype(np.float32)


def draw_augment(rng: np.random.Generator, config: AugmentConfig | None = None) -> Augment:
    """Draw one episode's augmentation from ``rng`` (a fixed sequence of draws)."""
    cfg = config or AugmentConfig()
    u = rng.random(12)
    if cfg.hard_prob > 0 and rng.random() < cfg.hard_prob:  # no draw when off
        aug = hard_augment(rng)
        aug.hide_fraction = HARD_HIDE_FRACTION
        return aug
    blur = cfg.blur_sigma_max * u[4] if u[3] < cfg.blur_prob else 0.0
    jpeg = (
        int(cfg.jpeg_quality_min + (100 - cfg.jpeg_quality_min) * u[6])
        if u[5] < cfg.jpeg_prob
        else 100
    )
    marker_op = (1 if u[8] < 0.5 else -1) if u[7] < cfg.marker_size_prob else 0
    return Augment(
        gains=1.0 + cfg.gain_jitter * (2 * rng.random(3) - 1),
        illumination_dir=float(2 * math.pi * u[0]),
        gradient=float(cfg.gradient_max * u[1]),
        vignetting=float(cfg.vignetting_max * u[2]),
        blur_sigma=float(blur),
        jpeg_quality=jpeg,
        marker_op=marker_op,
        zoom=float(1.0 + cfg.zoom_max * (2 * u[9] - 1)),
        noise_std=float(cfg.noise_std_max * u[10] ** 1.5),
        rng=rng,
        hide_fraction=float(cfg.hide_fraction_max * u[11] / cfg.hide_prob)
        if u[11] < cfg.hide_prob
        else 0.0,
    )


def hard_augment(rng: np.random.Generator) -> Augment:
    """The hardest fixed randomisation an evaluation applies (``--hard``), per episode.

    Strong noise (std 12), uneven light (gradient 0.35, vignetting 0.5, channel gains
    +-20 %), blur (sigma 1.2), JPEG quality 30; the gel and its markers are not rescaled.
    Combine with :func:`hide_markers` for missing markers.
    """
    return Augment(
        gains=1.0 + 0.2 * (2 * rng.random(3) - 1),
        illumination_dir=float(2 * math.pi * rng.random()),
        gradient=0.35,
        vignetting=0.5,
        blur_sigma=1.2,
        jpeg_quality=30,
        marker_op=0,
        zoom=1.0,
        noise_std=12.0,
        rng=rng,
    )


def hide_markers(
    img: np.ndarray,
    markers_px: np.ndarray,
    fraction: float,
    radius_px: float,
    rng: np.random.Generator,
    kernel_max: int = 31,
) -> np.ndarray:
    """Copy of ``img`` with a random ``fraction`` of the markers painted out (missing markers).

    Each chosen marker's disc (``radius_px``) is filled with a median-filtered version of
    the image (kernel ``2 ceil(2 radius) + 1`` px, at most ``kernel_max``; a kernel of 5 or
    less takes OpenCV's fast path), which removes the dark dot but keeps the shading.
    """
    check_range("fraction", fraction, 0.0, 1.0)
    pts = np.asarray(markers_px, np.float64).reshape(-1, 2)
    chosen = pts[rng.random(len(pts)) < fraction]
    if len(chosen) == 0:
        return img
    k = int(2 * math.ceil(2 * radius_px) + 1)
    smooth = cv2.medianBlur(img, max(3, min(k, kernel_max, 31) | 1))
    mask = np.zeros(img.shape[:2], np.uint8)
    r = max(1, math.ceil(radius_px + 1))
    for u, v in chosen:
        cv2.circle(mask, (round(u), round(v)), r, 1, -1)
    out = img.copy()
    out[mask > 0] = smooth[mask > 0]
    return out


def harden_frames(frames: list, marker_radius_px: float, rng: np.random.Generator) -> list:
    """The ``--hard`` version of an episode's :class:`~tacdex.sim.TactileFrame` list.

    One :func:`hard_augment` look for the episode (applied to the reference and every
    frame), then :data:`HARD_HIDE_FRACTION` of each frame's markers painted out; ground
    truth is unchanged.
    """
    import dataclasses

    aug = hard_augment(rng)
    ref = aug.apply(frames[0].rgb_ref)
    out = []
    for f in frames:
        img = hide_markers(
            aug.apply(f.rgb), f.markers_px, HARD_HIDE_FRACTION, marker_radius_px, rng
        )
        out.append(dataclasses.replace(f, rgb=img, rgb_ref=ref))
    return out


def harden_episode(
    frames: list, clear: list, marker_radius_px: float, rng: np.random.Generator
) -> tuple[list, list]:
    """:func:`harden_frames` over an episode and its no-contact frames with one look.

    The ``clear`` frames (the same sensor, no contact) come after the episode's in the
    draws, so the episode's own frames get exactly what :func:`harden_frames` gives them
    alone. Returns (hardened episode, hardened clear frames).
    """
    both = harden_frames(list(frames) + list(clear), marker_radius_px, rng)
    return both[: len(frames)], both[len(frames) :]


def harden_eval_episode(
    case: EvalCase, seed: int, episode: int, frames: list, clear: list | tuple = ()
) -> tuple[list, list]:
    """``tacdex eval --hard``'s look for episode ``episode`` of ``seed``: its ``frames``
    and no-contact ``clear`` frames (rendered from ``case``) under :func:`harden_episode`, with the
    case's marker radius and the eval's generator ``default_rng([seed, episode, 99])``.
    The episode's frames come out the same with or without the clear ones."""
    radius_px = case.sensor.marker_radius_mm / frames[0].mm_per_px
    return harden_episode(frames, clear, radius_px, np.random.default_rng([seed, episode, 99]))
