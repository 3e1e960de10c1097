"""``tacdex run`` and ``tacdex trial``: the live dual-palm loop from the command line."""

from __future__ import annotations

import argparse
import json
import math
import sys

from tacdex.errors import ConfigError

_PRIMS = ("push", "pull", "pivot", "grasp")
_MODES = ("tactile", "none", "oracle")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``run`` and ``trial`` commands."""
    r = sub.add_parser(
        "run",
        help="execute one primitive (or a planned chain) on the simulated dual-palm scene",
        description="One execution of a primitive's default task with tactile feedback.",
    )
    r.add_argument("--primitive", choices=_PRIMS, default=None, help="primitive to execute")
    r.add_argument("--feedback", choices=_MODES, default="tactile", help="feedback mode")
    r.add_argument("--seed", type=int, default=0, metavar="S", help="seed of all randomness")
    r.add_argument("--rrd", default=None, metavar="FILE", help="write a rerun recording")
    r.add_argument("--plan", action="store_true", help="execute a planned primitive chain")
    r.add_argument(
        "--start", default="0,0,0,-z", metavar="X,Y,YAW_DEG,FACE", help="start pose for --plan"
    )
    r.add_argument(
        "--goal", default="0.05,0.0,0,+x", metavar="X,Y,YAW_DEG,FACE", help="goal pose for --plan"
    )
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.set_defaults(func=_cmd_run)
    t = sub.add_parser(
        "trial",
        help="randomised executions of a primitive (friction, size, mass, pose, noise)",
        description="N randomised executions; prints success rate and error statistics.",
    )
    t.add_argument("--primitive", choices=_PRIMS, required=True, help="primitive to execute")
    t.add_argument("--n", type=int, default=10, metavar="N", help="number of trials")
    t.add_argument("--feedback", choices=_MODES, default="tactile", help="feedback mode")
    t.add_argument("--seed", type=int, default=0, metavar="S", help="master seed")
    t.add_argument("--json", action="store_true", help="print the summary as JSON")
    t.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="W",
        help="processes to run the trials in (same results for any W; default 1)",
    )
    t.set_defaults(func=_cmd_trial)


def _print(out: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")


def _cmd_run(args: argparse.Namespace) -> int:
    from tacdex.cli import quiet_import_pybullet

    quiet_import_pybullet()
    if args.seed < 0:
        raise ConfigError("seed", args.seed, "an integer >= 0")
    if args.plan:
        from tacdex.control.chain import run_chain

        out = run_chain(args.start, args.goal, args.feedback, args.seed, args.rrd)
        _print(out, args.json)
        return 0
    if args.primitive is None:
        raise ConfigError("primitive", None, f"one of {_PRIMS} (or --plan)")
    from tacdex.control.trials import run_one

    recorder = None
    if args.rrd:
        from tacdex.viz.scene_log import SceneRecorder

        recorder = SceneRecorder(args.rrd)
    result = run_one(
        args.primitive, args.feedback, args.seed, hook=recorder.log_tick if recorder else None
    )
    out = {"primitive": args.primitive, "feedback": args.feedback, **result.as_json()}
    if recorder is not None:
        out["rrd"] = str(recorder.close())
    _print(out, args.json)
    return 0


def _cmd_trial(args: argparse.Namespace) -> int:
    from tacdex.cli import quiet_import_pybullet

    quiet_import_pybullet()
    from tacdex.control.trials import TrialConfig, run_trials

    cfg = TrialConfig(primitive=args.primitive, n=args.n, feedback=args.feedback, seed=args.seed)

    def progress(i: int, r) -> None:
        print(
            f"trial {i + 1}/{cfg.n}: success={r.success} pos_err_mm={r.pos_err_m * 1e3:.2f}"
            f" rot_err_deg={math.degrees(r.rot_err_rad):.2f} aborted={r.aborted}"
            f" dropped={r.dropped}",
            file=sys.stderr,
            flush=True,
        )

    summary, _ = run_trials(cfg, progress, workers=args.workers)
    _print(summary, args.json)
    return 0
