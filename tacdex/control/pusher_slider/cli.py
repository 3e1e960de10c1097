"""``tacdex push``: closed-loop pusher-slider runs, sensitivity studies, LMS training.

Subcommands:

- ``track``: one closed-loop run, prints a JSON object with ``--json``;
- ``study``: the thesis's sensitivity studies as a table (JSON) and plots;
- ``train-lms``: MIQP labels + classifier training; writes the LMS model file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from tacdex.errors import ConfigError


def _floats(text: str, n: int, name: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(name, text, f"{n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ConfigError(name, text, f"{n} comma-separated finite numbers")
    return vals


def _add_task_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--plant",
        choices=("pybullet", "model"),
        default="pybullet",
        help="plant to run on (default pybullet: real model mismatch)",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=0.05,
        metavar="M_S",
        help="tracking speed of the built-in trajectories (m/s, default 0.05)",
    )
    p.add_argument(
        "--slider-mm",
        metavar="W,L",
        default=None,
        help="slider size in mm: W along the pushed face, L along the push",
    )
    p.add_argument("--mass-kg", type=float, default=None, help="slider mass (kg)")
    p.add_argument("--mu-pusher", type=float, default=None, help="pusher-slider friction")
    p.add_argument("--mu-ground", type=float, default=None, help="slider-table friction")
    p.add_argument("--dt", type=float, default=None, help="controller period h (s)")
    p.add_argument("--horizon", type=int, default=None, help="MPC horizon N (steps)")


def _add_miqp_time_limit(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--miqp-time-limit",
        type=float,
        default=None,
        metavar="S",
        help="MIQP solver time limit per step (s; bnb default 0.02, scip 0.5)",
    )


def _task_params(args: argparse.Namespace):
    from tacdex.control.pusher_slider.params import MPCConfig, PusherParams, SliderParams

    sl = {}
    if args.slider_mm is not None:
        w, length = _floats(args.slider_mm, 2, "--slider-mm")
        sl.update(width_m=w * 1e-3, length_m=length * 1e-3)
    if args.mass_kg is not None:
        sl["mass_kg"] = args.mass_kg
    if args.mu_ground is not None:
        sl["mu_ground"] = args.mu_ground
    slider = SliderParams(**sl)
    pusher = PusherParams() if args.mu_pusher is None else PusherParams(mu_pusher=args.mu_pusher)
    cfg_kw = {}
    if args.dt is not None:
        cfg_kw["dt"] = args.dt
    if args.horizon is not None:
        cfg_kw["horizon"] = args.horizon
    if getattr(args, "miqp_time_limit", None) is not None:
        # one limit for whichever MIQP solver runs
        cfg_kw["miqp_time_limit_s"] = args.miqp_time_limit
        cfg_kw["miqp_bnb_time_limit_s"] = args.miqp_time_limit
    return slider, pusher, MPCConfig(**cfg_kw)


def cmd_track(args: argparse.Namespace) -> int:
    """Run one closed loop and print its figures."""
    import numpy as np

    from tacdex.control.pusher_slider.runner import Task, run_task

    slider, pusher, cfg = _task_params(args)
    x0 = None
    if args.x0 is not None:
        x, y, th, py = _floats(args.x0, 4, "--x0")
        x0 = np.array([x, y, math.radians(th), py])
    task = Task(
        controller=args.controller,
        trajectory=None if args.reference else args.trajectory,
        reference_csv=args.reference,
        plant=args.plant,
        speed=args.speed,
        duration_s=args.duration,
        x0=x0,
        slider=slider,
        pusher=pusher,
        cfg=cfg,
        miqp_backend=args.backend,
        lms_model=args.lms_model,
        agreement_every=args.agreement_every,
    )
    for path in (args.rrd, args.plot):
        if path is not None and not Path(path).resolve().parent.is_dir():
            raise ConfigError("output", path, "a path in an existing folder")
    run, met = run_task(task)
    model = None
    if args.rrd or args.plot:
        from tacdex.control.pusher_slider.runner import make_model

        model = make_model(task)
    if args.rrd:
        from tacdex.control.pusher_slider.report import write_rrd

        write_rrd(args.rrd, run, model)
        met["rrd"] = str(args.rrd)
    if args.plot:
        from tacdex.control.pusher_slider.report import write_plot

        write_plot(args.plot, run, model)
        met["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(met, default=_json_default))
    else:
        keys = ("rms_err_mm", "max_err_mm", "final_err_mm", "solve_ms_median", "solve_ms_p95")
        print(
            f"{task.controller} on {task.plant}, {met['trajectory']}: "
            + ", ".join(f"{k}={met[k]:.3g}" for k in keys)
        )
        print(f"mode_counts={met['mode_counts']} events={met['events']}")
        if "mode_agreement_with_miqp" in met:
            print(f"mode_agreement_with_miqp={met['mode_agreement_with_miqp']:.3f}")
    return 0


def _json_default(o):
    import numpy as np

    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def cmd_study(args: argparse.Namespace) -> int:
    """Run the sensitivity studies and write a table and plots."""
    from tacdex.control.pusher_slider.study import STUDIES, run_study

    studies = STUDIES if args.studies == "all" else tuple(args.studies.split(","))
    controllers = tuple(args.controllers.split(","))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    table = run_study(
        studies=studies,
        controllers=controllers,
        plant=args.plant,
        out_dir=out,
        quick=args.quick,
        duration_s=args.duration,
        miqp_time_limit_s=args.miqp_time_limit,
        log=None if args.json else (lambda s: print(s, file=sys.stderr)),
    )
    if args.json:
        print(json.dumps(table, default=_json_default))
    else:
        from tacdex.control.pusher_slider.study import format_table

        print(format_table(table))
    return 0


def cmd_train_lms(args: argparse.Namespace) -> int:
    """Generate MIQP labels, train the classifier, write the model file."""
    from tacdex.control.pusher_slider.lms import SHIPPED_MODEL, train_lms
    from tacdex.control.pusher_slider.params import MPCConfig

    cfg_kw = {}
    if args.dt is not None:
        cfg_kw["dt"] = args.dt
    if args.horizon is not None:
        cfg_kw["horizon"] = args.horizon
    cfg = MPCConfig(**cfg_kw)
    out = Path(args.out) if args.out else SHIPPED_MODEL

    def progress(i: int, n: int) -> None:
        if not args.json and (i % 25 == 0 or i == n):
            print(f"MIQP labels {i}/{n}", file=sys.stderr)

    m = train_lms(
        args.samples,
        args.seed,
        cfg=cfg,
        workers=args.workers,
        progress=progress,
        family_size=args.family_size,
        cache=args.cache,
    )
    m.save(out)
    report = {"model": str(out), **m.meta}
    if args.json:
        print(json.dumps(report, default=_json_default))
    else:
        print(
            f"wrote {out}: held-out agreement with MIQP {m.meta['heldout_accuracy']:.3f} "
            f"({m.meta['heldout']} states), train {m.meta['train_accuracy']:.3f}"
        )
    return 0


def register(sub) -> None:
    """Add the ``push`` command (``track``, ``study``, ``train-lms``) to ``tacdex``."""
    p = sub.add_parser(
        "push",
        help="pusher-slider hybrid MPC (MIQP, FOM, LMS)",
        description="Pusher-slider hybrid MPC: closed-loop runs, studies, LMS.",
    )
    psub = p.add_subparsers(dest="push_command", metavar="SUBCOMMAND")
    psub.required = True

    t = psub.add_parser("track", help="closed-loop tracking run; prints the figures")
    t.add_argument(
        "--controller",
        choices=("miqp", "fom", "lms"),
        required=True,
        help="miqp (hybrid MPC over contact modes), fom (family of modes) or lms "
        "(learned mode schedule)",
    )
    src = t.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--trajectory",
        choices=("line", "eight", "circle", "square"),
        help="built-in reference trajectory",
    )
    src.add_argument(
        "--reference",
        metavar="FILE.csv",
        help="reference t_s,x_m,y_m,theta_rad (a header line allowed)",
    )
    _add_task_args(t)
    t.add_argument(
        "--x0",
        metavar="X_M,Y_M,THETA_DEG,PY_M",
        default=None,
        help="initial state (default: the trajectory's; line: 0,0.05,30,0)",
    )
    t.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="run length (default: one lap; line 6 s; CSV: its length)",
    )
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.add_argument("--rrd", metavar="FILE", default=None, help="write a rerun recording")
    t.add_argument("--plot", metavar="FILE.png", default=None, help="write a PNG report")
    t.add_argument(
        "--backend",
        choices=("bnb", "scip", "gurobi"),
        default=None,
        help="MIQP solver: bnb (default; branch and bound over OSQP relaxations, real "
        "time), scip (exact, slow) or gurobi (needs gurobipy)",
    )
    _add_miqp_time_limit(t)
    t.add_argument(
        "--lms-model",
        default=None,
        metavar="FILE.pt",
        help="LMS model file (default: the shipped one)",
    )
    t.add_argument(
        "--agreement-every",
        type=int,
        default=None,
        metavar="K",
        help="lms: compare with MIQP every K steps (default: ~40 samples a run)",
    )
    t.set_defaults(func=cmd_track)

    s = psub.add_parser("study", help="sensitivity studies (table + plots)")
    s.add_argument(
        "--studies",
        default="all",
        help="comma list of: initial_state, contact_mode, frequency, velocity, "
        "horizon, friction, curvature (default all)",
    )
    s.add_argument(
        "--controllers",
        default="fom,lms,miqp",
        help="comma list of controllers to compare (default fom,lms,miqp)",
    )
    s.add_argument(
        "--plant",
        choices=("pybullet", "model"),
        default="pybullet",
        help="plant to run on (default pybullet: real model mismatch)",
    )
    s.add_argument("--out", default="push_study", help="folder for the table and plots")
    s.add_argument("--quick", action="store_true", help="fewer values and shorter runs")
    s.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="run length of each case (default 6 s, quick 3 s)",
    )
    _add_miqp_time_limit(s)
    s.add_argument("--json", action="store_true", help="print the table as one JSON object")
    s.set_defaults(func=cmd_study)

    r = psub.add_parser("train-lms", help="train the LMS classifier on MIQP solutions")
    r.add_argument(
        "--samples", type=int, default=400, help="MIQP-labelled states (default 400, >= 8)"
    )
    r.add_argument("--seed", type=int, default=0, help="seed of the sampled states")
    r.add_argument("--workers", type=int, default=1, help="processes for the MIQP labels")
    r.add_argument(
        "--family-size",
        type=int,
        default=3,
        help="schedules to choose from (> 3 learns extra ones from MIQP)",
    )
    from tacdex.control.pusher_slider.params import MPCConfig

    r.add_argument(
        "--dt", type=float, default=None, help=f"controller period h (s, default {MPCConfig.dt})"
    )
    r.add_argument(
        "--horizon",
        type=int,
        default=None,
        help=f"MPC horizon N (steps, default {MPCConfig.horizon})",
    )
    r.add_argument("--out", default=None, help="model file (default: the shipped one)")
    r.add_argument(
        "--cache",
        default=None,
        metavar="FILE.npz",
        help="keep/reuse the MIQP-labelled states (skips the solves when it matches)",
    )
    r.add_argument("--json", action="store_true", help="print the report as one JSON object")
    r.set_defaults(func=cmd_train_lms)
