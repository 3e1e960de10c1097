"""Where each estimator family misses contact lines, and the CNN's refinement replayed.

    python benchmarks/cnn_line_replay.py --seeds 2000-2005 --n 12 [--hard] [--opencv]
        [--config KEY=VALUE[,KEY=VALUE ...]] ...

Renders the ``tacdex eval`` episodes of each seed (``--hard``: under the same corruption
as ``tacdex eval --hard`` and ``bench_cnn.py`` draw it), runs the CNN's contact model once
on every frame with a true contact line and keeps its decoded, unrefined contact with the
half-resolution images; then re-runs only the line refinement
(:class:`~tacdex.perception.cnn.refine.LineRefiner`), under the shipped
:class:`~tacdex.perception.cnn.refine.RefineConfig` and under each ``--config`` (fields
set as ``bench_cnn.py --refine`` sets them), at a second or two a configuration where
``bench_cnn.py`` takes a minute a seed. For the shipped settings its figures are
``bench_cnn.py``'s CNN line figures to the last digit.

Prints one JSON object: for every configuration and seed, the line detection rate, the
angle (deg) and offset (mm) error median and p95 over the lines found, and the CNN's
misses by cause: ``absent`` (the presence logit under its threshold), ``typed`` (another
contact type), ``withheld`` (the refinement did not confirm the network's line); ``mean``
averages the seeds' figures. ``--opencv`` also runs the OpenCV estimator on the same
frames and gives its figures, and ``only_cnn_missed`` / ``only_opencv_missed``: the line
frames one family finds and the other does not.

Choose refinement settings on development seeds (2000-2005); the reported sets are for
figures.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from tacdex.errors import ConfigError
from tacdex.perception import load_estimator
from tacdex.perception.cnn.augment import harden_eval_episode
from tacdex.perception.cnn.estimator import CNNEstimator
from tacdex.perception.cnn.refine import LineRefiner, RefineConfig
from tacdex.perception.contact import ContactEstimate
from tacdex.perception.evaluation import line_errors
from tacdex.perception.scenarios import render_case, sample_cases
from tacdex.perception.scoring import error_stats
from tacdex.perception.slip_fit import parse_seeds
from tacdex.sim.frame import TactileFrame

CAUSES = ("absent", "typed", "withheld")


@dataclass
class LineFrame:
    """One frame with a true contact line, as the CNN's contact model saw it."""

    seed: int
    episode: int
    truth: np.ndarray  # (angle_rad, offset_m, length_m) from the simulator
    mm_per_px: float
    rgb_ref: np.ndarray  # the episode's reference (shared by its frames)
    half: np.ndarray  # the frame at half resolution
    ref_half: np.ndarray  # the reference at half resolution (shared by the episode)
    contact: ContactEstimate  # decoded from the network's outputs, not refined
    noise: float  # the frame's noise level (the estimator's Preprocessor.noise)
    opencv: tuple[float, float] | None = None  # OpenCV's (angle deg, offset mm) errors


def rendered(seed: int, n: int, hard: bool) -> list[list[TactileFrame]]:
    """The eval episodes of ``seed`` (``hard``: with the eval's ``--hard`` corruption)."""
    out = []
    for i, case in enumerate(sample_cases(seed, n)):
        frames = render_case(case)
        if hard:  # the look tacdex eval --hard draws (its clear frames leave these the same)
            frames, _ = harden_eval_episode(case, seed, i, frames)
        out.append(frames)
    return out


def errors(line: object, truth: np.ndarray) -> tuple[float, float] | None:
    """(angle error deg, offset error mm) of an estimated line, None for no line."""
    if line is None:
        return None
    da, do = line_errors(line.angle_rad, line.offset_m, truth[0], truth[1])
    return math.degrees(da), do * 1e3


def network_lines(
    cnn: CNNEstimator, seed: int, episode: int, frames: list[TactileFrame], opencv: object
) -> list[LineFrame]:
    """The episode's true-line frames with the network's decoded contact on each (and
    OpenCV's line errors when ``opencv`` is an estimator, run over the whole episode)."""
    out = []
    if opencv is not None:
        opencv.reset()
    for f in frames:
        found = opencv.estimate(f).contact.line if opencv is not None else None
        truth = np.asarray(f.contact_line)
        if not np.all(np.isfinite(truth)):
            continue
        ref_half = cnn._reference(f.rgb_ref)
        half = cnn._half(f.rgb)
        x, feats = cnn.pre.inputs(half)
        raw = cnn.contact_outputs(x[None])[0]
        noise = cnn.pre.noise(feats)
        contact = cnn.decode_contact(raw, f.rgb.shape[:2], f.mm_per_px, noise)
        line = LineFrame(
            seed, episode, truth, f.mm_per_px, f.rgb_ref, half, ref_half, contact, noise
        )
        line.opencv = errors(found, truth) if opencv is not None else None
        out.append(line)
    return out


