"""Fit the slip classifiers on simulated episodes.

Renders the held-out-style scenarios of :func:`tacdex.perception.scenarios.sample_cases`
for the given seeds (keep them disjoint from the seeds ``tacdex eval`` reports: 0-99), runs
the OpenCV estimator on every frame exactly as at run time (only images, reference and
``mm_per_px``), records each contact frame's slip features
(:func:`~tacdex.perception.slip_learned.frame_features`), its contact markers' rows
(:func:`~tacdex.perception.slip_markers.marker_features`) and the simulator's true slip
state and slipping share, and fits one of:

* ``gru`` (the default, :func:`fit_gru`): the recurrent classifier
  (:class:`~tacdex.perception.slip_sequence.SlipGRU`) over the frame features; Adam on the
  per-frame cross-entropy of whole contacts;
* ``gru-markers`` (:func:`fit_marker_gru`): the same network with a per-marker encoder and
  a slip-share read-out, the squared error of the share added to the loss;
* ``logistic`` (:func:`fit`): the per-frame multinomial logistic model
  (:class:`~tacdex.perception.slip_learned.SlipModel`, L2-regularised, L-BFGS).

    python -m tacdex.perception.slip_fit                     # slip_gru.npz, seeds 100-165
    python -m tacdex.perception.slip_fit --model gru-markers --seeds 100-299 --iterations 3200
                                                             # slip_gru_markers.npz
    python -m tacdex.perception.slip_fit --model logistic --seeds 100-125   # slip_model.npz

``--adaptive-floor`` records the features on the contact regions the estimators compute by
default (the adaptive noise floor); the shipped fits used one floor for the whole image (a
marker network refit with it scored the same: see ``docs/measurements.md``).

The shipped files were made with those commands. The marker network's (twenty-seventh
session, on today's regions) was made by the functions the command runs, not by the command
in one go: :func:`collect_samples` ten seeds at a time over seeds 100-299 (143,461 contact
frames, about 20 min on two cores), joined, then :func:`fit_marker_gru` with 3200
iterations (31 min on one thread of a busy host); the fit depends on the contacts' order,
not on their numbers (two joins numbering them apart gave the same weights, array for
array). On development seeds 300-304 / 305-309 of ``tacdex eval`` (``--n 20``) it scored
0.953 / 0.954 against the network it replaced (seeds 100-165, 1600 steps, fitted before the
seventeenth session): 0.938 / 0.942. The other two were made before the seventeenth session
made the contact stage's reduced grid whole blocks: the regions, and so the features, have
changed a little since, and a refit gives a slightly different network (the frame one
refit: 0.929 against the shipped 0.932 on development seeds 300-304, so the shipped files
stay). The settings were chosen on seeds 118-125 with the rest for fitting (per-frame
accuracy of the network alone, no filter rule): the frame-feature GRU (16 units, 400 steps
of 256 contacts) gave 0.921-0.932 over three initialisation seeds, the logistic model 0.89;
the marker-reading GRU (32 units, encoder 32, 1600 steps of 64 contacts, share weight 1)
0.931-0.944 (rows then in fixed px units, within 10 % of the pitch units shipped, on these
full-resolution frames), but 0.930 without the share loss, and no better with a wider
network (48 units, encoder 64) or a share weight of 3. Fed the simulator's true slipping
share as an extra feature, the frame-feature GRU reaches 0.98 (0.97 with 0.05 of noise on
it): how well the markers tell the share is what limits it. On three times the seeds
(100-299) the marker network gained on the development seeds, the more with twice the steps
(see ``docs/measurements.md``, twenty-seventh session).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.slip_learned import FEATURES, MODEL_PATH, SlipModel, expand
from tacdex.perception.slip_markers import MARKER_FEATURES
from tacdex.perception.slip_sequence import GRU_MARKERS_PATH, GRU_MODEL_PATH, SlipGRU

if TYPE_CHECKING:
    import torch

#: one seed's (features, states, contact numbers, its number of contacts, *further arrays)
SeedPart = tuple


class _Recorder:
    """Stands in for the filter while fitting: keeps each frame's features (and marker rows
    when ``uses_markers``), says stick, and counts the contacts (a reset after a recorded
    frame starts a new one)."""

    def __init__(self, uses_markers: bool = False) -> None:
        self.uses_markers = uses_markers
        self.last: np.ndarray | None = None
        self.rows: np.ndarray | None = None
        self.contacts = 0
        self._recorded = False

    def reset(self) -> None:
        self.last = None
        if self._recorded:
            self.contacts += 1
            self._recorded = False

    def update(
        self, x: np.ndarray, rows: np.ndarray | None = None
    ) -> tuple[int, float, np.ndarray]:
        self.last = np.array(x, np.float64)
        self.rows = rows
        self._recorded = True
        return 1, 1.0, np.array([1.0, 0.0, 0.0])


def true_slip_fraction(contact_mask: np.ndarray, stick_mask: np.ndarray) -> float:
    """The simulator's share of the contact area that slips (0 without contact)."""
    n = int(np.count_nonzero(contact_mask))
    return 0.0 if n == 0 else 1.0 - np.count_nonzero(stick_mask & contact_mask) / n


