"""Order statistics of small 1-D arrays by partial sorts (the estimators' hot paths).

``np.median`` and ``np.percentile`` sort-partition too, but pay tens of microseconds of
argument handling per call, which on arrays of a few hundred markers or pixels is most of
their cost; these take the same partial sorts without it.
"""

from __future__ import annotations

import math

import numpy as np


def quantile(values: np.ndarray, q: float, empty: float = 0.0) -> float:
    """The ``q`` quantile (0-1) of a 1-D array, linearly interpolated between order
    statistics as ``np.percentile(values, 100 q)`` does; ``empty`` for an empty array."""
    n = values.size
    if n == 0:
        return float(empty)
    pos = q * (n - 1)
    k = int(pos)
    if k + 1 >= n:
        return float(np.partition(values, k)[k])
    # one selection, then the largest below it: a partition on two indices costs several
    # times one on a single index (numpy sorts between them)
    p = np.partition(values, k + 1)
    lo, hi = p[: k + 1].max(), p[k + 1]
    return float(lo + (pos - k) * (hi - lo))


#: the median absolute deviation's scale to a Gaussian's standard deviation
MAD_TO_STD = 1.4826


def median_mad(values: np.ndarray) -> tuple[float, float]:
    """(median, median absolute deviation from it) of a 1-D array; (0, 0) if empty."""
    med = quantile(values, 0.5)
    return med, quantile(np.abs(values - med), 0.5)


def noise_floor(values: np.ndarray, sigmas: float) -> float:
    """``sigmas`` robust standard deviations above the median of a 1-D array of noise
    samples: median + sigmas x :data:`MAD_TO_STD` x the median absolute deviation; 0 for an
    empty array."""
    return robust_floor(values, sigmas)[0]


def robust_floor(values: np.ndarray, sigmas: float) -> tuple[float, float]:
    """(:func:`noise_floor`, the robust standard deviation it stands on: :data:`MAD_TO_STD`
    x the median absolute deviation) of a 1-D array of noise samples; (0, 0) if empty."""
    med, mad = median_mad(values)
    return med + sigmas * MAD_TO_STD * mad, MAD_TO_STD * mad


def median(values: np.ndarray) -> float:
    """``float(np.median(values))`` of a 1-D array, bit for bit: the middle order statistic,
    or the mean of the two middle ones in the array's float type (in float64 for integers);
    NaN if the array is empty or holds a NaN."""
    n = values.size
    if n == 0 or (values.dtype.kind == "f" and np.isnan(values).any()):
        return math.nan
    k = n // 2
    p = np.partition(values, k)  # one index: see quantile
    if n % 2:
        mid = p[k]
    else:
        lo, hi = p[:k].max(), p[k]
        mid = (lo + hi) / 2 if values.dtype.kind == "f" else 0.5 * (float(lo) + float(hi))
    return float(mid)
