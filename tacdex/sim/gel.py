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
from numba import njit

Box = tuple[int, int, int, int]


def gaussian(img: np.ndarray, sigma_px: float, support: Box | None = None) -> np.ndarray:
    """Gaussian blur with replicated borders (``sigma_px`` in pixels), float32 in and out.

    Wide kernels run one or two pyramid levels down (each ``pyrDown`` is itself a Gaussian
    of variance 1 in its input's pixels), finish the blur there and come back up the
    pyramid: within a few percent of the peak for the smooth fields blurred here, and
    5-10x faster. ``support`` = (row0, row1, col0, col1), half-open: a box outside which
    ``img`` is zero (the first pyramid steps then skip the zeros; the same result to float32
    rounding).
    """
    coarse = _coarse_blur(img, sigma_px, support)
    if coarse is None:
        k = int(2 * round(3 * sigma_px) + 1)
        return cv2.GaussianBlur(img, (k, k), sigma_px, borderType=cv2.BORDER_REPLICATE)
    return _pyramid_up(coarse, img.shape[:2])


def _levels(sigma_px: float, shape: tuple[int, ...]) -> tuple[int, float] | None:
    """Pyramid levels for a blur of ``sigma_px`` and the variance (full-resolution px^2)
    left to blur at the coarsest one, or None where the kernel is too narrow.

    The most levels (2 at most) whose leftover blur still spans a coarse pixel: going down
    and back up ``n`` levels adds a variance of 2 (1 + 4 + ...) input pixels^2.
    """
    if min(shape[0], shape[1]) < 16:
        return None
    for n in (2, 1):
        rest = sigma_px**2 - 2.0 * sum(4.0**k for k in range(n))
        if rest >= 4.0**n:
            return n, rest
    return None


def _coarse_blur(img: np.ndarray, sigma_px: float, support: Box | None = None) -> np.ndarray | None:
    """The blur of ``img`` one or two pyramid levels down, or None where the kernel is too
    narrow. ``support``: see :func:`gaussian`."""
    plan = _levels(sigma_px, img.shape)
    if plan is None:
        return None
    n, rest = plan
    h, w = img.shape[:2]
    window = _window(support, h, w)
    if window is None:
        small = img
        for _ in range(n):
            small = cv2.pyrDown(small, borderType=cv2.BORDER_REPLICATE)
    else:
        r0, r1, c0, c1 = window
        small = _pyramid_down_window(img[r0:r1, c0:c1], window, (h, w), n)
    return _finish_blur(small, rest, n)


def _finish_blur(small: np.ndarray, rest: float, n: int) -> np.ndarray:
    """The rest of the blur (variance ``rest`` in full-resolution px^2) on the grid ``n``
    levels down."""
    s = np.sqrt(rest) / 2**n
    k = int(2 * round(3 * s) + 1)
    return cv2.GaussianBlur(small, (k, k), s, borderType=cv2.BORDER_REPLICATE)


#: Zero rows / columns kept around a support box so that the pyramid's replicated borders
#: of the cut-out window see zeros, as the whole image's filters do there.
_MARGIN = 8


def _window(support: Box | None, h: int, w: int) -> Box | None:
    """The window (row0, row1, col0, col1) filtered for a support box in an h x w image,
    or None to filter the whole image.

    The window starts on multiples of 4, so it maps onto both coarse grids exactly, and
    keeps :data:`_MARGIN` zeros around the support (or reaches the image's edge), so its
    replicated borders repeat zeros as the whole image's filters see zeros there: the
    coarse result is the whole image's (to float32 rounding: SIMD and scalar code paths
    round a few pixels differently).
    """
    if support is None:
        return None
    r0, r1, c0, c1 = support
    r0, c0 = max(r0 - _MARGIN, 0) & ~3, max(c0 - _MARGIN, 0) & ~3
    r1, c1 = min(r1 + _MARGIN, h), min(c1 + _MARGIN, w)
    if r1 - r0 < 16 or c1 - c0 < 16 or (r1 - r0) * (c1 - c0) > 0.8 * h * w:
        return None
    return r0, r1, c0, c1


def _down_shape(h: int, w: int, n: int) -> tuple[int, int]:
    for _ in range(n):
        h, w = (h + 1) // 2, (w + 1) // 2
    return h, w


