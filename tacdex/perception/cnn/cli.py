"""``tacdex train contact|slip``: train a CNN estimator on a generated dataset.

Example (the shipped weights, see ``benchmarks/train_shipped_cnn.sh``)::

    tacdex dataset generate --out data/cnn --episodes 768 --frames 32 --seed 7001
    tacdex train contact --data data/cnn --max-episodes 384 --epochs 16 --patience 4 \
        --frames-per-episode 12 --out contact.pt
    torchrun --standalone --nproc_per_node 2 -m tacdex.cli train slip --data data/cnn \
        --epochs 32 --patience 8 --frames-per-episode 8 --batch-episodes 8 --turn-prob 0.75 \
        --out slip.pt

Runs unchanged under ``torchrun --nproc_per_node 2 -m tacdex.cli train ...`` (DDP, gloo).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _nonnegative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train`` command."""
    p = sub.add_parser(
        "train",
        help="train the contact or slip CNN on a generated dataset",
        description="Train a CNN estimator (tacdex.perception.cnn) on a `tacdex dataset "
        "generate` folder, with domain randomisation, a validation split and early stopping. "
        "Writes MODEL.pt plus MODEL.pt.report.json (metrics) and MODEL.pt.report.png (loss "
        "curves). Deterministic for a seed on the CPU; runs under torchrun (DDP, gloo).",
    )
    p.add_argument("kind", choices=("contact", "slip"), help="which model")
    p.add_argument("--data", required=True, help="dataset folder (tacdex dataset generate)")
    p.add_argument("--epochs", type=_positive, default=20, help="largest number of epochs")
    p.add_argument("--out", default=None, help="checkpoint file (default: <kind>.pt)")
    p.add_argument("--seed", type=_nonnegative, default=0, help="seed (split, init, augmentation)")
    p.add_argument("--patience", type=_positive, default=4, help="early-stopping patience (epochs)")
    p.add_argument("--batch-episodes", type=_positive, default=8, help="episodes per step")
    p.add_argument(
        "--frames-per-episode",
        type=_positive,
        default=8,
        help="frames (contact) or clips (slip) drawn per episode and epoch",
    )
    p.add_argument(
        "--turn-prob",
        type=float,
        default=0.3,
        help="probability of a random quarter turn of each training sample (default 0.3; "
        "0.75: every turn, none included, alike)",
    )
    p.add_argument("--lr", type=float, default=3e-3, help="peak learning rate")
    p.add_argument("--threads", type=_positive, default=1, help="torch CPU threads per process")
    p.add_argument("--max-episodes", type=_nonnegative, default=0, help="use at most N episodes")
    p.add_argument("--no-augment", action="store_true", help="train on the images as rendered")
    p.add_argument(
        "--clear-prob",
        type=float,
        default=0.0,
        help="contact: share of samples that are the sensor without contact, its reference "
        "imaged again (AugmentConfig.clear_prob; default 0)",
    )
    p.add_argument(
        "--hard-prob",
        type=float,
        default=0.0,
        help="share of training episodes seen through the eval's --hard look (strong noise, "
        "uneven light, blur, JPEG, missing markers; AugmentConfig.hard_prob; default 0)",
    )
    p.add_argument(
        "--marker-flow",
        action="store_true",
        help="slip: also read the tracked markers' flow (the estimator then tracks the "
        "markers on every frame); default: the image channels alone",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or epoch lines")
    p.add_argument("--json", action="store_true", help="print the training report as JSON")
    p.set_defaults(func=run_train)


def run_train(args: argparse.Namespace) -> int:
    """Run ``tacdex train``."""
    from tacdex.errors import ConfigError, InputError
    from tacdex.perception.cnn.augment import AugmentConfig
    from tacdex.perception.cnn.train import TrainConfig, report_paths, train_model

    data = Path(args.data)
    if not data.is_dir():
        raise InputError(f"--data must be a dataset folder, got {data}")
    for flag, value in (("--clear-prob", args.clear_prob), ("--hard-prob", args.hard_prob)):
        if args.no_augment and value != 0:
            raise ConfigError(flag, value, "0 with --no-augment")
    config = TrainConfig(
        kind=args.kind,
        epochs=args.epochs,
        seed=args.seed,
        batch_episodes=args.batch_episodes,
        frames_per_episode=args.frames_per_episode,
        turn_prob=args.turn_prob,
        lr=args.lr,
        patience=args.patience,
        threads=args.threads,
        augment=None
        if args.no_augment
        else AugmentConfig(clear_prob=args.clear_prob, hard_prob=args.hard_prob),
        max_episodes=args.max_episodes,
        marker_flow=args.marker_flow,
    )
    out = Path(args.out or f"{args.kind}.pt")
    report = train_model(config, data, out, progress=not args.quiet)
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "history"}, indent=1))
    elif not args.quiet:
        j, png = report_paths(out)
        print(f"wrote {out}, {j}, {png}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``python -m tacdex.perception.cnn.cli train ...``, torchrun)."""
    from tacdex.cli import standalone_main

    return standalone_main(register, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