def _collect_seed(
    seed: int,
    n: int,
    frames: int,
    approach_frames: int,
    markers: bool = False,
    adaptive_floor: bool = False,
) -> SeedPart:
    """One seed's features, states, contact numbers (from 0) and its number of contacts;
    with ``markers`` also the true slipping shares, the frames' marker rows (joined) and
    their counts. ``adaptive_floor`` computes the contact regions as the estimators do by
    default (:attr:`~tacdex.perception.contact.ContactConfig.adaptive_floor`) instead of
    with one noise floor."""
    from tacdex.perception.contact import ContactConfig
    from tacdex.perception.estimator import OpenCVEstimator
    from tacdex.perception.scenarios import render_case, sample_cases
    from tacdex.perception.slip import SlipConfig

    xs: list[np.ndarray] = []
    ys: list[int] = []
    ids: list[int] = []
    shares: list[float] = []
    rows: list[np.ndarray] = []
    offset = 0
    for case in sample_cases(seed, n, frames, approach_frames):
        # no shipped model needed; the shipped networks were fitted on contact regions with
        # one noise floor for the whole image (the estimators' default adaptive floor moves
        # their inputs a little: see the README)
        est = OpenCVEstimator(
            contact=ContactConfig(adaptive_floor=adaptive_floor), slip=SlipConfig(method="rules")
        )
        rec = _Recorder(markers)
        est.slip.use_filter(rec)
        est.reset()
        for f in render_case(case):
            rec.last = None
            est.estimate(f)
            if rec.last is not None and f.slip_state > 0:
                xs.append(rec.last)
                ys.append(int(f.slip_state))
                ids.append(offset + rec.contacts)
                if markers:
                    shares.append(true_slip_fraction(f.contact_mask, f.stick_mask))
                    rows.append(rec.rows)
        offset += rec.contacts + 1
    x = np.array(xs).reshape(-1, len(FEATURES))
    part = (x, np.array(ys, np.int64), np.array(ids, np.int64), offset)
    if not markers:
        return part
    joined = np.concatenate(rows) if rows else np.zeros((0, len(MARKER_FEATURES)), np.float32)
    return (*part, np.array(shares), joined, np.array([len(r) for r in rows], np.int64))


@dataclass
class SlipSamples:
    """Contact frames for fitting a slip classifier that reads the markers.

    Attributes:
        x: N x F frame features; y: (N,) true states 1-3; contacts: (N,) contact numbers.
        fraction: (N,) the simulator's slipping share of the contact area (0-1).
        marker_rows: (sum of the counts) x M marker rows, frame after frame.
        marker_counts: (N,) rows per frame.
    """

    x: np.ndarray
    y: np.ndarray
    contacts: np.ndarray
    fraction: np.ndarray
    marker_rows: np.ndarray
    marker_counts: np.ndarray

    def rows(self) -> list[np.ndarray]:
        """The marker rows of each frame (N arrays of K_i x M)."""
        return np.split(self.marker_rows, np.cumsum(self.marker_counts)[:-1])


