"""Slip evidence features and the fitted slip classifier with its causal filter.

Each frame with contact gives a vector of marker-flow statistics (:data:`FEATURES`), all from
what a real sensor gives: the tracked markers inside the estimated contact region, their
motion over the last ``window`` frames and since the reference, and the contact imprint's
motion. They measure the physics of partial slip (DESIGN.md §4):

* the **rate test**: do the contact markers keep up with the imprint's motion (``top_r``,
  ``med_r``, ``top1_r``, ``dgrow_r``: marker speed over imprint speed), and does the gel's
  shear keep building (``shear_r``)?
* the **growth test** (:mod:`~tacdex.perception.marker_growth`): sticking markers'
  displacements grow in proportion, slipping ones stop (``growth``, ``growth1``,
  ``incfrac``, ``incfrac1``: the share of markers that keep up, over the window and the
  last frame);
* the **rigid-fit residual test** (Dong et al., ICRA 2019): the share of contact markers a
  rigid motion from the reference explains (``follow``, its change ``follow_d``, the
  largest residual ``resid_r``);
* the progress of the load: accumulated shear (``logdmax``), the imprint's net motion since
  the touch (``logcum``) and their ratio (``dcum``), frames in motion (``tmov``).

A multinomial logistic model over these features and products of the main ones gives
p(stick, partial, gross | frame); a forward filter (a three-state hidden Markov chain:
stick -> partial -> gross and back one step at a time) turns the per-frame probabilities
into a causal state estimate. The coefficients are fitted by
:mod:`tacdex.perception.slip_fit` on simulated episodes (``tacdex eval`` scenarios of seeds
disjoint from the evaluation seeds) and shipped as ``slip_model.npz`` beside this module.
The slip detector's default reads the same features with the recurrent classifier of
:mod:`~tacdex.perception.slip_sequence` instead, which keeps the contact's history.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.order_stats import median, quantile

FEATURES: tuple[str, ...] = (
    "logn",
    "imp",
    "top_r",
    "med_r",
    "incfrac",
    "growth",
    "relgrow",
    "logdmax",
    "follow",
    "resid_r",
    "isline",
    "shear_r",
    "top1_r",
    "dgrow_r",
    "top_abs",
    "moving",
    "logcum",
    "dcum",
    "tmov",
    "incfrac1",
    "growth1",
    "follow_d",
)
#: features whose pairwise products (squares included) enter the model too
PRODUCT_FEATURES: tuple[str, ...] = (
    "top_r",
    "med_r",
    "incfrac",
    "growth",
    "follow",
    "shear_r",
    "dgrow_r",
    "logdmax",
    "imp",
    "dcum",
    "logcum",
    "tmov",
    "incfrac1",
    "growth1",
)
MODEL_PATH = Path(__file__).with_name("slip_model.npz")
FEATURE_INDEX: dict[str, int] = {n: i for i, n in enumerate(FEATURES)}
_INDEX = FEATURE_INDEX
_PAIRS = np.array(
    [(_INDEX[a], _INDEX[b]) for i, a in enumerate(PRODUCT_FEATURES) for b in PRODUCT_FEATURES[i:]],
    np.int64,
)


def _share(flags: np.ndarray) -> float:
    """``float(np.mean(flags))`` of a bool array (the same float, without the overhead)."""
    return np.count_nonzero(flags) / flags.size if flags.size else math.nan


def rigid_follow(
    ref: np.ndarray, cur: np.ndarray, residual_px: float, follow_tolerance: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Robust 2-D rigid fit ``cur ~ ref R^T + t`` seeded by the most displaced markers.

    Returns (markers the fit explains, residuals px, median fitted shift px). The fit is
    refined three times on the markers within ``max(residual_px, follow_tolerance x
    shift)`` of it (closed-form 2-D Kabsch: the rotation angle from the summed cross and
    dot products).
    """
    disp = np.hypot(cur[:, 0] - ref[:, 0], cur[:, 1] - ref[:, 1])
    sel = disp >= quantile(disp, 0.6)
    if sel.sum() < 3:
        sel = np.ones(len(ref), bool)
    res = np.zeros(len(ref))
    shift = 0.0
    for _ in range(3):
        a, b = ref[sel], cur[sel]
        ca, cb = a.sum(axis=0) / len(a), b.sum(axis=0) / len(b)  # = mean, minus its overhead
        a, b = a - ca, b - cb
        ang = math.atan2(float(a[:, 0] @ b[:, 1] - a[:, 1] @ b[:, 0]), float(np.sum(a * b)))
        c, s = math.cos(ang), math.sin(ang)
        fx = c * (ref[:, 0] - ca[0]) - s * (ref[:, 1] - ca[1]) + cb[0]
        fy = s * (ref[:, 0] - ca[0]) + c * (ref[:, 1] - ca[1]) + cb[1]
        res = np.hypot(fx - cur[:, 0], fy - cur[:, 1])
        moved = np.hypot(fx - ref[:, 0], fy - ref[:, 1])
        shift = median(moved[sel])
        tau = max(residual_px, follow_tolerance * shift)
        new_sel = res <= tau
        if new_sel.sum() < 3 or np.array_equal(new_sel, sel):
            break
        sel = new_sel
    tau = max(residual_px, follow_tolerance * shift)
    return res <= tau, res, shift


