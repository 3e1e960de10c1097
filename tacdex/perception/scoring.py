"""Scoring estimates against the simulator's ground truth: line errors and contact types.

One rule for each, on arrays (scalars work too), shared by ``tacdex eval`` (frame by
frame, :mod:`tacdex.perception.evaluation`) and the report of ``tacdex dataset process``
(a whole dataset at once, :mod:`tacdex.datasets.report`), so both count the same thing;
and the eval's summary of line errors (:func:`error_stats`), which its benchmarks share.
"""

from __future__ import annotations

import math

import numpy as np

#: contact type names, as :data:`tacdex.perception.contact.CONTACT_TYPES` lists them
_NONE, _POINT, _LINE, _PATCH = "none", "point", "line", "patch"


def line_errors(
    est_angle: np.ndarray | float,
    est_offset: np.ndarray | float,
    gt_angle: np.ndarray | float,
    gt_offset: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Angle error (rad, in [0, pi/2]) and offset error (m) of line estimates.

    Lines are undirected: angles compare modulo pi, and when the two angles sit on
    opposite sides of the +-pi/2 wrap the normal flips, so the offset's sign does too.
    Angles in rad, offsets in m along the line normal ``(-sin a, cos a)``; the arguments
    broadcast against each other (0-d results for scalars).
    """
    d = np.asarray(est_angle, np.float64) - np.asarray(gt_angle, np.float64)
    wrapped = (d + math.pi / 2) % math.pi - math.pi / 2
    flip = np.abs(d - wrapped) > math.pi / 2
    off = np.where(flip, -np.asarray(est_offset, np.float64), est_offset)
    return np.abs(wrapped), np.abs(off - np.asarray(gt_offset, np.float64))


def error_stats(values: list[float] | np.ndarray) -> dict[str, float | None]:
    """``{"median", "p95"}`` of errors, as ``tacdex eval`` reports them (None for none)."""
    if len(values) == 0:
        return {"median": None, "p95": None}
    a = np.asarray(values, np.float64)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


def contact_types(
    in_contact: np.ndarray | bool, has_line: np.ndarray | bool, tip: np.ndarray | bool
) -> np.ndarray:
    """True contact type names: ``none`` without contact, ``line`` where the simulator
    gives a contact line (a box edge, a cylinder's side), else ``point`` for a curved tip
    (``tip``: the object is a sphere) and ``patch`` for a face. The three flags broadcast
    (0-d result for scalars)."""
    names = np.where(np.asarray(tip, bool), _POINT, _PATCH).astype("<U5")
    names = np.where(np.asarray(has_line, bool), _LINE, names)
    return np.where(np.asarray(in_contact, bool), names, _NONE)
