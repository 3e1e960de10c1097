"""Temporal slip head of the CNN path: a small GRU over the CNN slip model's outputs.

The CNN slip model sees the last ``CLIP`` frames of one contact and gives per-frame class
probabilities; whether the contact has started to slip also depends on how it got there.
:class:`TemporalSlip` feeds, frame by frame, the log-probabilities of the slip model and a
little contact geometry (:data:`CNN_SLIP_FEATURES`) to the recurrent classifier of
:mod:`tacdex.perception.slip_sequence` and reports its state (partial slip before gross
slip within a contact). It is causal, resets when the contact is lost, and runs the same
way on the frame-by-frame and the batched sequence paths of
:class:`~tacdex.perception.cnn.estimator.CNNEstimator`.

The shipped weights (``weights/slip_temporal.npz``) come from
:mod:`tacdex.perception.cnn.slip_temporal_fit` (``python -m
tacdex.perception.cnn.slip_temporal_fit --seeds 100-129``).
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.perception.contact import ContactEstimate
from tacdex.perception.slip_sequence import SlipGRU

#: per-frame inputs of the temporal head
CNN_SLIP_FEATURES: tuple[str, ...] = (
    "log_p_none",
    "log_p_stick",
    "log_p_partial",
    "log_p_gross",
    "log_area_mm2",
    "centroid_speed_px",
    "is_line",
    "frames_in_contact",
)


def temporal_features(
    p: np.ndarray, contact: ContactEstimate, prev_centroid: np.ndarray | None, frames: int
) -> np.ndarray:
    """The :data:`CNN_SLIP_FEATURES` of one contact frame.

    Args:
        p: the slip model's probabilities (none, stick, partial, gross).
        contact: this frame's contact estimate (in contact).
        prev_centroid: the contact centroid (u, v px) one frame back, None at the touch.
        frames: frames in this contact before this one.
    """
    c = np.asarray(contact.centroid_px, np.float64)
    speed = 0.0 if prev_centroid is None else float(np.hypot(*(c - prev_centroid)))
    return np.array(
        [
            *np.log(np.clip(np.asarray(p, np.float64), 1e-6, 1.0)),
            math.log1p(max(contact.area_mm2, 0.0)),
            min(speed, 20.0),
            float(contact.type == "line"),  # (a line contact whose line went unconfirmed too)
            min(frames / 10.0, 3.0),
        ]
    )


#: weights of the head's p(stick, partial, gross) before the arg-max while the contact is
#: reported as sticking: partial x 4, chosen on development seeds 122-129 (head fitted on
#: 100-121; 204 gross-slip events) as the smallest of {1, 1.5, 2, 3, 4} that flags partial
#: slip before gross slip in >= 95 % of the events (the issue's goal): 0.956, per-frame
#: accuracy 0.823, against 0.882 and 0.746 for the CNN's own per-frame arg-max (unweighted
#: head: 0.765 and 0.865). Kept for the nineteenth session's slip model and its head (the
#: same replay, ``cnn_slip_rule.py --slip S --head H``): flagged 0.980, accuracy 0.842; x 3
#: would flag 0.951
PARTIAL_WEIGHT: tuple[float, float, float] = (1.0, 4.0, 1.0)
#: the weights once partial or gross slip is reported: none, the plain arg-max (the partial
#: bias is there to flag incipient slip early; kept on after that, it held gross slip back as
#: partial). Replayed on the head's recorded outputs, development seeds 122-129
#: (``python benchmarks/cnn_slip_rule.py``): the same 0.956 of the events flagged, per-frame
#: accuracy 0.805 -> 0.825 (all frames, as rendered and under ``--hard``). While the head's
#: p(partial) / p(stick) lies between 1/4 and 1 the reported state alternates stick /
#: partial frame by frame; rules without that (stick down-weighted once slipping, 1 : 2 : 2
#: to 1 : 6 : 6) scored 0.815-0.822 with the same flagging (the previous slip model, same
#: replay, nineteenth session)
SLIPPING_WEIGHT: tuple[float, float, float] = (1.0, 1.0, 1.0)


class TemporalSlip:
    """Causal slip state over the frames of a contact from the CNN slip model's outputs.

    ``weights`` apply while the contact is reported as sticking, ``slipping_weights`` once it
    is reported to slip (see :class:`~tacdex.perception.slip_sequence.SlipGRUFilter`).
    """

    def __init__(
        self,
        model: SlipGRU,
        weights: tuple[float, float, float] = PARTIAL_WEIGHT,
        slipping_weights: tuple[float, float, float] | None = SLIPPING_WEIGHT,
    ) -> None:
        self.model = model.expect(CNN_SLIP_FEATURES)
        self.weights = weights
        self.slipping_weights = slipping_weights
        self._filter = model.filter(weights, slipping_weights)
        self._prev: np.ndarray | None = None
        self._frames = 0

    def reset(self) -> None:
        """Contact lost or a new sequence."""
        self._filter.reset()
        self._prev = None
        self._frames = 0

    def step(self, contact: ContactEstimate, p: np.ndarray) -> tuple[int, np.ndarray]:
        """(state 1-3, probabilities (none, stick, partial, gross)) of a contact frame."""
        x = temporal_features(p, contact, self._prev, self._frames)
        self._prev = np.asarray(contact.centroid_px, np.float64)
        self._frames += 1
        state, _, q = self._filter.update(x)
        return state, np.array([0.0, *q])