def figures(found: list[tuple[float, float] | None], causes: list[str] | None) -> dict:
    """Detection rate, error statistics and (``causes``) the misses by cause."""
    hits = [e for e in found if e is not None]
    out = {
        "line_frames": len(found),
        "line_detection_rate": len(hits) / len(found) if found else None,
        "line_angle_err_deg": error_stats([a for a, _ in hits]),
        "line_offset_err_mm": error_stats([o for _, o in hits]),
    }
    if causes is not None:
        out["misses"] = {c: causes.count(c) for c in CAUSES}
    return out


def replay(cnn: CNNEstimator, lines: list[LineFrame]) -> list[tuple[tuple | None, str | None]]:
    """Each frame's refined line errors (None: no line) and, for a miss, its cause."""
    out = []
    for lf in lines:
        c = lf.contact
        if not c.contact or c.type != "line":
            out.append((None, "absent" if not c.contact else "typed"))
            continue
        # the estimator's own refinement step (it reads only the shape of the frame argument
        # when the frame's half is given, so the reference stands in for the frame)
        refined = cnn._refined(
            copy.copy(c), lf.rgb_ref, lf.rgb_ref, lf.mm_per_px, lf.half, lf.ref_half, lf.noise
        )
        e = errors(refined.line, lf.truth)
        out.append((e, "withheld" if e is None else None))
    return out


def mean_of(per_seed: dict[str, dict]) -> dict[str, float | None]:
    """The seeds' figures averaged (detection rate, medians and p95s)."""
    rows = list(per_seed.values())

    def avg(get) -> float | None:
        vals = [get(r) for r in rows]
        return None if any(v is None for v in vals) else float(np.mean(vals))

    out = {"line_detection_rate": avg(lambda r: r["line_detection_rate"])}
    for key in ("line_angle_err_deg", "line_offset_err_mm"):
        for q in ("median", "p95"):
            out[f"{key}_{q}"] = avg(lambda r, key=key, q=q: r[key][q])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--seeds",
        default="2000-2005",
        help="eval seeds, A-B or A,B,... (default 2000-2005, the development seeds)",
    )
    p.add_argument("--n", type=int, default=12, help="episodes per seed (default 12)")
    p.add_argument("--hard", action="store_true", help="the eval's --hard corruption")
    p.add_argument("--opencv", action="store_true", help="also run the OpenCV estimator")
    p.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="RefineConfig fields to replay beside the shipped settings, e.g. "
        "along_sigma_noisy_px=4 (repeatable: one setting each)",
    )
    args = p.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        configs = {"shipped": RefineConfig()}
        for text in args.config:
            configs[text] = RefineConfig.with_overrides(text.split(","))
    except ConfigError as exc:
        p.error(str(exc))
    if args.n < 1:
        p.error("--n must be at least 1")
    torch.set_num_threads(1)
    cnn = CNNEstimator()
    opencv = load_estimator("opencv") if args.opencv else None
    t0 = time.perf_counter()
    by_seed = {}
    for seed in seeds:
        by_seed[seed] = [
            lf
            for i, frames in enumerate(rendered(seed, args.n, args.hard))
            for lf in network_lines(cnn, seed, i, frames, opencv)
        ]
    out: dict[str, object] = {
        "seeds": seeds,
        "episodes_per_seed": args.n,
        "hard": args.hard,
        "render_and_network_s": time.perf_counter() - t0,
        "configs": {},
    }
    for name, config in configs.items():
        cnn.refiner = LineRefiner(config)
        t1 = time.perf_counter()
        per_seed = {}
        for seed, lines in by_seed.items():
            results = replay(cnn, lines)
            per_seed[str(seed)] = figures(
                [e for e, _ in results], [c for _, c in results if c is not None]
            )
            if opencv is not None and name == "shipped":
                found_cnn = [e is not None for e, _ in results]
                found_cv = [lf.opencv is not None for lf in lines]
                per_seed[str(seed)]["only_cnn_missed"] = sum(
                    b and not a for a, b in zip(found_cnn, found_cv, strict=True)
                )
                per_seed[str(seed)]["only_opencv_missed"] = sum(
                    a and not b for a, b in zip(found_cnn, found_cv, strict=True)
                )
        out["configs"][name] = {
            "refine": {k: v for k, v in vars(config).items() if v != getattr(RefineConfig(), k)},
            "replay_s": time.perf_counter() - t1,
            "seeds": per_seed,
            "mean": mean_of(per_seed),
        }
    if opencv is not None:
        per_seed = {str(s): figures([lf.opencv for lf in ls], None) for s, ls in by_seed.items()}
        out["opencv"] = {"seeds": per_seed, "mean": mean_of(per_seed)}
    json.dump(out, sys.stdout, indent=1)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
