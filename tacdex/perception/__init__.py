"""tacdex.perception: contact, marker and slip estimators from tactile images.

:func:`load_estimator` builds an estimator family by name, the one call behind
``--estimator``; the families (:mod:`~tacdex.perception.estimator` for the interface and
the OpenCV path, :mod:`~tacdex.perception.cnn` for the convnets) are imported only when
it is called, so ``import tacdex.perception`` loads neither.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tacdex.perception.estimator import Estimator


def load_estimator(name: str, slip_network: str | None = None) -> Estimator:
    """A fresh estimator of family ``name``: ``opencv`` or ``cnn`` (shipped weights);
    ``slip_network`` picks the OpenCV path's slip network
    (:attr:`~tacdex.perception.slip.SlipConfig.network`; None: its default). Only the CNN
    family imports torch.

    Raises:
        ConfigError: an unknown family, or a slip network the family does not take.
    """
    from tacdex.errors import ConfigError
    from tacdex.perception.families import ESTIMATOR_NAMES, check_slip_network, slip_network_used

    if name not in ESTIMATOR_NAMES:
        raise ConfigError("estimator", name, f"one of {list(ESTIMATOR_NAMES)}")
    check_slip_network(name, slip_network)
    if name == "opencv":
        from tacdex.perception.estimator import OpenCVEstimator
        from tacdex.perception.slip import SlipConfig

        return OpenCVEstimator(slip=SlipConfig(network=slip_network_used(name, slip_network)))
    from tacdex.perception.cnn.estimator import CNNEstimator

    return CNNEstimator()


__all__ = ["load_estimator"]
