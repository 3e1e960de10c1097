"""Fit the contact model's shape output: a point (sphere) or a patch (face) contact.

    python -m tacdex.perception.cnn.shape_fit --seeds 100-129 --out contact.pt

The contact model's type logits were trained on labels by area (a contact that is not a
line is a point under ``POINT_MAX_AREA_MM2``), so a sphere pressed in reads as a patch. This
script renders the ``tacdex eval`` scenarios of those seeds (disjoint from the reported
ones) whose object is a sphere or a face-on box, each episode as rendered and under the
``--hard`` corruption, runs the frozen contact model (default: the shipped checkpoint) on
every frame in contact that is not a line, and fits an L2-regularised logistic regression
on its last hidden layer (:meth:`~tacdex.perception.cnn.models.ContactCNN.hidden`): sphere
(point) against face (patch). The fitted row is appended to the head's output layer
(``ContactCNN(shape=1)``), so every other output of the model stays as it was, bit for bit
(about 3 min on two cores). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

#: one seed's frames as :func:`tacdex.perception.slip_fit.collect_seeds` joins them:
#: hidden-layer features, labels (1 = point, 0 = patch), contact numbers (unused: zeros),
#: their count (0) and the looks (0 as rendered, 1 under ``--hard``)
Collected = tuple[np.ndarray, np.ndarray, np.ndarray, int, np.ndarray]


def _is_candidate(case) -> bool:
    """A sphere or a face-on box: the scenarios whose contacts are points or patches."""
    sc = case.scenario
    return sc.object == "sphere" or (sc.object == "box" and sc.rpy_rad[0] == 0.0)


def _collect_seed(seed: int, n: int, contact_path: str | None) -> Collected:
    """Hidden features (N, hidden) and labels of the non-line contact frames of seed's
    spheres and face-on boxes (see :data:`Collected`)."""
    import torch

    from tacdex.perception.cnn.augment import harden_frames
    from tacdex.perception.cnn.estimator import CNNEstimator
    from tacdex.perception.evaluation import true_contact_type
    from tacdex.perception.scenarios import render_case, sample_cases

    torch.set_num_threads(1)
    est = CNNEstimator(contact_path, temporal=False)
    model = est.contact_model
    feats: list[np.ndarray] = []
    labels: list[int] = []
    looks: list[int] = []
    for i, case in enumerate(sample_cases(seed, n)):
        if not _is_candidate(case):
            continue
        frames = render_case(case)
        radius_px = case.sensor.marker_radius_mm / frames[0].mm_per_px
        hard = harden_frames(frames, radius_px, np.random.default_rng([seed, i, 78]))
        tip = case.scenario.object == "sphere"
        for look, episode in enumerate((frames, hard)):
            # the eval's own truth: point or patch, the frames in contact that are not lines
            types = ((f, true_contact_type(f, tip)) for f in episode)
            kept = [(f, t) for f, t in types if t in ("point", "patch")]
            if not kept:
                continue
            x = np.stack([est.contact_inputs(f.rgb, f.rgb_ref) for f, _ in kept])
            with torch.no_grad():
                feats.append(model.hidden(torch.from_numpy(x)).double().numpy())
            labels += [int(t == "point") for _, t in kept]
            looks += [look] * len(kept)
    width = int(model.config["hidden"])
    h = np.concatenate(feats) if feats else np.zeros((0, width))
    y = np.array(labels, np.int64)
    return h, y, np.zeros(len(y), np.int64), 0, np.array(looks, np.int64)


def fit_logistic(
    h: np.ndarray, y: np.ndarray, l2: float = 1e-2, iterations: int = 300
) -> tuple[np.ndarray, float]:
    """Weights ``w`` (F,) and bias ``b`` of ``logit = h @ w + b`` for labels ``y`` in {0, 1}.

    Minimises the mean cross-entropy plus ``l2 * |w_s|^2`` over the standardised features
    (each column's mean removed, divided by its standard deviation; the fit is then folded
    back onto the raw features), by L-BFGS in float64.
    """
    import torch

    from tacdex.errors import ConfigError

    if len(h) == 0 or len(np.unique(y)) < 2:
        raise ConfigError("labels", np.unique(y).tolist(), "frames of both classes")
    if not (math.isfinite(l2) and l2 >= 0):
        raise ConfigError("l2", l2, "a number >= 0")
    h = np.asarray(h, np.float64)
    mu, sd = h.mean(axis=0), h.std(axis=0) + 1e-6
    X = torch.from_numpy((h - mu) / sd)
    Y = torch.from_numpy(y.astype(np.float64))
    w = torch.zeros(h.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS(
        [w, b],
        max_iter=iterations,
        tolerance_grad=1e-10,
        tolerance_change=1e-14,
        line_search_fn="strong_wolfe",
    )

    def closure() -> torch.Tensor:
        opt.zero_grad()
        z = X @ w + b
        loss = torch.nn.functional.binary_cross_entropy_with_logits(z, Y) + l2 * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    ws = w.detach().numpy()
    return ws / sd, float(b.detach()) - float(np.sum(mu * ws / sd))


def with_shape_row(model, w: np.ndarray, b: float):
    """A copy of contact ``model`` with the shape output ``h @ w + b`` as one more row (any
    shape row it had replaced); every other output equals ``model``'s."""
    import torch

    from tacdex.perception.cnn.layout import CONTACT_OUTPUTS
    from tacdex.perception.cnn.models import ContactCNN

    cfg = {k: v for k, v in model.config.items() if k != "shape"}
    out = ContactCNN(**cfg, shape=1)
    state = {k: v.clone() for k, v in model.state_dict().items()}
    last = state["head.3.weight"][:CONTACT_OUTPUTS]
    row = torch.as_tensor(w, dtype=last.dtype)[None]
    state["head.3.weight"] = torch.cat([last, row])
    bias = state["head.3.bias"][:CONTACT_OUTPUTS]
    state["head.3.bias"] = torch.cat([bias, torch.tensor([b], dtype=bias.dtype)])
    out.load_state_dict(state, strict=True)
    return out.eval()


