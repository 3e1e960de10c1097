"""Accuracy report of offline processing against the dataset's ground truth (JSON + PNG)."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from tacdex.datasets.estimators import CONTACT_TYPES
from tacdex.datasets.schema import OBJECT_KINDS
from tacdex.datasets.shard import atomic_write_text, temp_path
from tacdex.perception import scoring
from tacdex.sim.frame import SlipState

N_SLIP = len(SlipState)


def line_errors(est_line: np.ndarray, true_line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angle (rad, in [0, pi/2]) and offset (m) errors of (N, 3) contact lines (angle,
    offset, length), by :func:`tacdex.perception.scoring.line_errors`."""
    return scoring.line_errors(est_line[:, 0], est_line[:, 1], true_line[:, 0], true_line[:, 1])


def _stats(values: np.ndarray, scale: float = 1.0) -> dict[str, float | int]:
    v = values[np.isfinite(values)] * scale
    if v.size == 0:
        return {"n": 0, "median": math.nan, "p95": math.nan}
    return {"n": int(v.size), "median": float(np.median(v)), "p95": float(np.percentile(v, 95))}


def true_contact_types(truth: dict[str, np.ndarray]) -> np.ndarray:
    """Every frame's true contact type, as a results file's ``contact_type`` code
    (:data:`~tacdex.datasets.estimators.CONTACT_TYPES`), by
    :func:`tacdex.perception.scoring.contact_types` (``tacdex eval``'s rule): none without
    contact, line where the simulator gives a contact line, else point for a sphere and
    patch for the rest (a box face)."""
    names = scoring.contact_types(
        truth["slip_state"] != SlipState.NONE,
        np.all(np.isfinite(truth["contact_line"]), axis=1),
        truth["object_kind"] == OBJECT_KINDS.index("sphere"),
    )
    codes = np.zeros(names.shape, np.int64)
    for code, name in enumerate(CONTACT_TYPES):
        codes[names == name] = code
    return codes


def _subset_metrics(
    est: dict[str, np.ndarray], truth: dict[str, np.ndarray], sel: np.ndarray
) -> dict:
    true_contact = truth["slip_state"][sel] != SlipState.NONE
    touching = sel & (truth["contact_type"] != CONTACT_TYPES.index("none"))
    both = sel & np.all(np.isfinite(truth["contact_line"]), axis=1)
    found = both & np.all(np.isfinite(est["line"]), axis=1)
    angle, offset = line_errors(est["line"][found], truth["contact_line"][found])
    slip_known = sel & (est["slip_state"] >= 0)
    out = {
        "frames": int(sel.sum()),
        "contact_accuracy": float(np.mean(est["contact"][sel] == true_contact))
        if sel.any()
        else math.nan,
        # over the frames in contact: the estimated type is the true one
        "contact_type_accuracy": float(
            np.mean(est["contact_type"][touching] == truth["contact_type"][touching])
        )
        if touching.any()
        else math.nan,
        "line_frames": int(both.sum()),
        "line_detection_rate": float(found.sum() / both.sum()) if both.any() else math.nan,
        "line_angle_err_deg": _stats(angle, 180.0 / math.pi),
        "line_offset_err_mm": _stats(offset, 1e3),
        "slip_accuracy": (
            float(np.mean(est["slip_state"][slip_known] == truth["slip_state"][slip_known]))
            if slip_known.any()
            else math.nan
        ),
    }
    return out


