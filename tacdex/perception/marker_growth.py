"""Proportional growth of the marker displacements: the stick test of a loaded contact.

A sticking gel point follows the object, so its displacement from rest is the object's
motion since it stuck; the gel's elastic kernel spreads that field, but it spreads it by a
fixed factor per marker. Over a window of frames every sticking marker's displacement
therefore grows by the same relative amount, while a slipping point sits at its friction
limit and stops growing. The share of markers that keep growing estimates the stick
fraction that defines the simulator's slip state (:mod:`tacdex.sim.contact_truth`).
"""

from __future__ import annotations

import numpy as np

from tacdex.perception.markers import MarkerTrack


def growth_fraction(
    track: MarkerTrack,
    inside: np.ndarray,
    old_markers: np.ndarray | None,
    ratio: float = 0.7,
    min_px: float = 1.0,
    min_markers: int = 4,
) -> float:
    """Share of the contact markers (``inside``, M bool) displaced over ``min_px`` (px)
    whose displacement keeps growing in proportion with the most displaced ones' since
    ``old_markers`` (M x 2 px, a few frames back); NaN when fewer than ``min_markers``.

    A sticking point's displacement is the object's motion since it stuck, spread by the
    gel's elastic kernel: a fixed fraction of it, so over the window its relative growth
    |d(t) - d(t - w)| / |d(t)| is the same for every sticking marker, whatever the
    smoothing. A slipping point sits at its friction limit and stops growing. The most
    displaced markers stick longest (they carry the highest traction), so their growth is
    the reference; a marker growing at under ``ratio`` of it counts as slipping.
    """
    if old_markers is None or old_markers.shape != track.markers_px.shape:
        return float("nan")
    d = (track.markers_px - track.ref_px)[inside].astype(np.float64)
    inc = (track.markers_px - old_markers)[inside].astype(np.float64)
    n = np.linalg.norm(d, axis=1)
    ok = n > min_px
    if ok.sum() < min_markers:
        return float("nan")
    rel = np.linalg.norm(inc[ok], axis=1) / n[ok]
    top = n[ok] >= np.percentile(n[ok], 70)
    ref = float(np.median(rel[top]))
    if ref <= 0:
        return 1.0
    return float(np.mean(rel >= ratio * ref))
