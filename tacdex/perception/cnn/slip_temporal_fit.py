"""Fit the CNN path's temporal slip head (:mod:`tacdex.perception.cnn.slip_temporal`).

    python -m tacdex.perception.cnn.slip_temporal_fit --seeds 100-129

renders the ``tacdex eval`` scenarios of those seeds (disjoint from the reported ones), each
episode as rendered and under the ``--hard`` corruption, runs the CNNs (default: the shipped
checkpoints) on every frame (images, reference and scale only), records the head's
per-frame inputs and fits the GRU on the true slip states (about 5 min on two cores;
``benchmarks/train_shipped_cnn.sh`` runs it after training the CNNs); prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from tacdex.perception.cnn.slip_temporal import CNN_SLIP_FEATURES, temporal_features
from tacdex.perception.contact import ContactEstimate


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
    from tacdex.perception.scenarios import render_case, sample_cases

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
    """``python -m tacdex.perception.cnn.slip_temporal_fit``: fit the head; prints JSON."""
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