def evaluate(est: dict[str, np.ndarray], truth: dict[str, np.ndarray]) -> dict[str, Any]:
    """Metrics of estimates against ground truth, overall and per condition.

    Args:
        est: estimate arrays (fields of ``ESTIMATE_FIELDS``), one row per frame.
        truth: per-frame ``slip_state``, ``contact_line`` and the episode conditions
            ``object_kind``, ``friction``, ``noise_std``, ``press_m``.

    Returns:
        JSON-serialisable metrics: the overall subset metrics, ``slip_confusion`` (rows:
        true state, columns: estimated state, over frames with a slip estimate) and
        ``per_condition`` breakdowns (object kind, friction, image noise, press depth).
    """
    n = truth["slip_state"].shape[0]
    everything = np.ones(n, dtype=bool)
    truth = {**truth, "contact_type": true_contact_types(truth)}  # once, for every subset
    metrics: dict[str, Any] = _subset_metrics(est, truth, everything)
    known = est["slip_state"] >= 0
    confusion = np.zeros((N_SLIP, N_SLIP), dtype=np.int64)
    np.add.at(
        confusion,
        (truth["slip_state"][known].astype(np.int64), est["slip_state"][known].astype(np.int64)),
        1,
    )
    metrics["slip_confusion"] = {
        "labels": [s.name.lower() for s in SlipState],
        "counts": confusion.tolist(),
    }
    per: dict[str, dict[str, Any]] = {"object_kind": {}}
    for code, kind in enumerate(OBJECT_KINDS):
        sel = truth["object_kind"] == code
        if sel.any():
            per["object_kind"][kind] = _subset_metrics(est, truth, sel)
    for key, unit, scale in (
        ("friction", "", 1.0),
        ("noise_std", "", 1.0),
        ("press_m", "_mm", 1e3),
    ):
        values = truth[key]
        cut = float(np.median(values))
        label = f"{key.removesuffix('_m')}{unit}"
        per[label] = {
            f"<= {cut * scale:.3g}": _subset_metrics(est, truth, values <= cut),
            f"> {cut * scale:.3g}": _subset_metrics(est, truth, values > cut),
        }
    metrics["per_condition"] = per
    return metrics


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_report(
    out: str | os.PathLike,
    metrics: dict[str, Any],
    est: dict[str, np.ndarray],
    truth: dict[str, np.ndarray],
) -> dict[str, str]:
    """Write ``<out>.report.json`` and ``<out>.report.png`` beside the results file.

    The PNG shows the line angle and offset error histograms, the slip confusion matrix and
    the line angle error per object kind.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tacdex.viz.confusion import draw_confusion

    out = Path(out)
    json_path = out.with_name(out.stem + ".report.json")
    png_path = out.with_name(out.stem + ".report.png")
    atomic_write_text(json_path, json.dumps(_json_safe(metrics), indent=1) + "\n")

    found = np.all(np.isfinite(est["line"]), axis=1) & np.all(
        np.isfinite(truth["contact_line"]), axis=1
    )
    angle, offset = line_errors(est["line"][found], truth["contact_line"][found])
    fig, axes = plt.subplots(2, 2, figsize=(10, 8))
    axes[0, 0].hist(np.degrees(angle), bins=40, color="tab:blue")
    axes[0, 0].set(title="line angle error", xlabel="deg", ylabel="frames")
    axes[0, 1].hist(offset * 1e3, bins=40, color="tab:orange")
    axes[0, 1].set(title="line offset error", xlabel="mm", ylabel="frames")
    counts = np.asarray(metrics["slip_confusion"]["counts"], dtype=float)
    labels = metrics["slip_confusion"]["labels"]
    draw_confusion(axes[1, 0], counts, labels)
    kinds = metrics["per_condition"]["object_kind"]
    names = list(kinds)
    medians = [kinds[k]["line_angle_err_deg"]["median"] for k in names]
    axes[1, 1].bar(names, [m if math.isfinite(m) else 0.0 for m in medians], color="tab:green")
    for i, m in enumerate(medians):
        if not math.isfinite(m):
            axes[1, 1].text(i, 0.0, "no line", ha="center", va="bottom")
    axes[1, 1].set(title="median line angle error per object", ylabel="deg")
    fig.tight_layout()
    tmp = temp_path(png_path)
    fig.savefig(tmp, format="png", dpi=80)
    plt.close(fig)
    os.replace(tmp, png_path)
    return {"json": str(json_path), "png": str(png_path)}
