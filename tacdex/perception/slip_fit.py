"""Fit the slip classifier of :mod:`tacdex.perception.slip_learned` on simulated episodes.

Renders the held-out-style scenarios of :func:`tacdex.perception.scenarios.sample_cases`
for the given seeds (keep them disjoint from the seeds ``tacdex eval`` reports), runs the
OpenCV estimator on every frame exactly as at run time (only images, reference and
``mm_per_px``), records each contact frame's slip features with the simulator's true slip
state, and fits a multinomial logistic model (L2-regularised, L-BFGS).

    python -m tacdex.perception.slip_fit --seeds 100-125 --out tacdex/perception/slip_model.npz

The shipped model was made with exactly that command.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.slip_learned import MODEL_PATH, SlipModel, expand


class _Recorder:
    """Stands in for the filter while fitting: keeps each frame's features, says stick."""

    def __init__(self) -> None:
        self.last: np.ndarray | None = None

    def reset(self) -> None:
        self.last = None

    def update(self, x: np.ndarray) -> tuple[int, float, np.ndarray]:
        self.last = np.array(x, np.float64)
        return 1, 1.0, np.array([1.0, 0.0, 0.0])


def collect(
    seeds: list[int], n: int = 20, frames: int = 30, approach_frames: int = 6
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N x F), true slip states (N,) and episode numbers (N,) of contact frames."""
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.evaluation import render_case
    from tacdex.perception.scenarios import sample_cases

    xs: list[np.ndarray] = []
    ys: list[int] = []
    eps: list[int] = []
    episode = 0
    for seed in seeds:
        for case in sample_cases(seed, n, frames, approach_frames):
            est = OpenCVEstimator()
            rec = _Recorder()
            est.slip.use_filter(rec)
            est.reset()
            for f in render_case(case):
                rec.last = None
                est.estimate(f)
                if rec.last is not None and f.slip_state > 0:
                    xs.append(rec.last)
                    ys.append(int(f.slip_state))
                    eps.append(episode)
            episode += 1
    return np.array(xs), np.array(ys, np.int64), np.array(eps, np.int64)


def fit(
    x: np.ndarray, y: np.ndarray, lam: float = 1e-4, stay: float = 0.7, stick_belief: float = 0.6
) -> SlipModel:
    """Multinomial logistic fit of states ``y`` (1 stick, 2 partial, 3 gross) on features.

    ``stay`` and ``stick_belief`` set the forward filter (:class:`SlipModel`). The defaults
    were chosen on seeds 118-125 with the model fitted on seeds 100-117, over lam in
    {1e-3, 1e-4} x stay and stick_belief in {0.5, ..., 0.9}: per-frame accuracy 0.886 with
    partial slip flagged before gross slip in 93 % of the 103 events (the previous
    1e-3 / 0.7 / 0.8: 0.865 and 96 %; the most accurate, stick_belief 0.5: 0.890 and 92 %).
    """
    from scipy.optimize import minimize

    if len(x) == 0 or x.shape[0] != y.shape[0]:
        raise ConfigError("features", x.shape, "one row per state, at least one")
    z = expand(x)
    mean, std = z.mean(axis=0), z.std(axis=0) + 1e-9
    zb = np.hstack([(z - mean) / std, np.ones((len(z), 1))])
    onehot = np.eye(3)[y - 1]
    n, d = zb.shape

    def loss_grad(w: np.ndarray) -> tuple[float, np.ndarray]:
        wm = w.reshape(d, 3)
        s = zb @ wm
        s -= s.max(axis=1, keepdims=True)
        e = np.exp(s)
        tot = e.sum(axis=1, keepdims=True)
        p = e / tot
        loss = -float(np.sum(onehot * (s - np.log(tot)))) / n + 0.5 * lam * float(
            np.sum(wm[:-1] ** 2)
        )
        g = zb.T @ (p - onehot) / n
        g[:-1] += lam * wm[:-1]
        return loss, g.ravel()

    res = minimize(
        loss_grad, np.zeros(d * 3), jac=True, method="L-BFGS-B", options={"maxiter": 3000}
    )
    prior = np.bincount(y - 1, minlength=3) / len(y)
    return SlipModel(mean, std, res.x.reshape(d, 3), np.maximum(prior, 1e-3), stay, stick_belief)


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-125", help="scenario seeds, e.g. 100-125")
    ap.add_argument("--n", type=int, default=20, help="episodes per seed")
    ap.add_argument("--lam", type=float, default=1e-4, help="L2 weight")
    ap.add_argument("--stay", type=float, default=0.7, help="filter: p(keep state)")
    ap.add_argument("--stick-belief", type=float, default=0.6, help="filter: stick threshold")
    ap.add_argument("--out", default=str(MODEL_PATH))
    args = ap.parse_args(argv)
    x, y, _ = collect(_seeds(args.seeds), args.n)
    model = fit(x, y, args.lam, args.stay, args.stick_belief)
    model.save(args.out)
    pred = model.probabilities(x).argmax(axis=1) + 1
    print(
        json.dumps({"frames": len(y), "train_accuracy": float(np.mean(pred == y)), "out": args.out})
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
