"""Trace one push trial: does the box turn with the palm, and where does the palm touch it?

Runs trial ``--trial`` of the ``tacdex trial --primitive push`` protocol (seed ``--seed``,
feedback ``--feedback``) and records, at every ``--every``-th sensor frame of the push
(phase ``execute``): the palm's heading (its z axis, deg), the box's yaw (deg, truth), and
pybullet's palm-box contact points in the box frame (mm on the rear face: x = -half depth,
y across the face) with their normal and friction forces (N). Prints one JSON object with
those samples and a summary:

- ``palm_turn_deg`` / ``box_turn_deg``: heading change of the palm and of the box over the
  push, and ``box_over_palm_turn``, their ratio (1 when the box turns with the palm);
- ``max_yaw_lag_deg``: the largest palm-minus-box heading difference;
- ``contact_y_mm``: the median across-face coordinate of the contact's centre of pressure
  (0 = face centre; +-half the pad = the pad's rim), and ``contact_y_spread_mm``, how far
  the contact point moved along the face (the pad sliding on the face);
- the trial's outcome (success, final position and rotation errors).

``--centred`` puts the palm on the face centre (``palm_offset_m=0``), as pushes were planned
before :func:`~tacdex.control.primitives.push.push_palm_offset_m`.

Usage: python benchmarks/push_trace.py [--trial K] [--seed S] [--feedback F] [--every N]
[--centred]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np


def _yaw_deg(R: np.ndarray) -> float:
    return math.degrees(math.atan2(R[1, 0], R[0, 0]))


def trace(
    trial: int, seed: int, feedback: str, every: int, centred: bool = False
) -> dict[str, object]:
    """The push trace of one trial (see the module docstring)."""
    import functools

    import tacdex.control.primitives as primitives
    from tacdex.control.trials import TrialConfig, run_one

    if centred:  # every push plan (task, probe re-plan) with the palm on the face centre
        primitives.push_plan = functools.partial(primitives.push_plan, palm_offset_m=0.0)

    samples: list[dict[str, object]] = []
    last = ["approach"]

    def hook(info: dict[str, object]) -> None:
        prev, state = last[0], str(info["state"])
        last[0] = state
        if state == "approach" and prev != "approach":
            samples.clear()  # the probing touch is over: the push itself starts
        if state != "execute":
            return
        X_WS = np.asarray(info["X_WS"][0])
        X_WO = np.asarray(info["truth"])
        z = X_WS[:3, 2]  # the push palm's z axis points along the heading
        pts = np.asarray(info["palm_contacts_W"][0])
        X_OW = np.linalg.inv(X_WO)
        on_box = (pts[:, :3] @ X_OW[:3, :3].T + X_OW[:3, 3]) * 1e3 if len(pts) else pts
        normal = pts[:, 3] if len(pts) else np.zeros(0)
        cop_y = float(normal @ on_box[:, 1] / normal.sum()) if normal.sum() > 0 else math.nan
        samples.append(
            {
                "t_s": round(float(info["t_s"]), 3),
                "palm_heading_deg": round(math.degrees(math.atan2(z[1], z[0])), 2),
                "box_yaw_deg": round(_yaw_deg(X_WO), 2),
                "contact_cop_y_mm": None if math.isnan(cop_y) else round(cop_y, 1),
                "contact_points_mm": [[round(v, 1) for v in p[:2]] for p in on_box],
                "normal_force_n": round(float(normal.sum()), 3),
                "friction_force_n": round(float(pts[:, 4].sum()) if len(pts) else 0.0, 3),
                "sensor_sees_contact": bool(info["estimates"][0].in_contact),
            }
        )

    cfg = TrialConfig(primitive="push", n=max(trial + 1, 1), feedback=feedback, seed=seed)
    result = run_one("push", feedback, seed, cfg, trial, hook)
    palm = np.array([s["palm_heading_deg"] for s in samples])
    box = np.array([s["box_yaw_deg"] for s in samples])
    cop = np.array([s["contact_cop_y_mm"] for s in samples if s["contact_cop_y_mm"] is not None])
    palm_turn = float(palm.max() - palm.min()) if len(palm) else math.nan
    box_turn = float(box.max() - box.min()) if len(box) else math.nan
    return {
        "trial": trial,
        "seed": seed,
        "feedback": feedback,
        "palm": "centred" if centred else "offset",
        "frames": len(samples),
        "summary": {
            "palm_turn_deg": round(palm_turn, 2),
            "box_turn_deg": round(box_turn, 2),
            "box_over_palm_turn": round(box_turn / palm_turn, 3) if palm_turn > 0 else None,
            "max_yaw_lag_deg": round(float(np.max(np.abs(palm - box))), 2) if len(box) else None,
            "contact_y_mm": round(float(np.median(cop)), 1) if len(cop) else None,
            "contact_y_spread_mm": round(float(np.ptp(cop)), 1) if len(cop) else None,
            "sensor_saw_contact_frames": sum(bool(s["sensor_sees_contact"]) for s in samples),
            "success": bool(result.success),
            "pos_err_mm": round(result.pos_err_m * 1e3, 2),
            "rot_err_deg": round(math.degrees(result.rot_err_rad), 2),
        },
        "samples": samples[::every],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trial", type=int, default=2, help="trial index (0-based)")
    ap.add_argument("--seed", type=int, default=7, help="the trial protocol's master seed")
    ap.add_argument("--feedback", default="tactile", choices=("tactile", "none", "oracle"))
    ap.add_argument("--every", type=int, default=12, help="keep every N-th push frame")
    ap.add_argument("--centred", action="store_true", help="palm on the face centre")
    args = ap.parse_args()
    if args.trial < 0 or args.every < 1:
        ap.error("--trial must be >= 0 and --every >= 1")
    from tacdex.cli import quiet_import_pybullet

    quiet_import_pybullet()
    print(json.dumps(trace(args.trial, args.seed, args.feedback, args.every, args.centred)))


if __name__ == "__main__":
    main()
