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

Optionally (file format 2) the network also reads every contact marker's motion
(:func:`~tacdex.perception.slip_markers.marker_features`): a two-layer ReLU encoder per
marker, averaged and max-pooled over the markers, joins the frame features at the input
layer, and a second read-out estimates the share of the contact area that slips (fitted on
the simulator's stick mask). The OpenCV path ships one of each (``slip_gru.npz`` over the
frame features, the default; ``slip_gru_markers.npz`` with the marker encoder); the CNN
path's temporal head reads no markers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.slip_learned import FEATURES
from tacdex.perception.slip_markers import MARKER_FEATURES

GRU_MODEL_PATH = Path(__file__).with_name("slip_gru.npz")
#: the shipped network that also reads the contact markers (``SlipConfig(network="markers")``)
GRU_MARKERS_PATH = Path(__file__).with_name("slip_gru_markers.npz")
#: file layout version of the npz written by :meth:`SlipGRU.save` (format 1, without the
#: marker encoder, is still read)
GRU_FORMAT = 2

_ARRAYS = ("mean", "std", "w_in", "b_in", "w_ih", "b_ih", "w_hh", "b_hh", "w_out", "b_out")
#: arrays of the optional marker encoder and slip-share read-out (format 2)
_MARKER_ARRAYS = ("w_m1", "b_m1", "w_m2", "b_m2", "w_frac", "b_frac")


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
        w_m1, b_m1, w_m2, b_m2: (E, M), (E,), (E, E), (E,) the per-marker encoder for the M
            :data:`~tacdex.perception.slip_markers.MARKER_FEATURES` (None: no encoder); with
            it ``w_in`` is (H, F + 2E): the frame features, then the mean and the max of
            the encoded markers.
        w_frac, b_frac: (2H,), (1,) read-out of the slipping share of the contact area
            (a logit; None: not estimated).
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
    w_m1: np.ndarray | None = None
    b_m1: np.ndarray | None = None
    w_m2: np.ndarray | None = None
    b_m2: np.ndarray | None = None
    w_frac: np.ndarray | None = None
    b_frac: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not (len(self.features) >= 1 and all(isinstance(n, str) for n in self.features)):
            raise ConfigError("features", self.features, "a tuple of feature names")
        enc = (self.w_m1, self.b_m1, self.w_m2, self.b_m2)
        if any(a is None for a in enc) and not all(a is None for a in enc):
            raise ConfigError("w_m1, b_m1, w_m2, b_m2", "some missing", "all four or none")
        if (self.w_frac is None) != (self.b_frac is None):
            raise ConfigError("w_frac, b_frac", "one missing", "both or none")
        f, h, e = len(self.features), self.hidden, self.encoder
        want = {
            "mean": (f,),
            "std": (f,),
            "w_in": (h, f + 2 * e),
            "b_in": (h,),
            "w_ih": (3 * h, h),
            "b_ih": (3 * h,),
            "w_hh": (3 * h, h),
            "b_hh": (3 * h,),
            "w_out": (3, 2 * h),
            "b_out": (3,),
        }
        if e:
            m = len(MARKER_FEATURES)
            want.update({"w_m1": (e, m), "b_m1": (e,), "w_m2": (e, e), "b_m2": (e,)})
        if self.w_frac is not None:
            want.update({"w_frac": (2 * h,), "b_frac": (1,)})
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

    @property
    def encoder(self) -> int:
        """Width E of the per-marker encoder (0: the network reads no markers)."""
        return 0 if self.b_m1 is None else int(np.shape(self.b_m1)[0])

    @property
    def uses_markers(self) -> bool:
        """Whether the network reads the contact markers' rows (:attr:`encoder` > 0)."""
        return self.encoder > 0

    def encode_markers(self, markers: np.ndarray | None) -> np.ndarray:
        """(2E,) mean and max of the encoded rows of ``markers`` (K x M; zeros for none)."""
        e = self.encoder
        if markers is None or len(markers) == 0:
            return np.zeros(2 * e)
        m = np.asarray(markers, np.float64)
        if m.ndim != 2 or m.shape[1] != len(MARKER_FEATURES):
            raise ConfigError("markers", m.shape, f"K x {len(MARKER_FEATURES)} marker rows")
        a = np.maximum(m @ self.w_m1.T + self.b_m1, 0.0)
        a = np.maximum(a @ self.w_m2.T + self.b_m2, 0.0)
        return np.concatenate([a.mean(axis=0), a.max(axis=0)])

    def advance(
        self, x: np.ndarray, h: np.ndarray | None, markers: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """One frame: (p(stick, partial, gross), the slipping share of the contact area (NaN
        without that read-out), next hidden state) from features ``x`` (F,), the hidden
        state (H,; None at the first frame of a contact) and, for a network with a marker
        encoder, the frame's marker rows (K x M; None: no markers)."""
        z_in = (np.asarray(x, np.float64) - self.mean) / self.std
        if self.uses_markers:
            z_in = np.concatenate([z_in, self.encode_markers(markers)])
        u = np.tanh(self.w_in @ z_in + self.b_in)
        if h is None:
            h = np.zeros(self.hidden)
        H = self.hidden
        gi = self.w_ih @ u + self.b_ih
        gh = self.w_hh @ h + self.b_hh
        r = _sigmoid(gi[:H] + gh[:H])
        z = _sigmoid(gi[H : 2 * H] + gh[H : 2 * H])
        n = np.tanh(gi[2 * H :] + r * gh[2 * H :])
        h = (1.0 - z) * n + z * h
        hu = np.concatenate([h, u])
        s = self.w_out @ hu + self.b_out
        p = np.exp(s - s.max())
        share = math.nan
        if self.w_frac is not None:
            share = float(_sigmoid(self.w_frac @ hu + self.b_frac[0]))
        return p / p.sum(), share, h

    def step(
        self, x: np.ndarray, h: np.ndarray | None, markers: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One frame: (p(stick, partial, gross), next hidden state); see :meth:`advance`."""
        p, _, h = self.advance(x, h, markers)
        return p, h

    def probabilities(self, xs: np.ndarray, markers: list[np.ndarray] | None = None) -> np.ndarray:
        """N x 3 p(stick, partial, gross) of the N frames ``xs`` (N x F) of one contact
        (``markers``: the frames' marker rows, for a network that reads them)."""
        h = None
        out = np.empty((len(xs), 3))
        for i, x in enumerate(np.asarray(xs, np.float64)):
            out[i], h = self.step(x, h, None if markers is None else markers[i])
        return out

    def filter(
        self,
        weights: tuple[float, float, float] | None = None,
        slipping_weights: tuple[float, float, float] | None = None,
    ) -> SlipGRUFilter:
        """A fresh causal filter (the slip detector's interface) over this network; see
        :class:`SlipGRUFilter` for ``weights`` and ``slipping_weights``."""
        return SlipGRUFilter(self, weights, slipping_weights)

    def save(self, path: str | Path) -> None:
        """Write the weights as an npz (plain arrays, no pickle), via a temporary name."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(
            tmp,
            format=np.int64(GRU_FORMAT),
            features=np.array(self.features),
            **{
                k: getattr(self, k)
                for k in (*_ARRAYS, *_MARKER_ARRAYS)
                if getattr(self, k) is not None
            },
        )
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path = GRU_MODEL_PATH) -> SlipGRU:
        """Read weights written by :meth:`save` (``allow_pickle=False``)."""
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("format", "features", *_ARRAYS) if k not in z.files]
            if missing:
                raise ConfigError(str(path), f"missing arrays {missing}", "a SlipGRU npz")
            if int(z["format"]) not in (1, GRU_FORMAT):
                raise ConfigError(str(path), int(z["format"]), f"format 1 or {GRU_FORMAT}")
            names = [*_ARRAYS, *(k for k in _MARKER_ARRAYS if k in z.files)]
            arrays = {k: np.array(z[k], np.float64) for k in names}
            return cls(features=tuple(str(s) for s in z["features"]), **arrays)


def _class_weights(name: str, weights: tuple[float, float, float] | None) -> np.ndarray:
    """Weights of p(stick, partial, gross), checked (None: 1 each)."""
    w = np.ones(3) if weights is None else np.asarray(weights, np.float64)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ConfigError(name, weights, "3 positive numbers (stick, partial, gross)")
    return w


def decide(
    p: np.ndarray, weights: np.ndarray, previous: int, slipping_weights: np.ndarray | None = None
) -> tuple[int, float]:
    """The reported state (1 stick, 2 partial, 3 gross) and its probability, from a frame's
    p(stick, partial, gross): the most probable class after ``weights`` (after
    ``slipping_weights`` instead, when given, once the previous state is partial or gross
    slip), except that gross slip straight after stick (``previous`` == 1) is reported as
    partial slip, with the probability of slipping at all."""
    w = weights if previous == 1 or slipping_weights is None else slipping_weights
    state = int(np.argmax(p * w)) + 1
    if state == 3 and previous == 1:
        return 2, float(p[1] + p[2])
    return state, float(p[state - 1])


class SlipGRUFilter:
    """Causal state estimate over one contact with a :class:`SlipGRU`.

    The state is the most probable class (after ``weights`` on p(stick, partial, gross),
    default 1 each; after ``slipping_weights`` instead, when given, while the last reported
    state is partial or gross slip), except that gross slip straight after stick is reported
    as partial slip (partial slip always comes first, as in the forward filter of
    :class:`~tacdex.perception.slip_learned.SlipFilter`). ``reset()`` at contact loss or a
    new episode.
    """

    def __init__(
        self,
        model: SlipGRU,
        weights: tuple[float, float, float] | None = None,
        slipping_weights: tuple[float, float, float] | None = None,
    ) -> None:
        self.model = model
        self._w = _class_weights("weights", weights)
        self._w_slipping = (
            None
            if slipping_weights is None
            else _class_weights("slipping_weights", slipping_weights)
        )
        self._h: np.ndarray | None = None
        self._state = 1
        #: the network's slipping share of the contact area at the last update (0-1; NaN
        #: for a network without that read-out)
        self.slip_fraction = math.nan

    @property
    def uses_markers(self) -> bool:
        """Whether :meth:`update` wants the frame's marker rows."""
        return self.model.uses_markers

    def reset(self) -> None:
        """Contact lost or a new episode: forget the contact's history."""
        self._h = None
        self._state = 1
        self.slip_fraction = math.nan

    def update(
        self, x: np.ndarray, markers: np.ndarray | None = None
    ) -> tuple[int, float, np.ndarray]:
        """Advance by one frame's features (and marker rows, for a network that reads them):
        (state 1-3, its probability, p of this frame).

        Non-finite features are replaced by the training mean, non-finite marker values by
        0 (no evidence)."""
        x = np.asarray(x, np.float64)
        if not np.isfinite(x).all():
            x = np.where(np.isfinite(x), x, self.model.mean)
        if markers is not None and not np.all(np.isfinite(markers)):
            markers = np.where(np.isfinite(markers), markers, 0.0)
        p, self.slip_fraction, self._h = self.model.advance(x, self._h, markers)
        state, belief = decide(p, self._w, self._state, self._w_slipping)
        self._state = state
        return state, belief, p