def collect_samples(
    seeds: list[int],
    n: int = 20,
    frames: int = 30,
    approach_frames: int = 6,
    workers: int = 1,
    adaptive_floor: bool = False,
) -> SlipSamples:
    """:func:`collect` with every frame's marker rows and true slipping share."""
    args = [(s, n, frames, approach_frames, True, adaptive_floor) for s in seeds]
    return SlipSamples(*collect_seeds(_collect_seed, args, workers))


def collect(
    seeds: list[int],
    n: int = 20,
    frames: int = 30,
    approach_frames: int = 6,
    workers: int = 1,
    adaptive_floor: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N x F), true slip states (N,) and contact numbers (N,) of contact frames.

    A contact is a run of frames between two resets of the slip detector's filter (the
    estimator lost the contact, or a new episode began): the frames a recurrent model
    reads as one sequence. ``workers`` processes render the seeds; the result does not
    depend on their number; ``adaptive_floor`` as in :func:`_collect_seed`."""
    args = [(s, n, frames, approach_frames, False, adaptive_floor) for s in seeds]
    return collect_seeds(_collect_seed, args, workers)


def collect_seeds(
    collect_seed: Callable[..., SeedPart], args: list[tuple], workers: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run ``collect_seed(*a)`` for every ``a`` in ``args`` (in ``workers`` processes when
    > 1; the result does not depend on their number) and join the parts: each returns
    (features, states, contact numbers from 0, its number of contacts, then any further
    per-frame arrays), and the joined contact numbers stay distinct across parts. Returns
    (features, states, contact numbers, the further arrays joined)."""
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            parts = list(pool.map(collect_seed, *zip(*args, strict=True)))
    else:
        parts = [collect_seed(*a) for a in args]
    offsets = np.cumsum([0] + [p[3] for p in parts])
    return (
        np.concatenate([p[0] for p in parts]),
        np.concatenate([p[1] for p in parts]),
        np.concatenate([p[2] + o for p, o in zip(parts, offsets, strict=False)]),
        *(np.concatenate([p[k] for p in parts]) for k in range(4, len(parts[0]))),
    )


def sequence_accuracy(
    model: SlipGRU,
    x: np.ndarray,
    y: np.ndarray,
    contacts: np.ndarray,
    rows: list[np.ndarray] | None = None,
) -> float:
    """Share of frames whose most probable class (the network read contact by contact, no
    filter rule) is the true state ``y`` (1-3); ``rows``: each frame's marker rows, for a
    network that reads them."""
    right = 0
    for r in _contact_runs(contacts):
        p = model.probabilities(x[r], None if rows is None else [rows[i] for i in r])
        right += int(np.sum(p.argmax(axis=1) + 1 == y[r]))
    return right / len(y)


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


def _contact_runs(contacts: np.ndarray) -> list[np.ndarray]:
    """Row indices of each contact (one sequence per contact number, rows in order)."""
    return [np.flatnonzero(contacts == c) for c in np.unique(contacts)]


def _slip_gru(
    features: tuple[str, ...],
    mean: np.ndarray,
    std: np.ndarray,
    inp: torch.nn.Linear,
    gru: torch.nn.GRU,
    w_out: torch.Tensor,
    b_out: torch.Tensor,
    **extra: torch.Tensor,
) -> SlipGRU:
    """A :class:`SlipGRU` from fitted torch modules (input layer ``inp``, one-layer ``gru``),
    the read-out weights ``w_out`` / ``b_out`` and any further named tensors (``extra``), all
    as float64 arrays."""

    def arr(t: torch.Tensor) -> np.ndarray:
        return t.detach().numpy().astype(np.float64)

    return SlipGRU(
        features=features,
        mean=mean,
        std=std,
        w_in=arr(inp.weight),
        b_in=arr(inp.bias),
        w_ih=arr(gru.weight_ih_l0),
        b_ih=arr(gru.bias_ih_l0),
        w_hh=arr(gru.weight_hh_l0),
        b_hh=arr(gru.bias_hh_l0),
        w_out=arr(w_out),
        b_out=arr(b_out),
        **{k: arr(v) for k, v in extra.items()},
    )


