"""tacdex.perception.cnn: learned contact and slip estimators (small torch convnets).

- :func:`load_estimator` (``"opencv"`` or ``"cnn"``) gives an estimator of either family,
  the one call behind ``--estimator`` (:func:`tacdex.perception.load_estimator`, re-exported
  here);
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

from tacdex.perception import load_estimator

__all__ = ["load_estimator"]
