"""Gel mechanics: indentation, its elastic skirt, pressure and the spreading kernel.

The gel is a thin elastomer on a rigid backing, modelled as a Winkler foundation: local
pressure p = k_n * penetration where the object touches (k_n =
``SensorConfig.normal_stiffness_n_per_m3``). The gel surface around the contact sags too:
its indentation is ``max(penetration, G * penetration)``, with G the gel's Gaussian
spreading kernel (sigma = ``kernel_sigma_mm``). The object touches the gel where its
penetration reaches the deformed surface, so the contact is a little smaller than the
geometric intersection (between the Hertz radius sqrt(R d) and sqrt(2 R d) for a sphere).
"""

from __future__ import annotations

import cv2
import numpy as np


def gaussian(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur with replicated borders (``sigma_px`` in pixels), float32 in and out.

    Wide kernels run two pyramid levels down (each ``pyrDown`` is itself a Gaussian of
    variance 1 in its input's pixels), finish the blur there and come back up the pyramid:
    within a few percent of the peak for the smooth fields blurred here, and 5-10x faster.
    """
    coarse = _coarse_blur(img, sigma_px)
    if coarse is None:
        k = int(2 * round(3 * sigma_px) + 1)
        return cv2.GaussianBlur(img, (k, k), sigma_px, borderType=cv2.BORDER_REPLICATE)
    return _pyramid_up(coarse, img.shape[:2])


def _coarse_blur(img: np.ndarray, sigma_px: float) -> np.ndarray | None:
    """The blur of ``img`` two pyramid levels down, or None where the kernel is too narrow."""
    h, w = img.shape[:2]
    # pyrDown twice and pyrUp twice each add a variance of 1 + 4 (input pixels^2).
    rest = sigma_px**2 - 10.0
    if rest < 16.0 or min(h, w) < 16:
        return None
    b = cv2.BORDER_REPLICATE
    small = cv2.pyrDown(cv2.pyrDown(img, borderType=b), borderType=b)
    s = np.sqrt(rest) / 4.0
    k = int(2 * round(3 * s) + 1)
    return cv2.GaussianBlur(small, (k, k), s, borderType=b)


def _pyramid_up(small: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    h, w = shape
    mid = cv2.pyrUp(small, dstsize=((w + 1) // 2, (h + 1) // 2))
    return cv2.pyrUp(mid, dstsize=(w, h))


def kernel_radius_px(sigma_px: float) -> int:
    """Half-width (px) beyond which the spreading kernel is negligible (3 sigma)."""
    return int(np.ceil(3 * sigma_px)) + 1


def indentation(penetration_m: np.ndarray, sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Gel surface indentation (m) and contact mask from the geometric penetration (m).

    Returns ``(depth_m, contact)``: depth = max(penetration, blurred penetration) and
    contact = penetration > 0 where the object reaches the deformed surface.
    """
    skirt = gaussian(penetration_m, sigma_px)
    depth = np.maximum(penetration_m, skirt)
    contact = (penetration_m > 0) & (penetration_m >= skirt)
    return depth, contact


def spread(
    ux: np.ndarray, uy: np.ndarray, mask: np.ndarray, sigma_px: float, floor: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Spread a tangential surface field (ux, uy), zero outside ``mask``, past the mask's edge.

    Inside ``mask`` the field is kept as is; outside it is G*u / max(G*mask, floor): the
    kernel's normalised extrapolation, fading as the mask's influence does. Returns the
    spread (fx, fy), same shapes (float32). The ratio is formed on the blur's coarse grid
    (it is as smooth as the blur) and only the two field channels come back up.
    """
    stack = cv2.merge([ux, uy, mask.astype(np.float32)])
    coarse = _coarse_blur(stack, sigma_px)
    if coarse is None:
        k = int(2 * round(3 * sigma_px) + 1)
        coarse = cv2.GaussianBlur(stack, (k, k), sigma_px, borderType=cv2.BORDER_REPLICATE)
    inv = 1.0 / np.maximum(coarse[..., 2:3], np.float32(floor))
    field = np.ascontiguousarray(coarse[..., :2] * inv)
    if field.shape[:2] != mask.shape:
        field = _pyramid_up(field, mask.shape)
    fx = np.ascontiguousarray(field[..., 0])
    fy = np.ascontiguousarray(field[..., 1])
    np.copyto(fx, ux, where=mask)
    np.copyto(fy, uy, where=mask)
    return fx, fy