def _pyramid_down_window(
    part: np.ndarray, window: Box, shape: tuple[int, int], n: int = 2
) -> np.ndarray:
    """``n`` ``pyrDown`` steps of an h x w image that is zero outside ``window``, from the
    window's content ``part`` alone."""
    r0, _, c0, _ = window
    down = part
    for _ in range(n):
        down = cv2.pyrDown(down, borderType=cv2.BORDER_REPLICATE)
    small = np.zeros((*_down_shape(*shape, n), *part.shape[2:]), part.dtype)
    f = 2**n
    small[r0 // f : r0 // f + down.shape[0], c0 // f : c0 // f + down.shape[1]] = down
    return small


def _pyramid_up(small: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """``pyrUp`` from a coarse grid of the pyramid of an image of ``shape`` (h, w) back up."""
    sizes = [tuple(shape)]
    while sizes[-1] != small.shape[:2]:
        h, w = sizes[-1]
        if h <= small.shape[0] and w <= small.shape[1]:
            raise ValueError(f"{small.shape[:2]} is not a pyramid level of {tuple(shape)}")
        sizes.append(((h + 1) // 2, (w + 1) // 2))
    out = small
    for h, w in reversed(sizes[:-1]):
        out = cv2.pyrUp(out, dstsize=(w, h))
    return out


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
    spread (fx, fy), same shapes (float32). See :func:`spread_points`.
    """
    rows, cols = np.nonzero(mask)
    u = np.stack([ux[rows, cols], uy[rows, cols]], axis=1).astype(np.float32)
    field = spread_points(mask.shape, rows, cols, u, sigma_px, floor)
    return np.ascontiguousarray(field[..., 0]), np.ascontiguousarray(field[..., 1])


def spread_points(
    shape: tuple[int, int],
    rows: np.ndarray,
    cols: np.ndarray,
    u: np.ndarray,
    sigma_px: float,
    floor: float = 0.5,
    support: Box | None = None,
    scratch: tuple[np.ndarray, int, int] | None = None,
) -> np.ndarray:
    """:func:`spread` of a field given at the mask's pixels only; returns h x w x 2 float32.

    Args:
        shape: (h, w) of the region (px).
        rows, cols: the mask's pixels (int arrays, no repeats).
        u: len(rows) x 2 field (ux, uy) at those pixels (any unit; the result has it).
        sigma_px: the gel kernel's sigma (px).
        floor: lower bound of the normalising weight G*mask.
        support: a box (row0, row1, col0, col1), half-open, that holds every mask pixel
            (see :func:`gaussian`).
        scratch: ``(buffer, row0, col0)``: a zero float32 H x W x 3 buffer that holds the
            region at (row0, col0); used (and left zero) instead of a new array.

    The ratio G*u / max(G*mask, floor) is formed on the blur's coarse grid (it is as smooth
    as the blur) and only the two field channels come back up; the mask's pixels keep ``u``.
    """
    h, w = shape
    plan = _levels(sigma_px, shape)
    window = _window(support, h, w) if plan is not None else None
    r0, r1, c0, c1 = window if window is not None else (0, h, 0, w)
    if scratch is None:
        buf, o_r, o_c = np.zeros((r1 - r0, c1 - c0, 3), np.float32), -r0, -c0
    else:
        buf, o_r, o_c = scratch
    u = np.ascontiguousarray(u, dtype=np.float32)
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    _put_points(buf, rows, cols, o_r, o_c, u)
    try:
        part = buf[o_r + r0 : o_r + r1, o_c + c0 : o_c + c1]
        if window is not None:
            # Only the window around the mask is filtered (see _window).
            n, rest = plan
            coarse = _finish_blur(_pyramid_down_window(part, window, shape, n), rest, n)
        else:
            coarse = _coarse_blur(part, sigma_px)
            if coarse is None:
                k = int(2 * round(3 * sigma_px) + 1)
                coarse = cv2.GaussianBlur(part, (k, k), sigma_px, borderType=cv2.BORDER_REPLICATE)
    finally:
        if scratch is not None:
            _clear_points(buf, rows, cols, o_r, o_c)
    inv = 1.0 / np.maximum(coarse[..., 2], np.float32(floor))
    field = np.empty((*coarse.shape[:2], 2), np.float32)
    np.multiply(coarse[..., 0], inv, out=field[..., 0])
    np.multiply(coarse[..., 1], inv, out=field[..., 1])
    if field.shape[:2] != (h, w):
        field = _pyramid_up(field, (h, w))
    _put_points(field, rows, cols, 0, 0, u)
    return field


@njit("void(f4[:, :, :], i8[:], i8[:], i8, i8, f4[:, :])", cache=True, nogil=True)
def _put_points(buf, rows, cols, row0, col0, u):
    """``buf[rows + row0, cols + col0, :2] = u`` and, for a 3-channel ``buf``, the third
    channel 1 (the mask)."""
    ones = buf.shape[2] == 3
    for i in range(len(rows)):
        r, c = rows[i] + row0, cols[i] + col0
        buf[r, c, 0] = u[i, 0]
        buf[r, c, 1] = u[i, 1]
        if ones:
            buf[r, c, 2] = 1.0


@njit("void(f4[:, :, :], i8[:], i8[:], i8, i8)", cache=True, nogil=True)
def _clear_points(buf, rows, cols, row0, col0):
    """``buf[rows + row0, cols + col0, :] = 0``: the scratch buffer is left zero."""
    for i in range(len(rows)):
        r, c = rows[i] + row0, cols[i] + col0
        for k in range(buf.shape[2]):
            buf[r, c, k] = 0.0