def fit_gru(
    x: np.ndarray,
    y: np.ndarray,
    contacts: np.ndarray,
    hidden: int = 16,
    iterations: int = 400,
    seed: int = 0,
    lr: float = 3e-3,
    weight_decay: float = 1e-4,
    batch: int = 256,
    features: tuple[str, ...] = FEATURES,
) -> SlipGRU:
    """Fit the recurrent classifier :class:`~tacdex.perception.slip_sequence.SlipGRU`.

    Each contact (the frames of one ``contacts`` number, in order) is one sequence; Adam
    minimises the per-frame cross-entropy of the states ``y`` (1 stick, 2 partial,
    3 gross) over ``iterations`` mini-batches of ``batch`` contacts drawn with ``seed``.
    ``features`` names the columns of ``x``. Runs on one CPU thread, so the same data and
    seed give the same weights.
    """
    import torch

    if len(x) == 0 or not (x.shape[0] == y.shape[0] == contacts.shape[0]):
        raise ConfigError("features", x.shape, "one row per state and contact number")
    if not (isinstance(hidden, int) and hidden >= 1):
        raise ConfigError("hidden", hidden, "an integer >= 1")
    if len(features) != x.shape[1]:
        raise ConfigError("features", features, f"{x.shape[1]} names, one per column of x")
    mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
    runs = _contact_runs(contacts)
    length = max(len(r) for r in runs)
    xb = np.zeros((len(runs), length, x.shape[1]), np.float32)
    yb = -np.ones((len(runs), length), np.int64)
    for i, r in enumerate(runs):
        xb[i, : len(r)] = (x[r] - mean) / std
        yb[i, : len(r)] = y[r] - 1
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        gen = torch.Generator().manual_seed(seed)
        torch.manual_seed(seed)
        inp = torch.nn.Linear(x.shape[1], hidden, dtype=torch.float64)
        gru = torch.nn.GRU(hidden, hidden, batch_first=True, dtype=torch.float64)
        out = torch.nn.Linear(2 * hidden, 3, dtype=torch.float64)
        params = [*inp.parameters(), *gru.parameters(), *out.parameters()]
        opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
        tx, ty = torch.tensor(xb, dtype=torch.float64), torch.tensor(yb)
        for _ in range(iterations):
            idx = torch.randint(0, len(runs), (batch,), generator=gen)
            u = torch.tanh(inp(tx[idx]))
            z, _ = gru(u)
            logits = out(torch.cat([z, u], dim=-1))
            loss = torch.nn.functional.cross_entropy(
                logits.reshape(-1, 3), ty[idx].reshape(-1), ignore_index=-1
            )
            opt.zero_grad()
            loss.backward()
            opt.step()
    finally:
        torch.set_num_threads(threads)

    return _slip_gru(tuple(features), mean, std, inp, gru, out.weight, out.bias)


