"""The estimator families and the OpenCV path's slip networks, by name.

Commands and the dataset workers' factories check an ``--estimator`` / ``--slip-network``
choice before any estimator exists. The names and those checks live here, importing no
estimator (OpenCV, numba's compiled loops, torch), so a process that only hands the choice
on to its workers (``tacdex dataset process`` with workers) never loads them itself.
"""

from __future__ import annotations

from tacdex.errors import ConfigError

#: estimator families, by the name ``--estimator`` takes
ESTIMATOR_NAMES: tuple[str, ...] = ("opencv", "cnn")
#: the OpenCV path's shipped recurrent slip networks: over the frame features, and also
#: over the markers (:class:`tacdex.perception.slip.SlipConfig`)
SLIP_NETWORKS: tuple[str, ...] = ("frame", "markers")
#: the network the OpenCV estimators use unless told otherwise
DEFAULT_SLIP_NETWORK = "markers"


def check_slip_network(family: str, network: str | None, field: str = "slip_network") -> None:
    """Raise :class:`ConfigError` (naming ``field``) unless ``network`` is None or a slip
    network of the OpenCV path (:data:`SLIP_NETWORKS`) with ``family`` ``opencv``.
    ``frame`` passes with ``cnn`` too, where it changes nothing, as it did while it was
    the default."""
    if network is None:
        return
    if network not in SLIP_NETWORKS:
        raise ConfigError(field, network, f"one of {list(SLIP_NETWORKS)}")
    if family != "opencv" and network != "frame":
        raise ConfigError(field, network, "only with --estimator opencv")


def slip_network_used(family: str, network: str | None) -> str | None:
    """The slip network family ``family`` runs when asked for ``network``: the OpenCV
    path's (``network``, or :data:`DEFAULT_SLIP_NETWORK` when None); None for the CNN
    family, which has its own slip model."""
    return (network or DEFAULT_SLIP_NETWORK) if family == "opencv" else None
