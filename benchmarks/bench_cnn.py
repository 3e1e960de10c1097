"""CNN vs OpenCV estimators on fresh held-out episodes: accuracy, hard images, latency.

    python benchmarks/bench_cnn.py --seed 1000 --n 20 [--contact C.pt --slip S.pt --head H.npz]

Renders ``n`` held-out episodes (:func:`tacdex.perception.scenarios.sample_cases`, the
``tacdex eval`` scenarios), runs both estimator families on every frame (images, reference
and scale only), once as rendered and once under the ``--hard`` corruption
(:func:`tacdex.perception.cnn.augment.harden_episode`: strong noise, uneven light, blur,
JPEG, 15 % of the markers painted out in every frame), and prints one JSON object: line
angle / offset errors, slip accuracy, the fraction of gross-slip events flagged as partial
slip first, per-frame latency at batch 1 on one thread (wall and CPU time of the calling
thread: the CPU figure is the one that does not grow when other jobs share the machine),
and batched throughput on one thread: contact only (``estimate_contacts``) and contact plus
slip (``estimate_sequence``, the ``dataset process`` path); ratios are CNN / OpenCV.
``model_ms_batch1`` times each model alone at batch 1 under each inference runtime
(:mod:`tacdex.perception.cnn.runtime`).
``contact_type_confusion_rows_truth`` counts the frames by true contact type (rows: none,
point, line, patch; a line where the simulator gives a contact line, else point for a sphere
and patch for a box face) and estimated type (columns, the same order), and
``contact_type_accuracy`` is the share of the frames in contact typed right.
``line_frames_found_by_both`` compares the angle errors on the frames where both families
found a line (the overall medians charge a family for the harder frames only it finds).
``no_contact`` gives each family's false-contact rate on frames of the same sensors with
the object held clear of the gel (:func:`tacdex.perception.scenarios.render_clear`, under
the same ``--hard`` look as their episode), as ``tacdex eval`` reports it.
``cnn_verify_lines_off`` gives the CNN's line figures with ``verify_lines=False`` (the
network's line kept where the image does not confirm it), and ``cnn_unconfirmed_lines``
counts those withheld lines and their median angle error, beside the confirmed ones'.
``--contact`` / ``--slip`` / ``--head`` score candidate CNN checkpoints in place of the
shipped ones (choose them on development seeds; the reported sets are for figures);
``--refine KEY=VALUE`` (repeatable) sets a field of the line refinement's
:class:`~tacdex.perception.cnn.refine.RefineConfig` (``--refine along_sigma_noisy_px=4``
gives the refinement as it was before the twenty-fifth session, and with ``--refine
max_band_mm=4 --refine iterations=2`` before the twenty-fourth) and
``--line-bias-noisy B`` the line bias of noisy frames (the third of
``CONTACT_TYPE_BIAS_NOISY``; 1.25 before that session).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time

import numpy as np
import torch

from tacdex.errors import ConfigError
from tacdex.perception import load_estimator
from tacdex.perception.cnn.augment import harden_eval_episode
from tacdex.perception.cnn.estimator import (
    CONTACT_TYPE_BIAS,
    CONTACT_TYPE_BIAS_NOISY,
    CNNEstimator,
)
from tacdex.perception.cnn.refine import LineRefiner, RefineConfig
from tacdex.perception.contact import CONTACT_TYPES
from tacdex.perception.evaluation import (
    CLEAR_FRAMES,
    false_contacts,
    line_errors,
    slip_event,
    true_contact_type,
)
from tacdex.perception.scenarios import render_case, render_clear, sample_cases
from tacdex.perception.scoring import error_stats
from tacdex.sim.frame import TactileFrame


def run(
    estimator, episodes: list[list[TactileFrame]], tips: list[bool]
) -> tuple[dict[str, object], np.ndarray]:
    """Accuracy figures of one estimator over rendered episodes (``tips``: which episodes
    press a curved tip, a sphere), and its angle error (deg) per frame with a true line (NaN
    where it found none)."""
    ang, off, lat, cpu, stages = [], [], [], [], {}
    per_frame = []  # angle error (deg) per frame with a true line, NaN where none was found
    conf = np.zeros((4, 4), np.int64)
    types = np.zeros((len(CONTACT_TYPES),) * 2, np.int64)
    events = early = phase_events = phase_early = missed = line_frames = 0
    for frames, tip in zip(episodes, tips, strict=True):
        estimator.reset()
        pred = []
        for f in frames:
            t0, c0 = time.perf_counter(), time.thread_time()
            e = estimator.estimate(f)
            lat.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
            for k, v in e.latency_ms.items():
                stages.setdefault(k, []).append(v)
            truth = np.asarray(f.contact_line)
            if np.all(np.isfinite(truth)):
                line_frames += 1
                if e.contact.line is None:
                    missed += 1
                    per_frame.append(math.nan)
                else:
                    da, do = line_errors(
                        e.contact.line.angle_rad, e.contact.line.offset_m, truth[0], truth[1]
                    )
                    ang.append(math.degrees(da))
                    off.append(do * 1e3)
                    per_frame.append(math.degrees(da))
            pred.append(int(e.slip.state))
            conf[int(f.slip_state), int(e.slip.state)] += 1
            truth_type = CONTACT_TYPES.index(true_contact_type(f, tip))
            types[truth_type, CONTACT_TYPES.index(e.contact.type)] += 1
        event = slip_event([int(f.slip_state) for f in frames], pred)
        if event is not None:
            events += 1
            early += event.early
            phase_events += event.partial_phase
            phase_early += event.early and event.partial_phase

    summary = {
        "line_angle_err_deg": error_stats(ang),
        "line_offset_err_mm": error_stats(off),
        "line_detection_rate": None if not line_frames else 1 - missed / line_frames,
        "slip_accuracy": float(np.trace(conf) / conf.sum()),
        "partial_before_gross": None if not events else early / events,
        "gross_events": events,
        # the same over the events with a true partial-slip phase (evaluation.SlipEvent)
        "partial_before_gross_with_partial_phase": None
        if not phase_events
        else phase_early / phase_events,
        "gross_events_with_partial_phase": phase_events,
        "slip_confusion_rows_truth": conf.tolist(),
        # over the frames in contact (rows 1-3): the estimated type is the true one
        "contact_type_accuracy": float(np.trace(types[1:, 1:]) / max(types[1:].sum(), 1)),
        "contact_type_confusion_rows_truth": types.tolist(),
        "latency_ms_median": float(np.median(lat)),
        "latency_cpu_ms_median": float(np.median(cpu)),
        "latency_ms_median_by_stage": {k: float(np.median(v)) for k, v in stages.items()},
    }
    return summary, np.array(per_frame)


def false_contact_rate(estimator, clear: list[list[TactileFrame]]) -> float | None:
    """Fraction of no-contact frames (one sequence per sensor) reported as contact."""
    frames = sum(map(len, clear))
    return sum(false_contacts(estimator, seq) for seq in clear) / frames if frames else None


def common_frames(a: np.ndarray, b: np.ndarray) -> dict[str, object]:
    """Angle error medians over the line frames both families found a line on (``a``: the
    CNN's per-frame angle errors, ``b``: OpenCV's, on the same frames): a family that finds
    lines on more (harder) frames is not charged for them here."""
    both = np.isfinite(a) & np.isfinite(b)
    if not both.any():
        return {"frames": 0, "cnn_angle_median": None, "opencv_angle_median": None}
    return {
        "frames": int(both.sum()),
        "cnn_angle_median": float(np.median(a[both])),
        "opencv_angle_median": float(np.median(b[both])),
    }


def unconfirmed(verified: np.ndarray, raw: np.ndarray) -> dict[str, object]:
    """The lines the CNN withholds because the image does not confirm them: per-frame angle
    errors (deg, NaN: no line) with ``verify_lines`` on (``verified``) and off (``raw``)."""
    held = np.isnan(verified) & np.isfinite(raw)
    kept = np.isfinite(verified)
    return {
        "frames": int(held.sum()),
        "angle_err_median_deg": float(np.median(raw[held])) if held.any() else None,
        "confirmed_angle_err_median_deg": float(np.median(verified[kept])) if kept.any() else None,
    }


def model_latency(calls: int = 200) -> dict[str, dict[str, float]]:
    """CPU ms per batch-1 call of each shipped model under each inference runtime (best of
    three rounds of ``calls``; the runtimes interleaved, one thread)."""
    from tacdex.perception.cnn.checkpoint import load_checkpoint
    from tacdex.perception.cnn.estimator import SHIPPED
    from tacdex.perception.cnn.runtime import compile_model, onnxruntime_available

    backends = ["onnxruntime", "torchscript"] if onnxruntime_available() else ["torchscript"]
    out: dict[str, dict[str, float]] = {b: {} for b in backends}
    for kind, path in SHIPPED.items():
        model, _ = load_checkpoint(path, kind)
        x = np.random.default_rng(0).standard_normal((1, model.channels, model.size, model.size))
        x = x.astype(np.float32)
        runs = {b: compile_model(model, b, threads=1)[0] for b in backends}
        best = dict.fromkeys(backends, math.inf)
        for _ in range(3):
            for b, run in runs.items():
                run(x)
                c0 = time.thread_time()
                for _ in range(calls):
                    run(x)
                best[b] = min(best[b], (time.thread_time() - c0) / calls * 1e3)
        for b in backends:
            out[b][kind] = best[b]
    return out


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b in (None, 0) else a / b


def refine_config(pairs: list[str], parser: argparse.ArgumentParser) -> RefineConfig:
    """A :class:`RefineConfig` with the ``KEY=VALUE`` fields of ``--refine`` set; a bad key
    or value is a parser error naming it."""
    try:
        return RefineConfig.with_overrides(pairs)
    except ConfigError as exc:
        parser.error(f"--refine: {exc}")  # exits


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--n", type=int, default=20)
    p.add_argument(
        "--slip-network",
        choices=["frame", "markers"],
        default=None,
        help="the OpenCV path's slip network (SlipConfig.network; default markers)",
    )
    p.add_argument("--contact", default=None, help="contact checkpoint (default: the shipped one)")
    p.add_argument("--slip", default=None, help="slip checkpoint (default: the shipped one)")
    p.add_argument(
        "--head", default=None, help="temporal slip head .npz (default: the shipped one)"
    )
    p.add_argument(
        "--refine",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a RefineConfig field of the CNN's line refinement, e.g. max_band_mm=4 (repeatable)",
    )
    p.add_argument(
        "--line-bias-noisy",
        type=float,
        default=None,
        help="the contact-type line bias of noisy frames (default CONTACT_TYPE_BIAS_NOISY's)",
    )
    args = p.parse_args(argv)
    refine = refine_config(args.refine, p)
    torch.set_num_threads(1)
    cases = sample_cases(args.seed, args.n)
    tips = [c.scenario.object == "sphere" for c in cases]
    normal = [render_case(c) for c in cases]
    clear = {"normal": [render_clear(c, CLEAR_FRAMES) for c in cases], "hard": []}
    hard = []
    for i, (c, frames) in enumerate(zip(cases, normal, strict=True)):
        # one look for the episode and its clear frames, as tacdex eval --hard draws it
        h, hc = harden_eval_episode(c, args.seed, i, frames, clear["normal"][i])
        hard.append(h)
        clear["hard"].append(hc)
    out: dict[str, object] = {
        "seed": args.seed,
        "episodes": args.n,
        "frames": sum(map(len, normal)),
        "models": {"contact": args.contact, "slip": args.slip, "head": args.head},
        "refine": dataclasses.asdict(refine),
    }
    models = {"contact_path": args.contact, "slip_path": args.slip, "temporal": args.head or True}
    noisy = list(CONTACT_TYPE_BIAS_NOISY)
    if args.line_bias_noisy is not None:
        noisy[CONTACT_TYPES.index("line")] = args.line_bias_noisy
    models["type_bias"] = (CONTACT_TYPE_BIAS, tuple(noisy))
    out["type_bias"] = {"clean": list(CONTACT_TYPE_BIAS), "noisy": noisy}
    cnn = CNNEstimator(**models)
    raw_lines = CNNEstimator(verify_lines=False, **models)
    for estimator in (cnn, raw_lines):
        estimator.refiner = LineRefiner(refine)
    for name, eps in (("normal", normal), ("hard", hard)):
        opencv = load_estimator("opencv", args.slip_network)
        (o, o_ang), (c, c_ang) = run(opencv, eps, tips), run(cnn, eps, tips)
        r, r_ang = run(raw_lines, eps, tips)
        res = {"opencv": o, "cnn": c}
        res["no_contact"] = {
            "frames": sum(map(len, clear[name])),
            "opencv_false_contact_rate": false_contact_rate(opencv, clear[name]),
            "cnn_false_contact_rate": false_contact_rate(cnn, clear[name]),
        }
        res["line_frames_found_by_both"] = common_frames(c_ang, o_ang)
        res["cnn_verify_lines_off"] = {
            k: r[k] for k in ("line_angle_err_deg", "line_offset_err_mm", "line_detection_rate")
        }
        res["cnn_unconfirmed_lines"] = unconfirmed(c_ang, r_ang)
        res["ratio_cnn_over_opencv"] = {
            "angle_median": _ratio(
                c["line_angle_err_deg"]["median"], o["line_angle_err_deg"]["median"]
            ),
            "offset_median": _ratio(
                c["line_offset_err_mm"]["median"], o["line_offset_err_mm"]["median"]
            ),
            "slip_accuracy": _ratio(c["slip_accuracy"], o["slip_accuracy"]),
            "latency": _ratio(c["latency_ms_median"], o["latency_ms_median"]),
            "latency_cpu": _ratio(c["latency_cpu_ms_median"], o["latency_cpu_ms_median"]),
        }
        out[name] = res
    # batched throughput (the dataset-processing path), one thread, CPU time
    eps = normal[:4]
    ref, mm = eps[0][0].rgb_ref, eps[0][0].mm_per_px
    cnn.estimate_contacts([f.rgb for f in eps[0][:8]], ref, mm)
    n_frames = sum(map(len, eps))
    c0 = time.thread_time()
    for e in eps:
        cnn.estimate_contacts([f.rgb for f in e], e[0].rgb_ref, mm)
    out["cnn_batched_contact_frames_per_s"] = n_frames / (time.thread_time() - c0)
    c0 = time.thread_time()
    for e in eps:
        cnn.estimate_sequence([f.rgb for f in e], e[0].rgb_ref, mm, [f.t_s for f in e])
    out["cnn_batched_sequence_frames_per_s"] = n_frames / (time.thread_time() - c0)
    out["model_ms_batch1"] = model_latency()
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