def _growth(speed: np.ndarray, dn: np.ndarray, frames: int) -> tuple[float, float]:
    """Share of the displaced (> 1 px) markers whose relative growth over ``frames`` keeps
    up (>= 0.7) with the most displaced 30 %'s, and that reference growth (NaN, 0 if fewer
    than 4 such markers): :func:`~tacdex.perception.marker_growth.growth_fraction`."""
    ok = dn > 1.0
    if ok.sum() < 4:
        return float("nan"), 0.0
    rel = speed[ok] * frames / dn[ok]
    top = dn[ok] >= quantile(dn[ok], 0.7)
    r0 = median(rel[top])
    return (_share(rel >= 0.7 * r0) if r0 > 0 else 1.0), min(r0, 2.0)


def frame_features(
    ref: np.ndarray,
    now: np.ndarray,
    old: np.ndarray | None,
    prev: np.ndarray | None,
    frames: int,
    imprint_motion_px: float,
    net_motion_px: float,
    is_line: bool,
    moving_frames: int,
    prev_follow: float | None,
    residual_px: float = 0.4,
    follow_tolerance: float = 0.3,
) -> tuple[np.ndarray, float, float, float]:
    """Feature vector (:data:`FEATURES`) of one frame, its rigid-fit follow fraction, the
    largest rigid-fit residual (px) and the growth fraction over the window (NaN: untested).

    Args:
        ref, now: N x 2 reference and current positions (px) of the contact markers.
        old: their positions ``frames`` frames back (None on the first contact frame).
        prev: their positions one frame back (None on the first contact frame).
        frames: frames between ``old`` and ``now`` (>= 1).
        imprint_motion_px: the contact imprint's centroid motion over those frames (px).
        net_motion_px: the imprint's motion since the contact settled (px).
        is_line: the contact is line-like.
        moving_frames: frames so far in this contact with the gel or imprint moving.
        prev_follow: the last frame's follow fraction (None: none yet).
    """
    x = np.zeros(len(FEATURES))
    n = len(now)
    x[_INDEX["logn"]] = math.log1p(n)
    x[_INDEX["isline"]] = float(is_line)
    x[_INDEX["tmov"]] = min(moving_frames / 10.0, 3.0)
    if n < 3 or old is None:
        x[_INDEX["follow"]] = 1.0
        x[_INDEX["growth"]] = 1.0
        x[_INDEX["incfrac1"]] = 1.0
        x[_INDEX["growth1"]] = 1.0
        return x, float("nan"), 0.0, float("nan")
    w = max(frames, 1)
    dn = np.hypot(now[:, 0] - ref[:, 0], now[:, 1] - ref[:, 1])
    speed = np.hypot(now[:, 0] - old[:, 0], now[:, 1] - old[:, 1]) / w
    imp = imprint_motion_px / w
    top, med = quantile(speed, 0.9), quantile(speed, 0.5)
    den = max(imp, 0.15)
    x[_INDEX["imp"]] = min(imp, 5.0)
    x[_INDEX["top_r"]] = min(top / den, 3.0)
    x[_INDEX["med_r"]] = min(med / den, 3.0)
    x[_INDEX["top_abs"]] = min(top, 5.0)
    x[_INDEX["incfrac"]] = _share(speed >= 0.6 * top) if top > 0.05 else 1.0
    growth, x[_INDEX["relgrow"]] = _growth(speed, dn, w)
    x[_INDEX["growth"]] = 1.0 if math.isnan(growth) else growth
    dmax = quantile(dn, 0.95)
    x[_INDEX["logdmax"]] = math.log1p(dmax)
    following, res, _ = rigid_follow(ref, now, residual_px, follow_tolerance)
    fol = _share(following)
    x[_INDEX["follow"]] = fol
    x[_INDEX["follow_d"]] = 0.0 if prev_follow is None else fol - prev_follow
    x[_INDEX["resid_r"]] = min(float(res.max()) / max(dmax, 0.5), 2.0)
    d_old = np.hypot(old[:, 0] - ref[:, 0], old[:, 1] - ref[:, 1])
    x[_INDEX["shear_r"]] = min(max(dmax - quantile(d_old, 0.95), -2.0) / w / den, 3.0)
    if prev is not None:
        sp1 = np.hypot(now[:, 0] - prev[:, 0], now[:, 1] - prev[:, 1])
        t1 = quantile(sp1, 0.9)
        x[_INDEX["top1_r"]] = min(t1 / den, 3.0)
        x[_INDEX["incfrac1"]] = _share(sp1 >= 0.6 * t1) if t1 > 0.05 else 1.0
        g1 = _growth(sp1, dn, 1)[0]
        x[_INDEX["growth1"]] = 1.0 if math.isnan(g1) else g1
    else:
        x[_INDEX["incfrac1"]] = 1.0
        x[_INDEX["growth1"]] = 1.0
    x[_INDEX["dgrow_r"]] = min(median(speed[dn >= quantile(dn, 0.7)]) / den, 3.0)
    x[_INDEX["moving"]] = float(imp > 0.3 or top > 0.3)
    x[_INDEX["logcum"]] = math.log1p(net_motion_px)
    x[_INDEX["dcum"]] = min(dmax / max(net_motion_px, 0.5), 2.0)
    return x, fol, float(res.max()), growth


