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

    python -m tacdex.perception.cnn.slip_temporal --seeds 100-129

which renders the ``tacdex eval`` scenarios of those seeds (disjoint from the reported
ones), each episode as rendered and under the ``--hard`` corruption, runs the shipped CNNs
on every frame (images, reference and scale only) and fits the GRU on the true slip states
(about 5 min on two cores; ``benchmarks/train_shipped_cnn.sh`` runs it after training the
CNNs, whose outputs it reads).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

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
            float(contact.line is not None),
            min(frames / 10.0, 3.0),
        ]
    )


#: weights of the head's p(stick, partial, gross) before the arg-max: partial x 4, chosen on
#: development seeds 122-129 (head fitted on 100-121; 204 gross-slip events) as the smallest
#: of {1, 1.5, 2, 3, 4} that flags partial slip before gross slip in >= 95 % of the events
#: (the issue's goal): 0.956, per-frame accuracy 0.823, against 0.882 and 0.746 for the CNN's
#: own per-frame arg-max (unweighted head: 0.765 and 0.865)
PARTIAL_WEIGHT: tuple[float, float, float] = (1.0, 4.0, 1.0)


class TemporalSlip:
    """Causal slip state over the frames of a contact from the CNN slip model's outputs."""

    def __init__(
        self, model: SlipGRU, weights: tuple[float, float, float] = PARTIAL_WEIGHT
    ) -> None:
        self.model = model.expect(CNN_SLIP_FEATURES)
        self.weights = weights
        self._filter = model.filter(weights)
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


class _Recorder:
    """Stands in for :class:`TemporalSlip` while collecting: keeps each frame's features."""

    def __init__(self) -> None:
        self.rows: list[tuple[np.ndarray, int]] = []
        self.contacts = 0
        self._prev: np.ndarray | None = None
        self._frames = 0
        self._recorded = False

    def reset(self) -> None:
        if self._recorded:
            self.contacts += 1
            self._recorded = False
        self._prev = None
        self._frames = 0

    def step(self, contact: ContactEstimate, p: np.ndarray) -> tuple[int, np.ndarray]:
        self.rows.append((temporal_features(p, contact, self._prev, self._frames), self.contacts))
        self._prev = np.asarray(contact.centroid_px, np.float64)
        self._frames += 1
        self._recorded = True
        q = np.asarray(p, np.float64).copy()
        q[0] = 0.0
        return int(np.argmax(q)), q


def _collect_seed(
    seed: int, n: int, contact_path: str | None = None, slip_path: str | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    import torch

    from tacdex.perception.cnn.augment import harden_frames
    from tacdex.perception.cnn.estimator import CNNEstimator
    from tacdex.perception.evaluation import render_case
    from tacdex.perception.scenarios import sample_cases

    torch.set_num_threads(1)
    est = CNNEstimator(contact_path, slip_path, temporal=False)
    xs: list[np.ndarray] = []
    ys: list[int] = []
    ids: list[int] = []
    offset = 0
    for i, case in enumerate(sample_cases(seed, n)):
        frames = render_case(case)
        radius_px = case.sensor.marker_radius_mm / frames[0].mm_per_px
        hard = harden_frames(frames, radius_px, np.random.default_rng([seed, i, 77]))
        for episode in (frames, hard):
            rec = _Recorder()
            est.reset()
            est._temporal = rec  # record instead of deciding
            for f in episode:
                before = len(rec.rows)
                est.estimate(f)
                if len(rec.rows) > before and f.slip_state > 0:
                    x, c = rec.rows[-1]
                    xs.append(x)
                    ys.append(int(f.slip_state))
                    ids.append(offset + c)
            offset += rec.contacts + 1
    x = np.array(xs).reshape(-1, len(CNN_SLIP_FEATURES))
    return x, np.array(ys, np.int64), np.array(ids, np.int64), offset


def collect(
    seeds: list[int],
    n: int = 20,
    workers: int = 1,
    contact_path: str | None = None,
    slip_path: str | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Temporal features (N x F), true slip states (N,) and contact numbers (N,) of the
    contact frames of ``n`` episodes per seed, each as rendered and under ``--hard``, with
    the CNN checkpoints given (default: the shipped ones)."""
    from tacdex.perception.slip_fit import collect_seeds

    args = [(s, n, contact_path, slip_path) for s in seeds]
    return collect_seeds(_collect_seed, args, workers)


def main(argv: list[str] | None = None) -> int:
    from tacdex.perception.cnn.estimator import TEMPORAL_PATH
    from tacdex.perception.slip_fit import checked_seeds, fit_gru, sequence_accuracy

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-129", help="scenario seeds, e.g. 100-129")
    ap.add_argument("--n", type=int, default=20, help="episodes per seed")
    ap.add_argument("--workers", type=int, default=2, help="processes rendering the seeds")
    ap.add_argument("--hidden", type=int, default=16, help="hidden units")
    ap.add_argument("--iterations", type=int, default=800, help="Adam steps")
    ap.add_argument("--seed", type=int, default=0, help="initialisation and batch seed")
    ap.add_argument("--contact", default=None, help="contact checkpoint (default: shipped)")
    ap.add_argument("--slip", default=None, help="slip checkpoint (default: shipped)")
    ap.add_argument("--out", default=str(TEMPORAL_PATH), help="output npz")
    args = ap.parse_args(argv)
    seeds = checked_seeds(ap, args)
    x, y, contacts = collect(seeds, args.n, args.workers, args.contact, args.slip)
    model = fit_gru(
        x, y, contacts, args.hidden, args.iterations, args.seed, features=CNN_SLIP_FEATURES
    )
    model.save(args.out)
    accuracy = sequence_accuracy(model, x, y, contacts)
    print(json.dumps({"frames": len(y), "train_accuracy": accuracy, "out": args.out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
