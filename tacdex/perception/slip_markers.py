"""Per-marker slip evidence: how each contact marker moves, for the recurrent classifier.

The frame features of :mod:`~tacdex.perception.slip_learned` summarise the contact markers
by a few quantiles; which share of the contact still sticks is spread over the markers,
though: a sticking marker keeps moving with the object while a slipping one stays behind.
:func:`marker_features` gives the recurrent classifier
(:class:`~tacdex.perception.slip_sequence.SlipGRU`, when fitted with a marker encoder) one row
per contact marker, :data:`MARKER_FEATURES`:

* its reference position relative to the markers' mean (``rel_*``, in units of 3 marker
  pitches),
* its displacement from the reference (``dn_*``, units of a third of the pitch), over the
  last frame (``d1_*``) and per frame over the window (``dw_*``, both in units of a
  fifteenth of the pitch),
* its displacement over the largest one (``dn_rel``), and the same for the last frame
  (``d1_rel``).

Vectors are written in the frame of the markers' mean displacement from the reference
(``*_a`` along it, ``*_b`` across it), and lengths in units of the marker grid's pitch, so the
rows do not change when the whole contact is rotated or moved in the image, nor with the
image's resolution: the classifier needs no examples of every direction, and the palms'
half-resolution sensors give it the rows a full-resolution one would (on a GelSlim 3.0 frame,
pitch 15 px, the units are 45, 5 and 1 px). At most :data:`MAX_MARKERS` rows are kept, the
most displaced markers.
"""

from __future__ import annotations

import numpy as np

from tacdex.errors import ConfigError

MARKER_FEATURES: tuple[str, ...] = (
    "rel_a",
    "rel_b",
    "dn_a",
    "dn_b",
    "d1_a",
    "d1_b",
    "dw_a",
    "dw_b",
    "dn_rel",
    "d1_rel",
)
#: most marker rows per frame (the most displaced markers are kept)
MAX_MARKERS = 128
#: units of the rows, in marker pitches: positions, displacements, motions per frame
_REL_PITCH = 3.0
_DN_PITCH = 1.0 / 3.0
_MOTION_PITCH = 1.0 / 15.0


def marker_features(
    ref: np.ndarray,
    now: np.ndarray,
    prev: np.ndarray | None,
    old: np.ndarray | None,
    frames: int,
    pitch_px: float,
) -> np.ndarray:
    """The :data:`MARKER_FEATURES` of one frame's contact markers, K x 10 float32.

    Args:
        ref, now: N x 2 reference and current positions (px) of the contact markers.
        prev: their positions one frame back, None on the first contact frame (no motion).
        old: their positions ``frames`` frames back, None on the first contact frame.
        frames: frames between ``old`` and ``now`` (>= 1).
        pitch_px: the marker grid's pitch in this image (px, > 0), e.g.
            :func:`~tacdex.perception.markers.grid_pitch_px` of the reference markers.

    Returns K = min(N, :data:`MAX_MARKERS`) rows, the most displaced markers first.
    """
    ref = np.asarray(ref, np.float64)
    now = np.asarray(now, np.float64)
    if ref.ndim != 2 or ref.shape[1:] != (2,) or now.shape != ref.shape:
        raise ConfigError("markers", (ref.shape, now.shape), "two N x 2 arrays of one shape")
    if not (isinstance(frames, int) and frames >= 1):
        raise ConfigError("frames", frames, "an integer >= 1")
    if not (np.isfinite(pitch_px) and pitch_px > 0):
        raise ConfigError("pitch_px", pitch_px, "a finite marker pitch > 0 (px)")
    n = len(ref)
    if n == 0:
        return np.zeros((0, len(MARKER_FEATURES)), np.float32)
    prev = now if prev is None else np.asarray(prev, np.float64)
    old = now if old is None else np.asarray(old, np.float64)
    dn = now - ref
    d1 = now - prev
    dw = (now - old) / frames
    s = dn.sum(axis=0)
    norm = float(np.hypot(s[0], s[1]))
    tiny = 1e-4 * pitch_px  # lengths below this count as none
    a = s / norm if norm > tiny else np.array([1.0, 0.0])
    basis = np.array([a, [-a[1], a[0]]]).T  # columns: along, across
    mag = np.hypot(dn[:, 0], dn[:, 1])
    mag1 = np.hypot(d1[:, 0], d1[:, 1])
    out = np.empty((n, len(MARKER_FEATURES)))
    out[:, 0:2] = (ref - ref.mean(axis=0)) @ basis / (_REL_PITCH * pitch_px)
    out[:, 2:4] = dn @ basis / (_DN_PITCH * pitch_px)
    out[:, 4:6] = d1 @ basis / (_MOTION_PITCH * pitch_px)
    out[:, 6:8] = dw @ basis / (_MOTION_PITCH * pitch_px)
    out[:, 8] = mag / (mag.max() + tiny)
    out[:, 9] = mag1 / (mag1.max() + tiny)
    order = np.argsort(-mag, kind="stable")[:MAX_MARKERS]
    return out[order].astype(np.float32)
