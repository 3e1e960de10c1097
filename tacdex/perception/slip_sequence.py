"""Recurrent slip classifier: a small GRU over the frames' slip evidence.

The per-frame features of :mod:`~tacdex.perception.slip_learned` say how the contact
markers move now; whether the contact has started to slip also depends on how the load
built up over the contact so far (how far the gel has sheared for the motion seen, how
long it has moved). :class:`SlipGRU` reads the features of one contact frame by frame,
keeps that history in a hidden state and gives p(stick, partial, gross) per frame;
:class:`SlipGRUFilter` turns them into the reported state (partial slip is always
reported before gross slip within a contact). It is causal: a frame's state uses only
that frame and the ones before it.

The same network serves any per-frame evidence: :data:`~tacdex.perception.slip_learned.FEATURES`
for the OpenCV path (``slip_gru.npz`` here), the CNN slip model's outputs for the CNN path
(:mod:`tacdex.perception.cnn.slip_temporal`); the file records the feature names.

The network (``hidden`` units: a tanh input layer, one GRU cell, a linear read-out of the
GRU state and the input layer) is fitted with torch by
:func:`tacdex.perception.slip_fit.fit_gru` and runs here in plain numpy (about 20 us per
frame); its weights are plain arrays in an npz (``slip_gru.npz`` beside this module).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.slip_learned import FEATURES

GRU_MODEL_PATH = Path(__file__).with_name("slip_gru.npz")
#: file layout version of the npz written by :meth:`SlipGRU.save`
GRU_FORMAT = 1

_ARRAYS = ("mean", "std", "w_in", "b_in", "w_ih", "b_ih", "w_hh", "b_hh", "w_out", "b_out")


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


@dataclass(frozen=True)
class SlipGRU:
    """Weights of the recurrent slip classifier (shapes for F features, H hidden units).

    Attributes:
        mean, std: (F,) standardisation of the raw features.
        w_in, b_in: (H, F), (H,) input layer (tanh).
        w_ih, b_ih, w_hh, b_hh: (3H, H), (3H,), (3H, H), (3H,) GRU cell, gates in the order
            reset, update, new (as ``torch.nn.GRU``).
        w_out, b_out: (3, 2H), (3,) read-out of [GRU state, input layer] to the logits of
            stick, partial, gross.
        features: the feature names the weights were fitted for (F of them); a consumer
            checks them with :meth:`expect` (default: the OpenCV path's slip features).
    """

    mean: np.ndarray
    std: np.ndarray
    w_in: np.ndarray
    b_in: np.ndarray
    w_ih: np.ndarray
    b_ih: np.ndarray
    w_hh: np.ndarray
    b_hh: np.ndarray
    w_out: np.ndarray
    b_out: np.ndarray
    features: tuple[str, ...] = FEATURES

    def __post_init__(self) -> None:
        if not (len(self.features) >= 1 and all(isinstance(n, str) for n in self.features)):
            raise ConfigError("features", self.features, "a tuple of feature names")
        f, h = len(self.features), self.hidden
        want = {
            "mean": (f,),
            "std": (f,),
            "w_in": (h, f),
            "b_in": (h,),
            "w_ih": (3 * h, h),
            "b_ih": (3 * h,),
            "w_hh": (3 * h, h),
            "b_hh": (3 * h,),
            "w_out": (3, 2 * h),
            "b_out": (3,),
        }
        for name, shape in want.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray) or a.shape != shape:
                got = getattr(a, "shape", type(a).__name__)
                raise ConfigError(name, got, f"an array of shape {shape}")
            if not np.all(np.isfinite(a)):
                raise ConfigError(name, "non-finite values", "finite weights")
        if np.any(self.std <= 0):
            raise ConfigError("std", "values <= 0", "positive standard deviations")

    def expect(self, features: tuple[str, ...]) -> SlipGRU:
        """This model, if it was fitted for ``features`` (by name, in order); a
        :class:`~tacdex.errors.ConfigError` naming both lists otherwise."""
        if tuple(self.features) != tuple(features):
            raise ConfigError("features", self.features, f"the feature list {features}")
        return self

    @property
    def hidden(self) -> int:
        """Number of hidden units H."""
        return int(np.shape(self.b_in)[0])

    def step(self, x: np.ndarray, h: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (p(stick, partial, gross), next hidden state) from features ``x`` (F,)
        and the hidden state (H,; None at the first frame of a contact)."""
        u = np.tanh(self.w_in @ ((np.asarray(x, np.float64) - self.mean) / self.std) + self.b_in)
        if h is None:
            h = np.zeros(self.hidden)
        H = self.hidden
        gi = self.w_ih @ u + self.b_ih
        gh = self.w_hh @ h + self.b_hh
        r = _sigmoid(gi[:H] + gh[:H])
        z = _sigmoid(gi[H : 2 * H] + gh[H : 2 * H])
        n = np.tanh(gi[2 * H :] + r * gh[2 * H :])
        h = (1.0 - z) * n + z * h
        s = self.w_out @ np.concatenate([h, u]) + self.b_out
        p = np.exp(s - s.max())
        return p / p.sum(), h

    def probabilities(self, xs: np.ndarray) -> np.ndarray:
        """N x 3 p(stick, partial, gross) of the N frames ``xs`` (N x F) of one contact."""
        h = None
        out = np.empty((len(xs), 3))
        for i, x in enumerate(np.asarray(xs, np.float64)):
            out[i], h = self.step(x, h)
        return out

    def filter(self, weights: tuple[float, float, float] | None = None) -> SlipGRUFilter:
        """A fresh causal filter (the slip detector's interface) over this network; see
        :class:`SlipGRUFilter` for ``weights``."""
        return SlipGRUFilter(self, weights)

    def save(self, path: str | Path) -> None:
        """Write the weights as an npz (plain arrays, no pickle), via a temporary name."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp,
            format=np.int64(GRU_FORMAT),
            features=np.array(self.features),
            **{k: getattr(self, k) for k in _ARRAYS},
        )
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path = GRU_MODEL_PATH) -> SlipGRU:
        """Read weights written by :meth:`save` (``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("format", "features", *_ARRAYS) if k not in z.files]
            if missing:
                raise ConfigError(str(path), f"missing arrays {missing}", "a SlipGRU npz")
            if int(z["format"]) != GRU_FORMAT:
                raise ConfigError(str(path), int(z["format"]), f"format {GRU_FORMAT}")
            arrays = {k: np.array(z[k], np.float64) for k in _ARRAYS}
            return cls(features=tuple(str(s) for s in z["features"]), **arrays)


class SlipGRUFilter:
    """Causal state estimate over one contact with a :class:`SlipGRU`.

    The state is the most probable class (after ``weights`` on p(stick, partial, gross),
    default 1 each), except that gross slip straight after stick is reported as partial
    slip (partial slip always comes first, as in the forward filter of
    :class:`~tacdex.perception.slip_learned.SlipFilter`). ``reset()`` at contact loss or a
    new episode.
    """

    def __init__(self, model: SlipGRU, weights: tuple[float, float, float] | None = None) -> None:
        self.model = model
        w = np.ones(3) if weights is None else np.asarray(weights, np.float64)
        if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ConfigError("weights", weights, "3 positive numbers (stick, partial, gross)")
        self._w = w
        self._h: np.ndarray | None = None
        self._state = 1

    def reset(self) -> None:
        """Contact lost or a new episode: forget the contact's history."""
        self._h = None
        self._state = 1

    def update(self, x: np.ndarray) -> tuple[int, float, np.ndarray]:
        """Advance by one frame's features: (state 1-3, its probability, p of this frame).

        Non-finite features are replaced by the training mean (no evidence)."""
        x = np.asarray(x, np.float64)
        if not np.all(np.isfinite(x)):
            x = np.where(np.isfinite(x), x, self.model.mean)
        p, self._h = self.model.step(x, self._h)
        state = int(np.argmax(p * self._w)) + 1
        if state == 3 and self._state == 1:
            state, belief = 2, float(p[1] + p[2])
        else:
            belief = float(p[state - 1])
        self._state = state
        return state, belief, p
