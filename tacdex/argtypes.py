"""argparse value types shared by the command-line modules (comma-separated number lists)."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def floats(
    n: int | tuple[int, ...] | None = None, name: str = "value"
) -> Callable[[str], tuple[float, ...]]:
    """An argparse type for comma-separated finite floats, with ``n`` entries (or any of ``n``)."""
    allowed = (n,) if isinstance(n, int) else n

    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name}: {text!r} is not a comma-separated list of numbers"
            ) from None
        if allowed is not None and len(vals) not in allowed:
            want = " or ".join(str(a) for a in allowed)
            raise argparse.ArgumentTypeError(
                f"{name}: expected {want} comma-separated numbers, got {text!r}"
            )
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{name}: {text!r} holds a non-finite number")
        return vals

    return parse