def _accuracy(z: np.ndarray, y: np.ndarray) -> float | None:
    return float(np.mean((z > 0) == (y == 1))) if len(y) else None


def main(argv: list[str] | None = None) -> int:
    """``python -m tacdex.perception.cnn.shape_fit``: fit the shape row; prints JSON."""
    from tacdex.errors import ConfigError, InputError
    from tacdex.perception.cnn.checkpoint import load_checkpoint, save_checkpoint
    from tacdex.perception.cnn.estimator import SHIPPED
    from tacdex.perception.slip_fit import checked_seeds, collect_seeds

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-129", help="scenario seeds, e.g. 100-129")
    ap.add_argument("--n", type=int, default=20, help="episodes drawn per seed")
    ap.add_argument("--workers", type=int, default=2, help="processes rendering the seeds")
    ap.add_argument("--l2", type=float, default=1e-2, help="weight penalty (standardised)")
    ap.add_argument("--contact", default=None, help="contact checkpoint (default: shipped)")
    ap.add_argument("--out", default=str(SHIPPED["contact"]), help="output checkpoint")
    args = ap.parse_args(argv)
    seeds = checked_seeds(ap, args)
    if not (math.isfinite(args.l2) and args.l2 >= 0):
        ap.error(f"--l2 must be a number >= 0, got {args.l2}")
    try:  # a missing file or a checkpoint of the other kind ends here, before any render
        model, meta = load_checkpoint(args.contact or SHIPPED["contact"], "contact")
    except InputError as exc:
        ap.error(str(exc))
    args_seeds = [(s, args.n, args.contact) for s in seeds]
    h, y, _, look = collect_seeds(_collect_seed, args_seeds, args.workers)
    try:
        w, b = fit_logistic(h, y, args.l2)
    except ConfigError as exc:  # no sphere or no face among the seeds' episodes
        ap.error(f"{exc}; give more seeds or episodes (--seeds, --n)")
    z = h @ w + b
    fit = {
        "seeds": args.seeds,
        "n": args.n,
        "l2": args.l2,
        "frames": {"point": int((y == 1).sum()), "patch": int((y == 0).sum())},
        "train_accuracy": {
            "as_rendered": _accuracy(z[look == 0], y[look == 0]),
            "hard": _accuracy(z[look == 1], y[look == 1]),
        },
    }
    own = ("format", "version", "kind", "config", "input")  # what save_checkpoint writes
    extra = {k: v for k, v in meta.items() if k not in own}
    save_checkpoint(with_shape_row(model, w, b), args.out, extra={**extra, "shape_fit": fit})
    print(json.dumps({**fit, "out": str(Path(args.out))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
