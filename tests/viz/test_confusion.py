"""The reports' confusion matrix: every count written on its cell, readable on any shade."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba

from tacdex.errors import InputError
from tacdex.viz.confusion import draw_confusion


def test_each_count_is_written_on_its_cell_in_a_colour_that_stands_out():
    counts = np.array([[52, 0, 1], [3, 11, 4], [0, 1, 24]])
    fig, ax = plt.subplots()
    try:
        draw_confusion(ax, counts, ["stick", "partial", "gross"])
        cells = {(round(t.get_position()[1]), round(t.get_position()[0])): t for t in ax.texts}
        image = ax.images[0]
        for (i, j), text in cells.items():
            assert text.get_text() == str(counts[i, j])
            # the text's luminance is far from its cell's colour's under the colour map
            cell = np.asarray(image.cmap(image.norm(counts[i, j]))[:3])
            ink = np.asarray(to_rgba(text.get_color())[:3])
            luma = np.array([0.299, 0.587, 0.114])
            assert abs(float(luma @ cell - luma @ ink)) > 0.35, (i, j, text.get_color())
        assert len(cells) == counts.size
        assert [t.get_text() for t in ax.get_xticklabels()] == ["stick", "partial", "gross"]
    finally:
        plt.close(fig)


def test_a_matrix_that_does_not_match_its_labels_is_refused():
    fig, ax = plt.subplots()
    try:
        with pytest.raises(InputError, match="3 x 3"):
            draw_confusion(ax, np.zeros((4, 4)), ["a", "b", "c"])
    finally:
        plt.close(fig)
