"""Where do tactile pivots miss? Per-trial final error split along and across the pivot axis.

Runs trials ``--first`` .. ``--last - 1`` of the ``tacdex trial --primitive pivot`` protocol
(seed ``--seed``, feedback ``--feedback``) and prints one JSON line per trial, then a summary
line. Per trial, from the hook's frames (ground truth is used here for the analysis only;
the loop never sees it):

- ``tip_err_mm`` / ``axis_err_mm``: the box's final planar position minus the goal's, along
  the tipping direction (start -> goal) and along the pivot axis (across it), in mm;
- ``probe_tip_mm`` / ``probe_axis_mm``: the same split of the probing touch's located box
  (its last estimate before it lets go) minus the true box then;
- ``est_axis_jump_mm``: the largest one-frame jump of the estimate's axial error during
  the pivot (the loop's correction acts on such a jump as if the box had moved);
- ``shift_tip_mm``: how far along the tipping direction the goal lies past where a pure
  pivot of the trial's true box from its true start lands (what the plan must add by
  pushing or sliding the box: positive ahead, negative behind);
- the trial's outcome (``success``, ``pos_err_mm``, ``rot_err_deg``, ``dropped``).

The summary counts the misses by their larger component (``axis``, ``tip``, ``rot``,
``drop``), and trials and successes by ``shift_tip_mm`` (``behind``: under -3 mm, ``small``,
``ahead``: over 3 mm).

Usage: python benchmarks/pivot_errors.py [--first 0] [--last 40] [--trials I,J,...]
[--seed 7] [--feedback tactile]; or ``--trial-log FILE`` (the stderr of ``tacdex trial
--primitive pivot``): no trials run, each logged trial's outcome with its ``shift_tip_mm``
(from its drawn box and start) and the ``by_shift`` summary.
"""

from __future__ import annotations

import argparse
import json
import math
import re

import numpy as np


def _split(d_xy: np.ndarray, tip: np.ndarray) -> tuple[float, float]:
    """(along tip, along axis) components of a planar vector, mm."""
    axis = np.array([-tip[1], tip[0]])
    return round(float(d_xy @ tip) * 1e3, 2), round(float(d_xy @ axis) * 1e3, 2)


def _tip_direction(task) -> np.ndarray:
    """Unit vector (x, y) from the task's start to its goal: the tipping direction."""
    tip = np.array([task.goal.x_m - task.start.x_m, task.goal.y_m - task.start.y_m])
    return tip / np.linalg.norm(tip)


def trial_errors(trial: int, seed: int, feedback: str, n: int) -> dict[str, object]:
    """One trial's outcome and its error split (see the module docstring)."""
    from tacdex.control.placements import PlanarPose
    from tacdex.control.tasks import default_task
    from tacdex.control.trials import TrialConfig, run_one

    task = default_task("pivot")
    tip = _tip_direction(task)
    probe_last: dict[str, np.ndarray] = {}
    axial: list[float] = []
    last: dict[str, np.ndarray] = {}

    def hook(d: dict) -> None:
        truth, est = d["truth"], d["X_est"]
        last["truth"] = truth
        last.setdefault("start", truth)
        last.setdefault("size", np.asarray(d["size_m"], float))
        if len(d["X_WS"]) == 1:  # the probing touch (one palm)
            if d["state"] in ("press", "execute"):
                probe_last.update(est=est, truth=truth)
        elif d["state"] == "execute":
            axial.append(_split(est[:2, 3] - truth[:2, 3], tip)[1])

    cfg = TrialConfig("pivot", n=n, feedback=feedback, seed=seed)
    r = run_one("pivot", feedback, seed, cfg, trial, hook=hook)
    goal = np.array([task.goal.x_m, task.goal.y_m])
    tip_err, axis_err = _split(last["truth"][:2, 3] - goal, tip)
    out: dict[str, object] = {
        "trial": trial,
        "success": bool(r.success),
        "pos_err_mm": round(r.pos_err_m * 1e3, 2),
        "rot_err_deg": round(math.degrees(r.rot_err_rad), 2),
        "dropped": bool(r.dropped),
        "tip_err_mm": tip_err,
        "axis_err_mm": axis_err,
    }
    if probe_last:
        p_tip, p_axis = _split(probe_last["est"][:2, 3] - probe_last["truth"][:2, 3], tip)
        out.update(probe_tip_mm=p_tip, probe_axis_mm=p_axis)
    if len(axial) > 1:
        out["est_axis_jump_mm"] = round(float(np.max(np.abs(np.diff(axial)))), 2)
    X0 = last["start"]
    start = PlanarPose.from_rotation(float(X0[0, 3]), float(X0[1, 3]), X0[:3, :3])
    out["shift_tip_mm"] = round(_shift_tip(task, start, last["size"], tip) * 1e3, 2)
    return out


def _shift_tip(task, start, size_m: np.ndarray, tip: np.ndarray) -> float:
    """Goal minus a pure pivot's landing of the box (true ``start`` PlanarPose, true size),
    along ``tip`` (m)."""
    from tacdex.control.placements import Box
    from tacdex.control.primitives.pivot import pivot_result

    land = pivot_result(Box(tuple(size_m), task.box.mass_kg), start, "+x")
    return float(np.array([task.goal.x_m - land.x_m, task.goal.y_m - land.y_m]) @ tip)


