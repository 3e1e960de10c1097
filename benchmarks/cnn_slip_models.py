"""A/B of CNN slip checkpoints: the shipped slip model against a candidate; prints JSON.

For each model (the shipped ``slip.pt`` with its temporal head, and ``--slip`` with the head
``--head``), runs the ``tacdex eval`` suite with the CNN estimator on the given seeds, as
rendered and under ``--hard``, and reports the slip accuracy, the share of gross-slip
events flagged early and the confusion matrix; with ``--data`` (the training dataset) also
the models' validation metrics on the split ``tacdex train`` held out (``--seed`` of the
training, default 0), each model alone (no temporal head). For a marker-flow candidate
(``train slip --marker-flow``) also the flow channels it reads, by true state: the median
over clips of the largest one-frame marker rate and displacement, on the eval clips and on
the validation clips (how far the eval's motions lie from the training's).

    python benchmarks/cnn_slip_models.py --slip SLIP.pt --head HEAD.npz \
        [--seeds 1000] [--n 12] [--data data/cnn_train]

Choose models on development seeds; the reported ones (0, 1, 2, 1000) are for figures.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from tacdex.perception.cnn.checkpoint import load_checkpoint
from tacdex.perception.cnn.estimator import SHIPPED, TEMPORAL_PATH, CNNEstimator
from tacdex.perception.cnn.preprocess import SLIP_FLOW_INPUT_CHANNELS, SLIP_IMAGE_CHANNELS
from tacdex.perception.evaluation import evaluate
from tacdex.perception.slip_fit import parse_seeds


def _validation_samples(data: str, seed: int, flow: bool):
    """The clean slip samples of the validation episodes ``tacdex train`` held out."""
    from tacdex.perception.cnn.data import DatasetEpisodes, EpisodeSamples
    from tacdex.perception.cnn.train import TrainConfig, count_episodes, split_episodes

    _, val = split_episodes(count_episodes(data), TrainConfig().val_fraction, seed)
    episodes = DatasetEpisodes(data, indices=val)
    return EpisodeSamples(episodes, val, "slip", seed + 1, None, flow=flow)


def validation(path: str, data: str, seed: int) -> dict[str, object]:
    """A slip checkpoint alone on the validation episodes ``tacdex train`` held out."""
    from tacdex.perception.cnn.train import _evaluate

    model, _ = load_checkpoint(path, "slip")
    samples = _validation_samples(data, seed, model.flow)
    total, count, metrics = _evaluate(model, samples, "slip")
    return {"loss": total / max(count, 1), **metrics}


def _flow_summary(clips: list[np.ndarray], states: list[int]) -> dict[str, dict[str, float]]:
    """Per true state: the median over clips of the largest marker rate over one frame and
    of the largest displacement in the clip's flow channels (channel units)."""
    k = SLIP_IMAGE_CHANNELS
    out = {}
    for s, name in ((1, "stick"), (2, "partial"), (3, "gross")):
        sel = [c for c, y in zip(clips, states, strict=True) if y == s]
        if not sel or sel[0].shape[0] != SLIP_FLOW_INPUT_CHANNELS:
            continue
        x = np.stack(sel)
        rate = np.hypot(x[:, k + 2], x[:, k + 3]).reshape(len(x), -1).max(axis=1)
        disp = np.hypot(x[:, k], x[:, k + 1]).reshape(len(x), -1).max(axis=1)
        out[name] = {
            "clips": len(x),
            "rate1_max_median": float(np.median(rate)),
            "disp_max_median": float(np.median(disp)),
        }
    return out


def flow_statistics(path: str, seeds: list[int], n: int, data: str | None, seed: int) -> dict:
    """The flow channels a marker-flow slip model reads: validation clips of the training
    dataset (``data``) against the eval suite's clips (as rendered), by true state."""
    from tacdex.perception.cnn.preprocess import slip_input
    from tacdex.perception.scenarios import render_case, sample_cases

    est = CNNEstimator(slip_path=path, temporal=False)
    clips, states = [], []
    for s in seeds:
        for case in sample_cases(s, n):
            est.reset()
            for f in render_case(case):
                e = est.estimate(f)
                if e.contact.contact:
                    clips.append(slip_input(list(est._hist)))
                    states.append(int(f.slip_state))
    out = {"eval": _flow_summary(clips, states)}
    if data:
        samples = _validation_samples(data, seed, flow=True)
        clips, states = [], []
        for i in range(len(samples)):
            b = samples[i]
            keep = b["y"].numpy() > 0
            clips += list(b["x"].numpy()[keep])
            states += [int(y) for y in b["y"].numpy()[keep]]
        out["validation"] = _flow_summary(clips, states)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slip", required=True, help="candidate slip checkpoint")
    ap.add_argument("--head", required=True, help="its temporal head (slip_temporal_fit)")
    ap.add_argument("--seeds", default="1000", help="eval seeds, A-B or A,B,...")
    ap.add_argument("--n", type=int, default=12, help="episodes per seed")
    ap.add_argument("--data", default=None, help="training dataset: validation metrics too")
    ap.add_argument("--seed", type=int, default=0, help="the training's seed (its split)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    models = {
        "shipped": (str(SHIPPED["slip"]), str(TEMPORAL_PATH)),
        "candidate": (args.slip, args.head),
    }
    out: dict[str, object] = {"seeds": args.seeds, "n": args.n}
    for name, (slip, head) in models.items():
        res: dict[str, object] = {"slip": slip, "head": head}
        for seed in parse_seeds(args.seeds):
            for hard in (False, True):
                est = CNNEstimator(slip_path=slip, temporal=head)
                r = evaluate(seed=seed, n=args.n, estimator=est, hard=hard)
                res[f"seed{seed}{'_hard' if hard else ''}"] = {
                    "slip_accuracy": r["slip_accuracy"],
                    "fraction_detected_before_gross": r["slip_lead_ms"][
                        "fraction_detected_before_gross"
                    ],
                    "slip_confusion": r["slip_confusion"]["rows_truth_cols_estimate"],
                    "latency_ms_median": {k: v["median"] for k, v in r["latency_ms"].items()},
                }
        if args.data:
            res["validation"] = validation(slip, args.data, args.seed)
        if name == "candidate" and load_checkpoint(slip, "slip")[0].flow:
            res["flow_channels"] = flow_statistics(
                slip, parse_seeds(args.seeds), args.n, args.data, args.seed
            )
        out[name] = res
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