def fit_marker_gru(
    samples: SlipSamples,
    hidden: int = 32,
    encoder: int = 32,
    iterations: int = 1600,
    seed: int = 0,
    lr: float = 3e-3,
    weight_decay: float = 1e-4,
    batch: int = 64,
    aux: float = 1.0,
) -> SlipGRU:
    """Fit the recurrent classifier with a marker encoder and a slip-share read-out.

    As :func:`fit_gru`, with each frame's marker rows (``samples.marker_rows``) through a
    two-layer ReLU encoder of width ``encoder`` whose mean and max over the markers join
    the frame features; the loss adds ``aux`` x 10 x the mean squared error of the
    estimated slipping share against ``samples.fraction``. Adam with a cosine-decayed step
    over ``iterations`` mini-batches of ``batch`` contacts drawn with ``seed``; one CPU
    thread, float32, so the same data and seed give the same weights.
    """
    import torch

    x, y, contacts = samples.x, samples.y, samples.contacts
    n = len(x)
    if n == 0 or not (
        y.shape[0] == contacts.shape[0] == samples.fraction.shape[0] == n
        and samples.marker_counts.shape[0] == n
        and samples.marker_rows.shape == (int(samples.marker_counts.sum()), len(MARKER_FEATURES))
    ):
        raise ConfigError("samples", x.shape, "one state, share and marker count per frame")
    for name, v in (("hidden", hidden), ("encoder", encoder)):
        if not (isinstance(v, int) and v >= 1):
            raise ConfigError(name, v, "an integer >= 1")
    m = len(MARKER_FEATURES)
    mean, std = x.mean(axis=0), x.std(axis=0) + 1e-6
    k_max = max(1, int(samples.marker_counts.max()))
    rows = np.zeros((n + 1, k_max, m), np.float32)  # frame n: the padding of short contacts
    valid = np.zeros((n + 1, k_max, 1), np.float32)
    for i, r in enumerate(samples.rows()):
        rows[i, : len(r)] = r
        valid[i, : len(r)] = 1.0
    feats = np.zeros((n + 1, x.shape[1]), np.float32)
    feats[:n] = (x - mean) / std
    runs = _contact_runs(contacts)
    index = np.full((len(runs), max(len(r) for r in runs)), n)
    for i, r in enumerate(runs):
        index[i, : len(r)] = r
    states = np.append(y - 1, -1)
    shares = np.append(samples.fraction, 0.0).astype(np.float32)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        gen = torch.Generator().manual_seed(seed)
        torch.manual_seed(seed)
        enc = torch.nn.Sequential(
            torch.nn.Linear(m, encoder),
            torch.nn.ReLU(),
            torch.nn.Linear(encoder, encoder),
            torch.nn.ReLU(),
        )
        inp = torch.nn.Linear(x.shape[1] + 2 * encoder, hidden)
        gru = torch.nn.GRU(hidden, hidden, batch_first=True)
        out = torch.nn.Linear(2 * hidden, 4)  # stick, partial, gross logits; share logit
        params = [*enc.parameters(), *inp.parameters(), *gru.parameters(), *out.parameters()]
        opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, iterations)
        t_rows, t_valid = torch.from_numpy(rows), torch.from_numpy(valid)
        t_x, t_y = torch.from_numpy(feats), torch.from_numpy(states)
        t_share, t_index = torch.from_numpy(shares), torch.from_numpy(index)
        for _ in range(iterations):
            idx = t_index[torch.randint(0, len(runs), (batch,), generator=gen)]
            a = enc(t_rows[idx]) * t_valid[idx]  # B x L x K x E, 0 on padding
            mean_a = a.sum(-2) / t_valid[idx].sum(-2).clamp(min=1.0)
            u = torch.tanh(inp(torch.cat([t_x[idx], mean_a, a.amax(-2)], dim=-1)))
            z, _ = gru(u)
            o = out(torch.cat([z, u], dim=-1))
            yy = t_y[idx]
            loss = torch.nn.functional.cross_entropy(
                o[..., :3].reshape(-1, 3), yy.reshape(-1), ignore_index=-1
            )
            if aux > 0:
                keep = yy >= 0
                err = torch.sigmoid(o[..., 3])[keep] - t_share[idx][keep]
                loss = loss + aux * 10.0 * (err**2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
    finally:
        torch.set_num_threads(threads)

    return _slip_gru(
        FEATURES,
        mean,
        std,
        inp,
        gru,
        out.weight[:3],
        out.bias[:3],
        w_m1=enc[0].weight,
        b_m1=enc[0].bias,
        w_m2=enc[2].weight,
        b_m2=enc[2].bias,
        w_frac=out.weight[3],
        b_frac=out.bias[3:],
    )


def parse_seeds(text: str) -> list[int]:
    """Seeds from ``"100-165"`` / ``"1,4,7-9"``; a :class:`ConfigError` names bad text."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.strip().partition("-")
        if not a.isdigit() or not (b or a).isdigit() or int(b or a) < int(a):
            raise ConfigError("seeds", text, "seeds such as 100-165 or 1,4,7-9")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def checked_seeds(ap: argparse.ArgumentParser, args: argparse.Namespace) -> list[int]:
    """The seeds of ``args.seeds``, after checking ``--workers`` and ``--n``; bad values end
    the command through ``ap.error`` (usage and exit status 2)."""
    if args.workers < 1 or args.n < 1:
        ap.error("--workers and --n must be at least 1")
    try:
        return parse_seeds(args.seeds)
    except ConfigError as e:
        ap.error(str(e))


def main(argv: list[str] | None = None) -> int:
    """``python -m tacdex.perception.slip_fit``: fit a slip network; prints JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="100-165", help="scenario seeds, e.g. 100-165")
    ap.add_argument("--n", type=int, default=20, help="episodes per seed")
    ap.add_argument("--workers", type=int, default=2, help="processes rendering the seeds")
    ap.add_argument(
        "--model",
        choices=("gru", "gru-markers", "logistic"),
        default="gru",
        help="the recurrent classifier over the frame features (default, slip_gru.npz), the "
        "same also over every contact marker (slip_gru_markers.npz), or the logistic one "
        "with its forward filter (slip_model.npz)",
    )
    ap.add_argument(
        "--hidden", type=int, default=None, help="gru: hidden units (16; gru-markers 32)"
    )
    ap.add_argument("--encoder", type=int, default=32, help="gru-markers: encoder width")
    ap.add_argument(
        "--iterations", type=int, default=None, help="gru: Adam steps (400; gru-markers 1600)"
    )
    ap.add_argument(
        "--batch", type=int, default=None, help="gru: contacts per step (256; gru-markers 64)"
    )
    ap.add_argument(
        "--aux", type=float, default=1.0, help="gru-markers: weight of the slip-share loss"
    )
    ap.add_argument("--seed", type=int, default=0, help="gru: initialisation and batch seed")
    ap.add_argument("--lam", type=float, default=1e-4, help="logistic: L2 weight")
    ap.add_argument("--stay", type=float, default=0.7, help="logistic filter: p(keep state)")
    ap.add_argument(
        "--stick-belief", type=float, default=0.6, help="logistic filter: stick threshold"
    )
    ap.add_argument("--out", default=None, help="output npz (default: the shipped file)")
    ap.add_argument(
        "--adaptive-floor",
        action="store_true",
        help="features from contact regions with the estimators' default adaptive noise floor "
        "(the shipped networks: one floor)",
    )
    args = ap.parse_args(argv)
    seeds = checked_seeds(ap, args)
    if args.model == "gru-markers":
        samples = collect_samples(
            seeds, args.n, workers=args.workers, adaptive_floor=args.adaptive_floor
        )
        out = args.out or str(GRU_MARKERS_PATH)
        gru = fit_marker_gru(
            samples,
            hidden=args.hidden or 32,
            encoder=args.encoder,
            iterations=args.iterations or 1600,
            seed=args.seed,
            batch=args.batch or 64,
            aux=args.aux,
        )
        gru.save(out)
        y = samples.y
        accuracy = sequence_accuracy(gru, samples.x, y, samples.contacts, samples.rows())
    elif args.model == "gru":
        x, y, contacts = collect(
            seeds, args.n, workers=args.workers, adaptive_floor=args.adaptive_floor
        )
        out = args.out or str(GRU_MODEL_PATH)
        gru = fit_gru(
            x, y, contacts, args.hidden or 16, args.iterations or 400, args.seed,
            batch=args.batch or 256,
        )  # fmt: skip
        gru.save(out)
        accuracy = sequence_accuracy(gru, x, y, contacts)
    else:
        x, y, contacts = collect(
            seeds, args.n, workers=args.workers, adaptive_floor=args.adaptive_floor
        )
        out = args.out or str(MODEL_PATH)
        model = fit(x, y, args.lam, args.stay, args.stick_belief)
        model.save(out)
        accuracy = float(np.mean(model.probabilities(x).argmax(axis=1) + 1 == y))
    print(json.dumps({"frames": len(y), "train_accuracy": accuracy, "out": out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