def miss_kind(row: dict[str, object]) -> str | None:
    """Why a trial missed: ``drop``, ``rot`` (over 2 deg), or the larger of ``axis`` /
    ``tip``; None for a success."""
    if row["success"]:
        return None
    if row["dropped"]:
        return "drop"
    if float(row["pos_err_mm"]) <= 3.0:
        return "rot"
    return "axis" if abs(float(row["axis_err_mm"])) > abs(float(row["tip_err_mm"])) else "tip"


def _by_shift(rows: list[dict[str, object]]) -> dict[str, dict[str, int]]:
    """Trials and successes split by ``shift_tip_mm``: ``behind`` (< -3 mm), ``small``,
    ``ahead`` (> 3 mm)."""
    out = {name: {"trials": 0, "successes": 0} for name in ("behind", "small", "ahead")}
    for r in rows:
        v = float(r["shift_tip_mm"])
        part = out["behind" if v < -3.0 else "ahead" if v > 3.0 else "small"]
        part["trials"] += 1
        part["successes"] += bool(r["success"])
    return out


_LOG_LINE = re.compile(
    r"trial (\d+)/\d+: success=(True|False) pos_err_mm=([\d.]+) rot_err_deg=([\d.]+)"
    r" aborted=(True|False) dropped=(True|False)"
)


def log_rows(path: str, seed: int) -> list[dict[str, object]]:
    """Per-trial rows from a ``tacdex trial --primitive pivot`` stderr log (its 1-based
    "trial K/N" lines; trial numbers here count from 0), each with ``shift_tip_mm`` from
    the trial's drawn box and start (the protocol's draws, without running the trial)."""
    from tacdex.control.tasks import default_task
    from tacdex.control.trials import TrialConfig, trial_world

    task = default_task("pivot")
    tip = _tip_direction(task)
    rows = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            m = _LOG_LINE.match(line.strip())
            if m is None:
                continue
            k = int(m[1]) - 1
            base, start = trial_world(task, seed, TrialConfig("pivot", n=k + 1, seed=seed), k)
            shift = _shift_tip(task, start, np.asarray(base.box_size_m, float), tip)
            rows.append(
                {
                    "trial": k,
                    "success": m[2] == "True",
                    "pos_err_mm": float(m[3]),
                    "rot_err_deg": float(m[4]),
                    "aborted": m[5] == "True",
                    "dropped": m[6] == "True",
                    "shift_tip_mm": round(shift * 1e3, 2),
                }
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--first", type=int, default=0, help="first trial index")
    ap.add_argument("--last", type=int, default=40, help="one past the last trial index")
    ap.add_argument("--seed", type=int, default=7, help="protocol seed (as tacdex trial)")
    ap.add_argument("--feedback", default="tactile", choices=("tactile", "none", "oracle"))
    ap.add_argument(
        "--trials", default=None, metavar="I,J,...", help="these trial indices instead of a range"
    )
    ap.add_argument(
        "--trial-log",
        default=None,
        metavar="FILE",
        help="split the trials of a `tacdex trial --primitive pivot` stderr log by shift "
        "instead of running trials",
    )
    args = ap.parse_args()
    if args.trial_log is not None:
        rows = log_rows(args.trial_log, args.seed)
        if not rows:
            ap.error(f"--trial-log: no 'trial K/N: ...' lines in {args.trial_log}")
        for r in rows:
            print(json.dumps(r))
        missed = [r["trial"] for r in rows if not r["success"]]
        summary = {"trials": len(rows), "successes": len(rows) - len(missed), "missed": missed}
        print(json.dumps({"summary": {**summary, "by_shift": _by_shift(rows)}}))
        return
    if not 0 <= args.first < args.last:
        ap.error("need 0 <= --first < --last")
    trials = range(args.first, args.last)
    if args.trials is not None:
        try:
            trials = [int(v) for v in args.trials.split(",")]
        except ValueError:
            ap.error(f"--trials: expected comma-separated integers, got {args.trials!r}")
        if not trials or min(trials) < 0:
            ap.error("--trials: expected trial indices >= 0")
    rows = []
    for k in trials:
        row = trial_errors(k, args.seed, args.feedback, max(trials) + 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    kinds = [miss_kind(r) for r in rows]
    jumps = [float(r["est_axis_jump_mm"]) for r in rows if "est_axis_jump_mm" in r]
    summary = {
        "trials": len(rows),
        "successes": sum(bool(r["success"]) for r in rows),
        "misses": {k: kinds.count(k) for k in ("axis", "tip", "rot", "drop") if k in kinds},
        "axis_err_mm_abs_median": round(float(np.median([abs(r["axis_err_mm"]) for r in rows])), 2),
        "tip_err_mm_abs_median": round(float(np.median([abs(r["tip_err_mm"]) for r in rows])), 2),
        "est_axis_jump_mm_median": round(float(np.median(jumps)), 2) if jumps else None,
        "by_shift": _by_shift(rows),
    }
    print(json.dumps({"summary": summary}))


if __name__ == "__main__":
    main()
