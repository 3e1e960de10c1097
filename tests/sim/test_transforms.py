"""Rotation helpers of tacdex.sim.transforms against scipy's Rotation (the independent
reference), including the identity and half turns where the closed forms are delicate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tacdex.sim.transforms import (
    matrix_from_rotvec,
    mean_rotation,
    quat_from_matrix,
    rotation_angle,
    rotvec_from_matrix,
)


def _rotations() -> Rotation:
    rng = np.random.default_rng(4)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    special = [a * t for a in axes for t in (0.0, 1e-9, 1e-5, math.pi - 1e-7, math.pi)]
    return Rotation.concatenate(
        [Rotation.random(200, random_state=3), Rotation.from_rotvec(special)]
    )


def test_rotation_vectors_and_angles_match_scipy():
    rots = _rotations()
    for r, m in zip(rots, rots.as_matrix(), strict=True):
        rv = rotvec_from_matrix(m)
        want = r.as_rotvec()
        if np.linalg.norm(want) > math.pi - 1e-6:  # a half turn: +axis and -axis are one
            assert np.allclose(rv, want, atol=1e-6) or np.allclose(rv, -want, atol=1e-6)
        else:
            np.testing.assert_allclose(rv, want, atol=1e-12)
        assert rotation_angle(m) == pytest.approx(r.magnitude(), abs=1e-12)
        np.testing.assert_allclose(matrix_from_rotvec(want), m, atol=1e-12)
        q = quat_from_matrix(m)
        assert q[3] >= 0 and np.isclose(np.linalg.norm(q), 1.0)


def test_mean_rotation_matches_scipy():
    rng = np.random.default_rng(7)
    for k in (1, 2, 5):
        base = Rotation.random(random_state=int(rng.integers(1000)))
        rots = base * Rotation.from_rotvec(rng.normal(scale=0.2, size=(k, 3)))
        np.testing.assert_allclose(
            mean_rotation(rots.as_matrix()), rots.mean().as_matrix(), atol=1e-10
        )