def expand(x: np.ndarray) -> np.ndarray:
    """The model's inputs: the features and the products of :data:`PRODUCT_FEATURES`.

    ``x`` is one feature vector or an N x len(FEATURES) array.
    """
    x = np.asarray(x, np.float64)
    prod = x[..., _PAIRS[:, 0]] * x[..., _PAIRS[:, 1]]
    return np.concatenate([x, prod], axis=-1)


@dataclass(frozen=True)
class SlipModel:
    """Fitted slip classifier: standardisation, logistic weights, forward-filter settings.

    Attributes:
        mean, std: standardisation of the :func:`expand` inputs.
        weights: (inputs + 1) x 3 logistic weights (last row: bias), classes stick,
            partial, gross.
        prior: class frequencies of the training frames (the filter divides them out).
        stay: probability per frame of keeping the state in the filter's Markov chain.
        stick_belief: stick is reported while its filtered probability is at least this.
        features: the feature names the weights were fitted for.
    """

    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    prior: np.ndarray
    stay: float = 0.7
    stick_belief: float = 0.6
    features: tuple[str, ...] = FEATURES

    def __post_init__(self) -> None:
        d = len(FEATURES) + len(_PAIRS)
        if tuple(self.features) != FEATURES:
            raise ConfigError("features", self.features, f"the feature list {FEATURES}")
        if self.mean.shape != (d,) or self.std.shape != (d,) or self.weights.shape != (d + 1, 3):
            raise ConfigError("weights", self.weights.shape, f"({d + 1}, 3) with mean/std ({d},)")
        if not (0 < self.stay < 1):
            raise ConfigError("stay", self.stay, "a probability in (0, 1)")
        if not (0 < self.stick_belief <= 1):
            raise ConfigError("stick_belief", self.stick_belief, "a probability in (0, 1]")

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        """p(stick, partial, gross) of one feature vector (or N x 3 for N vectors)."""
        z = (expand(x) - self.mean) / self.std
        s = z @ self.weights[:-1] + self.weights[-1]
        s = s - s.max(axis=-1, keepdims=True)
        p = np.exp(s)
        return p / p.sum(axis=-1, keepdims=True)

    @property
    def transition(self) -> np.ndarray:
        """3 x 3 Markov chain of the filter: one step at a time along stick-partial-gross."""
        q = 1.0 - self.stay
        return np.array([[self.stay, q, 0.0], [q / 2, self.stay, q / 2], [0.0, q, self.stay]])

    def filter(self) -> SlipFilter:
        """A fresh causal forward filter (the slip detector's interface) over this model."""
        return SlipFilter(self)

    def save(self, path: str | Path) -> None:
        """Write the model as an npz (plain arrays, no pickle)."""
        np.savez(
            path,
            mean=self.mean,
            std=self.std,
            weights=self.weights,
            prior=self.prior,
            stay=np.float64(self.stay),
            stick_belief=np.float64(self.stick_belief),
            features=np.array(self.features),
        )

    @classmethod
    def load(cls, path: str | Path = MODEL_PATH) -> SlipModel:
        """Read a model written by :meth:`save` (``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as z:
            return cls(
                mean=z["mean"],
                std=z["std"],
                weights=z["weights"],
                prior=z["prior"],
                stay=float(z["stay"]),
                stick_belief=float(z["stick_belief"]),
                features=tuple(str(s) for s in z["features"]),
            )


class SlipFilter:
    """Causal forward filter over (stick, partial, gross) with a :class:`SlipModel`."""

    def __init__(self, model: SlipModel) -> None:
        self.model = model
        self._T = model.transition
        self._belief: np.ndarray | None = None
        self._state = 1

    def reset(self) -> None:
        """Contact lost or a new episode: the next contact starts from stick."""
        self._belief = None
        self._state = 1

    def update(self, x: np.ndarray) -> tuple[int, float, np.ndarray]:
        """Advance by one frame's features: (state 1-3, its belief, p of this frame)."""
        p = self.model.probabilities(x)
        b = np.array([1.0, 0.0, 0.0]) if self._belief is None else self._belief @ self._T
        b = b * (p / self.model.prior)
        total = float(b.sum())
        b = b / total if total > 0 and math.isfinite(total) else np.array([1.0, 0.0, 0.0])
        self._belief = b
        if b[0] >= self.model.stick_belief:
            state = 1
        elif b[1] >= b[2] or self._state <= 1:
            state = 2  # partial slip always comes before gross slip
        else:
            state = 3
        self._state = state
        return state, float(b[state - 1]), p
