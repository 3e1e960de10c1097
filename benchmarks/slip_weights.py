"""How much does the slip network's decision rule leave on the table? Prints one JSON object.

Runs the OpenCV estimator with the shipped slip network (``--network frame`` or ``markers``)
over the ``tacdex eval`` episodes of the given seeds (20 each) and records, per frame, the
true state, the reported state and the network's probabilities p(stick, partial, gross).
The GRU's hidden state does not depend on its decision, so every decision rule
``argmax(w * p)`` (with the filter's rule that gross slip straight after stick is reported as
partial) can be replayed on the recorded probabilities. It sweeps the partial and gross
weights over a grid (stick fixed at 1) and prints the per-frame accuracy of the shipped rule
(w = 1, 1, 1; replayed, and as reported) and of the best weights on the grid. A gain near
zero means the network is calibrated, and the evidence, not the rule, limits the accuracy.

Choose weights on development seeds (the default, 300-304), never on the seeds a figure is
reported for.

Usage: python benchmarks/slip_weights.py [--network frame|markers] [--seeds 300-304]
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np

from tacdex.perception.cnn import load_estimator
from tacdex.perception.evaluation import slip_event
from tacdex.perception.scenarios import render_case, sample_cases
from tacdex.perception.slip_fit import parse_seeds
from tacdex.perception.slip_sequence import decide

GRID_PARTIAL = (0.7, 0.85, 1.0, 1.2, 1.4, 1.7, 2.0, 2.5)
GRID_GROSS = (0.7, 0.85, 1.0, 1.2, 1.5)


def record_episodes(est, episodes) -> dict[str, np.ndarray]:
    """Run ``est`` over ``episodes`` (frame lists, each after a reset); per frame: episode
    number, true state, reported state, the classifier's p(stick, partial, gross) (NaN
    where it gave none)."""
    ep, truth, shown, probs = [], [], [], []
    for k, frames in enumerate(episodes):
        est.reset()
        for frame in frames:
            e = est.estimate(frame)
            p = e.slip.probabilities
            ep.append(k)
            truth.append(int(frame.slip_state))
            shown.append(int(e.slip.state))
            probs.append((np.nan,) * 3 if p is None else p)
    return {
        "episode": np.array(ep),
        "truth": np.array(truth),
        "shown": np.array(shown),
        "p": np.array(probs, np.float64),
    }


def record(network: str, seeds: list[int], episodes: int) -> dict[str, np.ndarray]:
    """:func:`record_episodes` of the OpenCV estimator with slip network ``network`` over
    the ``tacdex eval`` episodes of ``seeds``."""
    cases = (case for seed in seeds for case in sample_cases(seed, episodes))
    return record_episodes(load_estimator("opencv", network), (render_case(c) for c in cases))


def replay(
    rec: dict[str, np.ndarray], weights: np.ndarray, slipping_weights: np.ndarray | None = None
) -> np.ndarray:
    """The states :func:`~tacdex.perception.slip_sequence.decide` would report with
    ``weights`` (and ``slipping_weights`` once slipping; no contact stays none)."""
    out = rec["shown"].copy()
    prev, last_ep = 1, None
    for i, (ep, p) in enumerate(zip(rec["episode"], rec["p"], strict=True)):
        if ep != last_ep:
            prev, last_ep = 1, ep
        if rec["shown"][i] == 0 or not np.all(np.isfinite(p)):
            prev = 1  # contact lost: the filter starts over
            continue
        out[i] = prev = decide(p, weights, prev, slipping_weights)[0]
    return out


def flagged_early(rec: dict[str, np.ndarray], states: np.ndarray) -> tuple[float, int]:
    """Share of the episodes with gross slip whose ``states`` call partial slip before the
    true onset of gross slip (``tacdex eval``'s ``fraction_detected_before_gross``), and
    their number."""
    events = early = 0
    for ep in np.unique(rec["episode"]):
        m = rec["episode"] == ep
        event = slip_event(rec["truth"][m], states[m])
        if event is not None:
            events += 1
            early += event.early
    return (early / events if events else float("nan")), events


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", choices=("frame", "markers"), default="frame")
    ap.add_argument("--seeds", default="300-304", help="seed range A-B or list A,B,...")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per seed")
    args = ap.parse_args()
    seeds = parse_seeds(args.seeds)
    rec = record(args.network, seeds, args.episodes)
    truth = rec["truth"]
    shipped = replay(rec, np.ones(3))
    grid = []
    for wp, wg in itertools.product(GRID_PARTIAL, GRID_GROSS):
        acc = float((replay(rec, np.array([1.0, wp, wg])) == truth).mean())
        grid.append({"partial": wp, "gross": wg, "accuracy": acc})
    best = max(grid, key=lambda g: g["accuracy"])
    print(
        json.dumps(
            {
                "network": args.network,
                "seeds": seeds,
                "frames": len(truth),
                "accuracy_reported": float((rec["shown"] == truth).mean()),
                "accuracy_replayed_shipped_rule": float((shipped == truth).mean()),
                "best_on_grid": best,
                "gain": best["accuracy"] - float((shipped == truth).mean()),
            }
        )
    )


if __name__ == "__main__":
    main()
