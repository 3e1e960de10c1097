"""Sweep of the CNN's presence threshold on development seeds; prints JSON.

For each seed, runs the ``tacdex eval`` suite with the CNN estimator as rendered at every
``--clean`` threshold and under ``--hard`` at every ``--noisy`` threshold (one threshold at
every noise level, ``CNNEstimator(presence_logits=(t, t))``), and once each with the
shipped rule (:data:`~tacdex.perception.cnn.estimator.PRESENCE_LOGITS`, which follows the
frame's noise). Reports, per threshold and averaged over the seeds, the slip accuracy, the
share of the clear frames called contact, the share of gross-slip events flagged early,
the line detection rate, and the summed count of stick frames called no contact.

    python benchmarks/cnn_presence.py [--seeds 2000-2005] [--n 12] [--workers 2] \
        [--clean=-1,-0.6,-0.3,0] [--noisy 0,0.5,1,1.5] [--head H.npz]

Choose on development seeds; the reported ones (0, 1, 2, 1000) are for figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from tacdex.argtypes import floats
from tacdex.perception.slip_fit import parse_seeds

#: the figures averaged over seeds (the stick-as-none count is summed)
MEANS = ("slip_accuracy", "false_contact_rate", "flagged_early", "line_detection_rate")


def _score(
    seed: int, n: int, hard: bool, logits: tuple[float, float] | None, head: str | None
) -> dict:
    import torch

    from tacdex.perception.cnn.estimator import PRESENCE_LOGITS, CNNEstimator
    from tacdex.perception.evaluation import evaluate

    torch.set_num_threads(1)
    est = CNNEstimator(presence_logits=logits or PRESENCE_LOGITS, temporal=head or True)
    r = evaluate(seed=seed, n=n, estimator=est, hard=hard)
    conf = r["slip_confusion"]["rows_truth_cols_estimate"]
    return {
        "slip_accuracy": r["slip_accuracy"],
        "false_contact_rate": r["no_contact"]["false_contact_rate"],
        "flagged_early": r["slip_lead_ms"]["fraction_detected_before_gross"],
        "line_detection_rate": r["line_detection_rate"],
        "stick_as_none": conf[1][0],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="2000-2005", help="eval seeds, A-B or A,B,...")
    ap.add_argument("--n", type=int, default=12, help="episodes per seed")
    ap.add_argument("--workers", type=int, default=2, help="processes")
    ap.add_argument(
        "--clean",
        type=floats(name="--clean"),
        default=(-1.0, -0.6, -0.3, 0.0),
        help="presence thresholds tried as rendered",
    )
    ap.add_argument(
        "--noisy",
        type=floats(name="--noisy"),
        default=(0.0, 0.5, 1.0, 1.5),
        help="presence thresholds tried under --hard",
    )
    ap.add_argument("--head", default=None, help="temporal head .npz (default: shipped)")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    runs = [(False, t) for t in args.clean] + [(True, t) for t in args.noisy]
    runs += [(False, None), (True, None)]  # the shipped rule
    jobs = [(s, hard, t) for hard, t in runs for s in seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        futures = [
            pool.submit(_score, s, args.n, hard, None if t is None else (t, t), args.head)
            for s, hard, t in jobs
        ]
        scores = [f.result() for f in futures]
    out: dict[str, object] = {"seeds": args.seeds, "n": args.n, "runs": []}
    for hard, t in runs:
        rows = [sc for (s, h, tt), sc in zip(jobs, scores, strict=True) if (h, tt) == (hard, t)]
        entry: dict[str, object] = {
            "hard": hard,
            "threshold": "shipped rule" if t is None else t,
            **{k: float(np.mean([r[k] for r in rows])) for k in MEANS},
            "stick_as_none": int(sum(r["stick_as_none"] for r in rows)),
            "per_seed_slip_accuracy": [r["slip_accuracy"] for r in rows],
        }
        out["runs"].append(entry)
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
