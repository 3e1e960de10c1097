"""tacdex.perception.cnn: learned contact and slip estimators (small torch convnets).

- :func:`load_estimator` (``"opencv"`` or ``"cnn"``) gives an estimator of either family,
  the one call behind ``--estimator``;
- :class:`~tacdex.perception.cnn.estimator.CNNEstimator` runs the shipped weights
  (``weights/contact.pt``, ``weights/slip.pt``, produced by
  ``benchmarks/train_shipped_cnn.sh``);
- ``tacdex train contact|slip`` (:mod:`tacdex.perception.cnn.train`) trains new ones;
- :mod:`~tacdex.perception.cnn.runtime` runs a loaded model for inference (ONNX Runtime,
  or TorchScript without it).

torch is imported only when one of these is used (:func:`load_estimator` imports it for
the ``cnn`` family only).
"""

from __future__ import annotations

from typing import Any


def load_estimator(name: str, slip_network: str | None = None) -> Any:
    """A fresh estimator of family ``name``: ``"opencv"`` or ``"cnn"`` (shipped weights);
    ``slip_network`` picks the OpenCV path's slip network (``"markers"``, the default, or
    ``"frame"``).

    Raises :class:`tacdex.errors.ConfigError` for another name.
    """
    from tacdex.perception import load_estimator as _load

    return _load(name, slip_network)


__all__ = ["load_estimator"]
