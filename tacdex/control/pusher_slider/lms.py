"""MPC-LMS: a classifier learned offline from MIQP solutions picks the mode schedule.

The classifier maps the current error (nominal frame) and the nominal's curvature to one
schedule of a family (by default :func:`~tacdex.control.pusher_slider.fom.default_family`);
the controller then solves one QP (OSQP) for it. The problem is mirror-symmetric about the
nominal path (``e_y, e_theta, e_py, curvature -> -e_y, -e_theta, -e_py, -curvature`` with
sliding up and down exchanged), so features are mirrored to non-negative curvature and the
predicted schedule mirrored back, as the lab's learner did.

Training data: states sampled around the built-in tracks; labels: the family member nearest
(Hamming distance) to the MIQP-optimal schedule. The model file is a ``.pt`` of plain
tensors and Python primitives (``torch.load(..., weights_only=True)``); it also carries a
held-out set with its MIQP labels so the agreement can be re-checked. ``tacdex push
train-lms`` reproduces the shipped model (``lms_model.pt``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacdex.control.pusher_slider.base import ControlStep, HybridMPC, a_changed
from tacdex.control.pusher_slider.fom import (
    ScheduleQP,
    b_unpack,
    default_family,
    osqp_settings,
)
from tacdex.control.pusher_slider.model import PusherSliderModel
from tacdex.control.pusher_slider.params import DOWN, UP, MPCConfig
from tacdex.control.pusher_slider.trajectories import Reference, make_reference
from tacdex.errors import ConfigError, InfeasibleError, InputError, SolverError

#: The model shipped with the package (reproduced by ``tacdex push train-lms``).
SHIPPED_MODEL = Path(__file__).with_name("lms_model.pt")

#: Feature scales: errors (m, m, rad, m) and curvature (1/m).
FEATURE_SCALE = np.array([0.01, 0.01, 0.1, 0.01, 10.0])


def mirror_modes(schedule: np.ndarray) -> np.ndarray:
    """Exchange sliding up and down in a schedule."""
    s = np.asarray(schedule).copy()
    up, dn = s == UP, s == DOWN
    s[up], s[dn] = DOWN, UP
    return s


def features(e0: np.ndarray, curvature: float) -> tuple[np.ndarray, bool]:
    """Scaled, mirrored features ``[e_x, e_y, e_theta, e_py, |kappa|]`` and the mirror flag."""
    e = np.asarray(e0, dtype=float)
    mirrored = curvature < 0
    f = np.array([e[0], e[1], e[2], e[3], abs(curvature)])
    if mirrored:
        f[1:4] = -f[1:4]
    return f / FEATURE_SCALE, mirrored


def nearest_member(family: np.ndarray, schedule: np.ndarray) -> int:
    """Index of the family schedule closest (Hamming) to ``schedule``; first-mode ties win."""
    d = np.sum(family != np.asarray(schedule)[None, :], axis=1)
    best = np.flatnonzero(d == d.min())
    for i in best:
        if family[i, 0] == schedule[0]:
            return int(i)
    return int(best[0])


def nominal_curvature(ref: Reference, k: int) -> float:
    """Curvature of the nominal path at step ``k`` (turn rate over speed), 1/m."""
    v = float(np.hypot(*ref.v_ref_body[k]))
    return float(ref.omega_ref[k] / v) if v > 1e-9 else 0.0


@dataclass
class LMSModel:
    """The classifier's weights (numpy copies for fast inference) and metadata."""

    weights: list[tuple[np.ndarray, np.ndarray]]
    family: np.ndarray
    meta: dict
    heldout_x: np.ndarray
    heldout_y: np.ndarray
    train_time_s: float = math.nan

    @property
    def n_classes(self) -> int:
        """Number of schedules the classifier chooses from."""
        return int(self.family.shape[0])

    def logits(self, f: np.ndarray) -> np.ndarray:
        """Forward pass (tanh MLP) on scaled features ``(n, 5)`` or ``(5,)``."""
        h = np.asarray(f, dtype=float)
        for i, (W, b) in enumerate(self.weights):
            h = h @ W.T + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h

    def predict(self, f: np.ndarray) -> np.ndarray:
        """Class indices for scaled features."""
        return np.argmax(self.logits(np.atleast_2d(f)), axis=1)

    def heldout_accuracy(self) -> float:
        """Fraction of the held-out MIQP labels reproduced."""
        if self.heldout_y.size == 0:
            return math.nan
        return float(np.mean(self.predict(self.heldout_x) == self.heldout_y))

    # ----------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        """Write a ``.pt`` of plain tensors (atomic: temp name, then rename)."""
        import torch

        path = Path(path)
        state = {
            "layers": [
                {
                    "weight": torch.tensor(W, dtype=torch.float32),
                    "bias": torch.tensor(b, dtype=torch.float32),
                }
                for W, b in self.weights
            ],
            "family": torch.tensor(self.family, dtype=torch.int8),
            "heldout_x": torch.tensor(self.heldout_x, dtype=torch.float32),
            "heldout_y": torch.tensor(self.heldout_y, dtype=torch.int64),
            "meta_json": json.dumps(self.meta, sort_keys=True),
        }
        tmp = path.with_name(path.name + ".tmp")
        torch.save(state, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path = SHIPPED_MODEL) -> LMSModel:
        """Load a model file written by :meth:`save` (``weights_only=True``)."""
        import torch

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: LMS model file not found (run `tacdex push train-lms`)")
        try:
            st = torch.load(path, map_location="cpu", weights_only=True)
            weights = [
                (L["weight"].double().numpy(), L["bias"].double().numpy()) for L in st["layers"]
            ]
            family = st["family"].numpy().astype(np.int64)
            meta = json.loads(st["meta_json"])
            hx = st["heldout_x"].double().numpy()
            hy = st["heldout_y"].numpy().astype(np.int64)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{path}: not an LMS model file ({exc})") from exc
        return cls(weights, family, meta, hx, hy)


