"""The one exception hierarchy of tacdex.

Every error carries its evidence (the bad value, the solver status) as attributes, so
callers can react programmatically and users read what went wrong.
"""

from __future__ import annotations

from typing import Any


class TacdexError(Exception):
    """Base class of every error raised by tacdex."""


class ConfigError(TacdexError, ValueError):
    """A configuration field or user argument is out of its allowed range.

    Attributes:
        field: name of the offending field or argument.
        value: the value that was given.
        allowed: human-readable description of what is allowed.
    """

    def __init__(self, field: str, value: Any, allowed: str) -> None:
        self.field = field
        self.value = value
        self.allowed = allowed
        super().__init__(f"{field}={value!r} is invalid: expected {allowed}")


class InputError(TacdexError, ValueError):
    """Input data (an image, an array, a file) has the wrong shape, dtype or content."""


class SimulationError(TacdexError, RuntimeError):
    """The simulator reached a state it cannot render (e.g. the object pierced the gel)."""


class EstimationError(TacdexError, RuntimeError):
    """An estimator could not produce an estimate from the given input."""


class SolverError(TacdexError, RuntimeError):
    """An optimisation problem failed to solve.

    Attributes:
        problem: the problem object that was being solved (may be ``None``).
        status: the solver's status string or code.
    """

    def __init__(self, message: str, *, problem: Any = None, status: Any = None) -> None:
        self.problem = problem
        self.status = status
        super().__init__(f"{message} (solver status: {status})")


class InfeasibleError(SolverError):
    """The solver reported the problem infeasible (or primal/dual infeasible)."""


class DatasetError(TacdexError, RuntimeError):
    """A dataset is missing, truncated, damaged or inconsistent with its manifest.

    Attributes:
        path: the file or folder concerned (may be ``None``).
    """

    def __init__(self, message: str, *, path: Any = None) -> None:
        self.path = path
        super().__init__(message if path is None else f"{path}: {message}")


class WorkerError(TacdexError, RuntimeError):
    """A worker process died before finishing its task, or a parallel call was made while
    a worker process was starting (a script without an ``if __name__ == "__main__":``
    guard; see :mod:`tacdex.workers`)."""
