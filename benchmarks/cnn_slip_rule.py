"""The CNN path's slip decision rule, replayed on the temporal head's outputs; prints JSON.

Runs the CNN estimator (shipped weights, temporal slip head on) over the ``tacdex eval``
episodes of the given development seeds, each as rendered and under the ``--hard``
corruption, and records per frame the true state, the reported state and the head's
p(stick, partial, gross) before its decision rule. The head's hidden state does not depend
on its decisions, so every rule can be replayed on the recording
(:func:`slip_weights.replay`): the partial-slip weight while the contact is reported as
sticking (``PARTIAL_WEIGHT``, which buys the early flag of incipient slip) and the weights
once it slips (``SLIPPING_WEIGHT``). For each rule it prints the per-frame accuracy (all
frames) and the share of the gross-slip events flagged as partial slip before their onset.

Choose on development seeds (the default, 122-129: those ``PARTIAL_WEIGHT`` was chosen on),
never on the seeds a figure is reported for.

``--slip`` and ``--head`` replay a retrained slip checkpoint and its temporal head instead
of the shipped ones (a new model needs its rule chosen again).

Usage: python benchmarks/cnn_slip_rule.py [--seeds 122-129] [--episodes 20]
    [--slip SLIP.pt --head HEAD.npz]
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np
from slip_weights import flagged_early, record_episodes, replay

from tacdex.perception.cnn.augment import harden_eval_episode
from tacdex.perception.cnn.estimator import CNNEstimator
from tacdex.perception.cnn.slip_temporal import PARTIAL_WEIGHT, SLIPPING_WEIGHT
from tacdex.perception.scenarios import render_case, sample_cases
from tacdex.perception.slip_fit import parse_seeds

FROM_STICK = (1.0, 2.0, 3.0, 4.0, 6.0)  # the partial weight while sticking
SLIPPING = (
    None,
    (1.0, 0.5, 1.0),
    (1.0, 1.0, 1.0),
    (1.0, 2.0, 1.0),
    (1.0, 1.0, 1.5),
    # stick down-weighted once slipping (partial and gross alike): hysteresis, no
    # flip-flop between stick and partial while p(partial) / p(stick) sits between the
    # entry and exit ratios
    (1.0, 2.0, 2.0),
    (1.0, 4.0, 4.0),
    (1.0, 6.0, 6.0),
)


def record(
    seeds: list[int], episodes: int, slip: str | None = None, head: str | None = None
) -> dict[str, np.ndarray]:
    """Per frame: episode number, true state, reported state, the head's p(stick, partial,
    gross), over every episode as rendered and then under ``--hard`` (``slip`` / ``head``:
    other checkpoints than the shipped ones)."""
    import torch

    torch.set_num_threads(1)

    def both_looks():
        for seed in seeds:
            for i, case in enumerate(sample_cases(seed, episodes)):
                frames = render_case(case)
                yield frames
                yield harden_eval_episode(case, seed, i, frames)[0]

    return record_episodes(CNNEstimator(slip_path=slip, temporal=head or True), both_looks())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="122-129", help="seed range A-B or list A,B,...")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per seed")
    ap.add_argument("--slip", default=None, help="slip checkpoint (default: the shipped one)")
    ap.add_argument("--head", default=None, help="its temporal head (default: the shipped one)")
    args = ap.parse_args()
    if (args.slip is None) != (args.head is None):
        ap.error("--slip and --head go together (a head is fitted to one slip model)")
    seeds = parse_seeds(args.seeds)
    rec = record(seeds, args.episodes, args.slip, args.head)
    truth = rec["truth"]
    rules = []
    for wp, slipping in itertools.product(FROM_STICK, SLIPPING):
        w = np.array([1.0, wp, 1.0])
        states = replay(rec, w, None if slipping is None else np.array(slipping))
        flag, _ = flagged_early(rec, states)
        rules.append(
            {
                "partial_weight_while_sticking": wp,
                "weights_once_slipping": "the same" if slipping is None else list(slipping),
                "accuracy": float((states == truth).mean()),
                "flagged_before_gross": flag,
            }
        )
    shipped = replay(rec, np.array(PARTIAL_WEIGHT), np.array(SLIPPING_WEIGHT))
    print(
        json.dumps(
            {
                "seeds": seeds,
                "frames": len(truth),
                "gross_events": flagged_early(rec, shipped)[1],
                "shipped": {
                    "partial_weight": list(PARTIAL_WEIGHT),
                    "slipping_weights": list(SLIPPING_WEIGHT),
                    "accuracy_reported": float((rec["shown"] == truth).mean()),
                    "accuracy_replayed": float((shipped == truth).mean()),
                    "flagged_before_gross": flagged_early(rec, shipped)[0],
                },
                "rules": rules,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