# ------------------------------------------------------------------------ data
def sample_states(
    n: int, rng: np.random.Generator, model: PusherSliderModel, cfg: MPCConfig
) -> list[tuple[str, int, np.ndarray]]:
    """Random (track, step, error) triples around the built-in tracks.

    Errors are uniform within ``s * (10 mm, 15 mm, 15 deg, 15 mm)`` with ``s`` one of 1, 0.2,
    0.05 (a third of the states each): tracking keeps errors that small, and that is where
    the controller decides most often. (Adding a ``s = 3`` group reaching the straight-line
    test's 5 cm / 30 deg was tried: held-out agreement 0.82, no better on the line test.)
    """
    tracks = ("line", "eight", "circle", "square")
    out = []
    refs = {t: make_reference(t, model, dt=cfg.dt, horizon=cfg.horizon) for t in tracks}
    scale = np.array([0.01, 0.015, math.radians(15.0), 0.015])
    for _ in range(n):
        t = tracks[int(rng.integers(len(tracks)))]
        ref = refs[t]
        k = int(rng.integers(ref.n_run))
        # a third each: far off, near, and at tracking-size errors (where decisions repeat)
        shrink = (1.0, 0.2, 0.05)[int(rng.integers(3))]
        e = rng.uniform(-1.0, 1.0, size=4) * scale * shrink
        out.append((t, k, e))
    return out


