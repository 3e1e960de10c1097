"""The partial-sort order statistics agree with numpy's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tacdex.perception.order_stats import median, noise_floor, quantile, robust_floor


@pytest.mark.parametrize("n", [1, 2, 11, 3811, 4740])
@pytest.mark.parametrize("ties", [False, True])
def test_partial_sort_quantile_equals_numpy_percentile(n, ties):
    rng = np.random.default_rng(n)
    a = (rng.integers(0, 5, n) if ties else rng.random(n)).astype(np.float32)
    for q in (0.0, 0.1, 0.5, 0.6, 0.9, 0.95, 1.0):
        assert quantile(a, q) == pytest.approx(float(np.percentile(a, 100 * q)), abs=1e-6)
    assert quantile(a[:0], 0.5) == 0.0 and quantile(a[:0], 0.5, empty=-1.0) == -1.0


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int32, np.int64])
def test_median_is_numpy_median_bit_for_bit(dtype):
    rng = np.random.default_rng(7)
    for n in [*range(1, 30), 100, 101, 571]:
        for _ in range(10):
            if np.dtype(dtype).kind == "f":
                v = (rng.standard_normal(n) * 10 ** rng.uniform(-3, 3)).astype(dtype)
            else:
                v = rng.integers(-1000, 1000, n).astype(dtype)
            assert median(v) == float(np.median(v))  # exact, not approximate


def test_median_of_nothing_or_of_a_nan_is_nan():
    assert math.isnan(median(np.zeros(0)))
    assert math.isnan(median(np.array([1.0, np.nan, 2.0])))
    assert math.isnan(median(np.array([np.nan, 1.0, 2.0, 3.0], np.float32)))


def test_noise_floor_is_median_plus_k_robust_sigmas():
    rng = np.random.default_rng(5)
    x = rng.normal(3.0, 2.0, 20001).astype(np.float32)
    mad = np.median(np.abs(x - np.median(x)))
    assert noise_floor(x, 6.0) == pytest.approx(np.median(x) + 6.0 * 1.4826 * mad, rel=1e-6)
    # 1.4826 MAD estimates a Gaussian's standard deviation: mu + k sigma within 2 %
    assert noise_floor(x, 6.0) == pytest.approx(3.0 + 6.0 * 2.0, rel=0.02)
    assert noise_floor(np.zeros(0, np.float32), 6.0) == 0.0


def test_robust_floor_gives_the_floor_and_the_standard_deviation_it_stands_on():
    rng = np.random.default_rng(5)
    x = rng.normal(3.0, 2.0, 20001).astype(np.float32)
    floor, std = robust_floor(x, 6.0)
    assert floor == noise_floor(x, 6.0)  # the same number, to the bit
    mad = np.median(np.abs(x - np.median(x)))
    assert std == pytest.approx(1.4826 * mad, rel=1e-6)
    assert std == pytest.approx(2.0, rel=0.02)  # the Gaussian's sigma
    assert robust_floor(np.zeros(0, np.float32), 6.0) == (0.0, 0.0)
