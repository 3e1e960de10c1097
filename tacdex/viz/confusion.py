"""The slip-state confusion matrix of the evaluation and dataset reports (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from tacdex.errors import InputError


def draw_confusion(
    ax: Any,
    counts: np.ndarray,
    labels: Sequence[str],
    title: str = "slip state confusion",
    xlabel: str = "estimated",
    ylabel: str = "true",
) -> None:
    """Draw a confusion matrix on the matplotlib axes ``ax``: rows the true classes,
    columns the estimated ones, each cell's count written on it (white on the darker
    half of the colour scale, so every count stays readable)."""
    counts = np.asarray(counts, dtype=float)
    if counts.ndim != 2 or counts.shape != (len(labels), len(labels)):
        raise InputError(
            f"a confusion matrix of {len(labels)} labels must be {len(labels)} x "
            f"{len(labels)}, got shape {counts.shape}"
        )
    top = max(float(counts.max()), 1.0)
    ax.imshow(counts, cmap="Blues", vmin=0.0, vmax=top)
    for i in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            colour = "white" if counts[i, j] > 0.5 * top else "black"
            ax.text(j, i, f"{int(counts[i, j])}", ha="center", va="center", color=colour)
    ax.set_xticks(range(len(labels)), labels)
    ax.set_yticks(range(len(labels)), labels)
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