def solve_labels(
    samples: list[tuple[str, int, np.ndarray]],
    model: PusherSliderModel,
    cfg: MPCConfig,
    family: np.ndarray,
    progress=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MIQP-optimal schedules for each sample: ``(features, labels, schedules)``."""
    from tacdex.control.pusher_slider.miqp import MIQPController

    refs: dict[str, Reference] = {}
    X, y, S = [], [], []
    for i, (t, k, e) in enumerate(samples):
        if t not in refs:
            refs[t] = make_reference(t, model, dt=cfg.dt, horizon=cfg.horizon)
        ref = refs[t]
        # a fresh controller per state: labels do not depend on the order of the solves
        ctrl = MIQPController(model, cfg, ref)
        x = model.state_from_error(e, ref.x[k])
        step = ctrl.step(k, x)
        f, mirrored = features(e, nominal_curvature(ref, k))
        sched = mirror_modes(step.schedule) if mirrored else step.schedule
        X.append(f)
        y.append(nearest_member(family, sched))
        S.append(sched)
        if progress is not None:
            progress(i + 1, len(samples))
    return np.asarray(X), np.asarray(y, dtype=np.int64), np.asarray(S)


def train_classifier(
    X: np.ndarray,
    y: np.ndarray,
    n_classes: int,
    *,
    hidden: int = 32,
    epochs: int = 600,
    seed: int = 0,
    lr: float = 1e-2,
    weight_decay: float = 1e-4,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Train a 2-hidden-layer tanh MLP with cross-entropy (full batch, Adam, seeded)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny network: one thread is fastest and deterministic
    try:
        return _train(X, y, n_classes, hidden, epochs, seed, lr, weight_decay)
    finally:
        torch.set_num_threads(threads)


def _train(X, y, n_classes, hidden, epochs, seed, lr, wd) -> list[tuple[np.ndarray, np.ndarray]]:
    import torch

    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    dims = [X.shape[1], hidden, hidden, n_classes]
    layers = []
    for i in range(3):
        lin = torch.nn.Linear(dims[i], dims[i + 1], dtype=torch.float64)
        with torch.no_grad():
            bound = 1.0 / math.sqrt(dims[i])
            lin.weight.uniform_(-bound, bound, generator=g)
            lin.bias.uniform_(-bound, bound, generator=g)
        layers.append(lin)
    net = torch.nn.Sequential(layers[0], torch.nn.Tanh(), layers[1], torch.nn.Tanh(), layers[2])
    Xt = torch.tensor(X, dtype=torch.float64)
    yt = torch.tensor(y, dtype=torch.int64)
    counts = np.bincount(y, minlength=n_classes).astype(float)
    w = torch.tensor(np.where(counts > 0, counts.sum() / np.maximum(counts, 1) / n_classes, 0.0))
    loss_fn = torch.nn.CrossEntropyLoss(weight=w)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=wd)
    for _ in range(epochs):
        opt.zero_grad()
        loss = loss_fn(net(Xt), yt)
        loss.backward()
        opt.step()
    return [(L.weight.detach().numpy().copy(), L.bias.detach().numpy().copy()) for L in layers]


def _label_chunk(args: tuple) -> tuple[np.ndarray, np.ndarray]:
    samples, slider, pusher, cfg = args
    model = PusherSliderModel(slider, pusher)
    X, _, S = solve_labels(samples, model, cfg, default_family(cfg.horizon))
    return X, S


def train_lms(
    n_samples: int = 400,
    seed: int = 0,
    *,
    model: PusherSliderModel | None = None,
    cfg: MPCConfig | None = None,
    heldout_frac: float = 0.25,
    node_limit: int = 10,
    gap: float = 1e-3,
    workers: int = 1,
    family_size: int = 3,
    cache: str | Path | None = None,
    progress=None,
) -> LMSModel:
    """Generate MIQP labels and train the classifier (deterministic for a seed).

    MIQP solves use gap and node limits only (no wall-clock limit), so the labels and the
    model do not depend on the machine or on ``workers``. ``cache`` (an ``.npz``) keeps the
    labelled states: when it exists and matches ``n_samples``/``seed`` the MIQP solves are
    skipped.
    """
    if not (isinstance(n_samples, int) and n_samples >= 8):
        raise ConfigError("n_samples", n_samples, "an integer >= 8")
    if not 0.0 < heldout_frac < 1.0:
        raise ConfigError("heldout_frac", heldout_frac, "a fraction in (0, 1)")
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError("workers", workers, "an integer >= 1")
    if not (isinstance(family_size, int) and family_size >= 3):
        raise ConfigError("family_size", family_size, "an integer >= 3")
    model = model or PusherSliderModel()
    # labels are SCIP's full-horizon optimal schedules (every step's mode free), the
    # reference the fast branch and bound of the live controller restricts
    cfg = (cfg or MPCConfig()).with_(
        miqp_solver="scip", miqp_time_limit_s=1e6, miqp_node_limit=node_limit, miqp_gap=gap
    )
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    samples = sample_states(n_samples, rng, model, cfg)
    key = np.array([n_samples, seed, node_limit, cfg.horizon, gap, cfg.dt], dtype=float)
    cached = None
    if cache is not None and Path(cache).is_file():
        with np.load(cache) as z:
            if np.array_equal(z["key"], key):
                cached = (z["X"], z["S"])
    if cached is not None:
        X, S = cached
    elif workers == 1:
        X, _, S = solve_labels(samples, model, cfg, default_family(cfg.horizon), progress)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        chunks = [samples[i::workers] for i in range(workers)]
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("fork" if "fork" in methods else "spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx) as ex:
            jobs = [(c, model.slider, model.pusher, cfg) for c in chunks]
            parts = list(ex.map(_label_chunk, jobs))
        X = np.empty((n_samples, 5))
        S = np.empty((n_samples, cfg.horizon), dtype=np.int64)
        for i, (Xc, Sc) in enumerate(parts):
            X[i::workers] = Xc
            S[i::workers] = Sc
        if progress is not None:
            progress(n_samples, n_samples)
    if cache is not None and cached is None:
        tmp = Path(cache).with_name(Path(cache).name + ".tmp.npz")
        np.savez(tmp, key=key, X=X, S=S)
        tmp.replace(cache)
    family = default_family(cfg.horizon)
    if family_size > 3:
        from tacdex.control.pusher_slider.fom import learn_family

        family = learn_family(S, family_size)
    y = np.array([nearest_member(family, s) for s in S], dtype=np.int64)
    n_test = max(1, round(heldout_frac * n_samples))
    perm = rng.permutation(n_samples)
    test, train = perm[:n_test], perm[n_test:]
    weights = train_classifier(X[train], y[train], family.shape[0], seed=seed)
    m = LMSModel(weights, family, {}, X[test], y[test])
    m.train_time_s = float(time.perf_counter() - t0)
    train_acc = float(np.mean(m.predict(X[train]) == y[train]))
    first = np.bincount(S[:, 0], minlength=3).tolist()
    m.meta = {
        "n_samples": int(n_samples),
        "seed": int(seed),
        "heldout": int(n_test),
        "train_accuracy": train_acc,
        "heldout_accuracy": m.heldout_accuracy(),
        "label_counts": np.bincount(y, minlength=family.shape[0]).tolist(),
        "miqp_first_mode_counts": first,
        "miqp_schedules_in_family": float(
            np.mean([any(np.array_equal(s, f) for f in family) for s in S])
        ),
        "horizon": int(cfg.horizon),
        "dt": float(cfg.dt),
        "miqp_gap": float(cfg.miqp_gap),
        "miqp_node_limit": int(cfg.miqp_node_limit),
        "features": "e_x, e_y, e_theta, e_py (nominal frame), |curvature|; mirrored",
        "feature_scale": FEATURE_SCALE.tolist(),
    }
    return m


# ------------------------------------------------------------------ controller
class LMSController(HybridMPC):
    """Learned mode scheduling: the classifier picks a schedule, one QP (OSQP) solves it."""

    name = "lms"

    def __init__(
        self,
        model: PusherSliderModel,
        cfg: MPCConfig,
        reference: Reference,
        lms: LMSModel | None = None,
    ):
        super().__init__(model, cfg, reference)
        self.lms = lms or LMSModel.load()
        if self.lms.family.shape[1] != self.N:
            raise ConfigError(
                "horizon",
                self.N,
                f"{self.lms.family.shape[1]} (the LMS model's horizon); "
                "retrain with `tacdex push train-lms --horizon N`",
            )
        self.qp = ScheduleQP(self.builder, osqp_settings(cfg))
        self._lu = (np.empty(self.builder.m), np.empty(self.builder.m))
        self._Ax: np.ndarray | None = None
        v = np.hypot(reference.v_ref_body[:, 0], reference.v_ref_body[:, 1])
        self._kappa = np.where(v > 1e-9, reference.omega_ref / np.maximum(v, 1e-12), 0.0)
        self.fallback_family = default_family(self.N)

    def reset(self) -> None:
        """Forget the previous plan and the QP's warm start."""
        super().reset()
        self.qp.reset()

    def classify(self, k: int, e0: np.ndarray) -> tuple[int, np.ndarray]:
        """(class index, schedule in the actual orientation) for error ``e0`` at step ``k``."""
        f, mirrored = features(e0, float(self._kappa[k]))
        cls = int(np.argmax(self.lms.logits(f)))
        sched = self.lms.family[cls]
        return cls, (mirror_modes(sched) if mirrored else sched)

    def step(self, k: int, x: np.ndarray) -> ControlStep:
        """Classify the mode schedule at step ``k`` from state ``x``, then solve its QP."""
        t0 = time.perf_counter()
        c0 = time.thread_time()
        b = self.builder
        w = self.linear_window(k, x)
        cls, sched = self.classify(k, w.e0)
        changed = a_changed(w.Ax, self._Ax)
        if changed:
            self._Ax = w.Ax
        lvec, uvec = b.bounds(w.rhs, w.lo, w.hi, sched, out=self._lu)
        ok = self.qp.solve(w.Ax, changed, lvec, uvec)
        fallback = False
        if not ok:
            # the learned schedule is infeasible here: try sticking before giving up
            fallback = True
            sched = self.fallback_family[0]
            lvec, uvec = b.bounds(w.rhs, w.lo, w.hi, sched, out=self._lu)
            ok = self.qp.solve(w.Ax, False, lvec, uvec)
        if not ok:
            problem = b.build(w.x_nom, w.u_nom, w.e0, sched, linearization=(w.Ad, w.Bd, w.c))
            err = InfeasibleError if "infeasible" in self.qp.status else SolverError
            raise err(f"LMS: QP failed at step {k}", problem=problem, status=self.qp.status)
        du, e = b_unpack(b, self.qp.x)
        self.remember_plan(k, du, e)
        plan_u = w.u_nom + du
        return ControlStep(
            u=plan_u[0].copy(),
            schedule=np.asarray(sched).copy(),
            plan_u=plan_u,
            plan_e=e,
            cost=self.qp.obj,
            solve_time_s=time.perf_counter() - t0,
            solve_cpu_s=time.thread_time() - c0,
            info={
                "class": cls,
                "status": self.qp.status,
                "iterations": self.qp.iters,
                "stick_fallback": fallback,
            },
        )
