"""Seeded camera effects: vignetting, uneven illumination, light jitter and sensor noise.

Drawn once per sensor from its seed (illumination and light intensities), and per frame
from a bank of pre-drawn noise images (a random bank entry at a random offset each frame),
so noisy frames cost two saturating adds instead of fresh Gaussian draws.
"""

from __future__ import annotations

import cv2
import numpy as np

from tacdex.sim.config import ImageOptions

_BANK = 4
_PAD = 32


class ImageEffects:
    """Illumination map, light intensity factors and the noise bank of one sensor.

    Args:
        shape: image (H, W) in pixels.
        n_lights: number of LEDs (for the light jitter factors).
        options: the randomisation strengths.
        rng: the sensor's random generator (consumed here at construction and per frame).
    """

    def __init__(
        self, shape: tuple[int, int], n_lights: int, options: ImageOptions, rng: np.random.Generator
    ) -> None:
        H, W = shape
        self.shape = shape
        self.rng = rng
        self.light_scale = 1.0 + options.light_jitter * rng.uniform(-1.0, 1.0, n_lights)
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        xn = (xx - (W - 1) / 2) / ((W - 1) / 2)
        yn = (yy - (H - 1) / 2) / ((H - 1) / 2)
        illum = 1.0 - options.vignetting * 0.5 * (xn**2 + yn**2)
        ang = rng.uniform(0, 2 * np.pi)
        illum = illum * (1.0 + options.light_gradient * (np.cos(ang) * xn + np.sin(ang) * yn))
        self.illumination = illum.astype(np.float32)
        self.noise_std = options.noise_std
        if self.noise_std > 0:
            noise = rng.standard_normal((_BANK, H + _PAD, W + _PAD, 3), dtype=np.float32)
            noise = np.rint(noise * np.float32(self.noise_std))
            np.clip(noise, -255, 255, out=noise)
            self._pos = np.maximum(noise, 0).astype(np.uint8)
            self._neg = np.maximum(-noise, 0).astype(np.uint8)

    def add_noise(self, img: np.ndarray, reference: bool = False) -> np.ndarray:
        """Add sensor noise to a uint8 image (a new array; ``img`` is not modified).

        ``reference=True`` uses a fixed bank draw for the no-contact reference frame.
        """
        if self.noise_std <= 0:
            return img
        return self.add_noise_inplace(img.copy(), reference)

    def add_noise_inplace(self, img: np.ndarray, reference: bool = False) -> np.ndarray:
        """:meth:`add_noise` written into ``img`` itself (H x W x 3 uint8); returns ``img``.

        The same random draws and bytes as :meth:`add_noise`, without a new frame-sized array.
        """
        draw = self.draw_noise(reference)
        if draw is None:
            return img
        cv2.add(img, draw[0], dst=img)
        return cv2.subtract(img, draw[1], dst=img)

    def draw_noise(self, reference: bool = False) -> tuple[np.ndarray, np.ndarray] | None:
        """This frame's noise as (positive, negative) H x W x 3 uint8 views of the bank.

        The image with noise is ``saturate(saturate(img + pos) - neg)``; None without noise.
        Each call (except ``reference=True``) consumes the frame's random draws.
        """
        if self.noise_std <= 0:
            return None
        H, W = self.shape
        if reference:
            k, dv, du = 0, 0, 0
        else:
            k = int(self.rng.integers(_BANK))
            dv, du = self.rng.integers(0, _PAD, 2).tolist()
        return self._pos[k, dv : dv + H, du : du + W], self._neg[k, dv : dv + H, du : du + W]
