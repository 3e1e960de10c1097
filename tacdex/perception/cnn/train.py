"""Training of the contact and slip CNNs (``tacdex train contact|slip``).

:func:`train_model` splits a dataset's episodes into training and validation sets (seeded,
by episode), trains with AdamW and a cosine schedule on augmented samples
(:mod:`tacdex.perception.cnn.augment`), validates after every epoch, stops early when the
validation loss has not improved for ``patience`` epochs, and writes the best model (a
plain-tensor checkpoint, also after every improving epoch, so a stopped run leaves its
best model so far) with a training report beside it: ``<out>.report.json`` (the
metrics, per-epoch losses) and ``<out>.report.png`` (the loss curves).

Determinism: for a given seed the run is bit-for-bit repeatable on the CPU (fixed thread
count, ``torch.use_deterministic_algorithms``, every random draw from seeded generators,
augmentation seeded per (seed, epoch, episode)). Under ``torchrun --nproc_per_node N``
(environment ``WORLD_SIZE`` > 1) it trains data-parallel with DDP over gloo: every rank
takes its slice of each epoch's shuffled episodes, and validation losses are summed over
ranks so every rank takes the same early-stopping decision; rank 0 writes the files. Before
validating, every rank takes rank 0's batch-norm statistics (the model rank 0 saves), and
the validation metrics are computed over every rank's episodes together (outputs
gathered), as one process finds them for the saved model.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tacdex.errors import ConfigError, DatasetError
from tacdex.perception.cnn.augment import AugmentConfig
from tacdex.perception.cnn.checkpoint import save_checkpoint
from tacdex.perception.cnn.data import DatasetEpisodes, EpisodeSamples, ListEpisodes, collate
from tacdex.perception.cnn.losses import contact_loss, contact_metrics, slip_loss, slip_metrics
from tacdex.perception.cnn.models import build_model, n_parameters
from tacdex.sim.config import check_range


@dataclass(frozen=True)
class TrainConfig:
    """Training settings.

    Attributes:
        kind: ``contact`` or ``slip``.
        epochs: largest number of epochs.
        seed: seed of the split, the initial weights, the shuffling and the augmentation.
        batch_episodes: episodes per optimiser step (contact: ``frames_per_episode`` frames
            of each; slip: every clip of each).
        frames_per_episode: frames (contact) or clips (slip) drawn per episode and epoch.
        turn_prob: probability of a random quarter turn (one of three, alike) of each
            training sample, tensor and labels (slip samples are also mirrored with
            probability 1/2); 0.75 makes every turn, none included, equally likely.
        lr: peak learning rate (AdamW, cosine decay).
        weight_decay: AdamW weight decay.
        val_fraction: fraction of the episodes held out for validation.
        patience: epochs without validation improvement before stopping.
        threads: torch CPU threads (fixed, for determinism).
        augment: train-time randomisation; None trains on clean images.
        max_episodes: use at most this many episodes of the dataset (0 = all).
        marker_flow: slip: read the tracked markers' flow beside the image channels
            (``SlipCNN(flow=1)``); False (default, the shipped model): the image channels
            alone, no marker tracking.
    """

    kind: str = "contact"
    epochs: int = 20
    seed: int = 0
    batch_episodes: int = 8
    frames_per_episode: int = 8
    turn_prob: float = 0.3
    lr: float = 3e-3
    weight_decay: float = 1e-4
    val_fraction: float = 0.1
    patience: int = 4
    threads: int = 1
    augment: AugmentConfig | None = field(default_factory=AugmentConfig)
    max_episodes: int = 0
    marker_flow: bool = False

    def __post_init__(self) -> None:
        if self.kind not in ("contact", "slip"):
            raise ConfigError("kind", self.kind, "contact or slip")
        for name, lo in (
            ("epochs", 1),
            ("batch_episodes", 1),
            ("frames_per_episode", 1),
            ("patience", 1),
            ("threads", 1),
            ("max_episodes", 0),
            ("seed", 0),
        ):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                raise ConfigError(name, v, f"an integer >= {lo}")
        if not (math.isfinite(self.lr) and 0 < self.lr < 1):
            raise ConfigError("lr", self.lr, "a learning rate in (0, 1)")
        check_range("turn_prob", self.turn_prob, 0.0, 1.0)
        if not (0 < self.val_fraction < 1):
            raise ConfigError("val_fraction", self.val_fraction, "a fraction in (0, 1)")


def _dist() -> tuple[int, int]:
    """(rank, world size), initialising the gloo process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return dist.get_rank(), world


def count_episodes(root: str | os.PathLike) -> int:
    """Episodes of a dataset folder, from its manifest (nothing else is read)."""
    from tacdex.datasets.manifest import load_manifest

    return sum(int(s["n_episodes"]) for s in load_manifest(root)["shards"])


def split_episodes(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Seeded split of ``n`` episode numbers into (train, validation), both sorted."""
    if n < 2:
        raise DatasetError(f"need at least 2 episodes to hold some out for validation, got {n}")
    perm = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED])).permutation(n)
    n_val = min(n - 1, max(1, round(n * val_fraction)))
    return sorted(perm[n_val:].tolist()), sorted(perm[:n_val].tolist())


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def _plot(path: Path, history: list[dict[str, float]], kind: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = [h["epoch"] for h in history]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(ep, [h["train_loss"] for h in history], "o-", label="train")
    ax.plot(ep, [h["val_loss"] for h in history], "s-", label="validation")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_title(f"tacdex {kind} CNN training")
    ax.legend()
    ax.grid(alpha=0.3)
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def report_paths(out: str | os.PathLike) -> tuple[Path, Path]:
    """(metrics JSON, loss-curve PNG) written beside checkpoint ``out``."""
    p = Path(out)
    return p.with_name(p.name + ".report.json"), p.with_name(p.name + ".report.png")


def _evaluate(
    model: torch.nn.Module, data: EpisodeSamples, kind: str, world: int = 1
) -> tuple[float, int, dict[str, float]]:
    """(loss sum, samples, metrics) over this rank's validation episodes. With ``world`` > 1
    every rank first takes rank 0's batch-norm running statistics (the model rank 0 saves;
    each rank updated its own in the epoch's last step), and the metrics are those of every
    rank's episodes together (outputs gathered)."""
    loss_fn = contact_loss if kind == "contact" else slip_loss
    if world > 1:
        import torch.distributed as dist

        for buf in model.buffers():
            dist.broadcast(buf, 0)
    model.eval()
    total, count, outs, batches = 0.0, 0, [], []
    with torch.inference_mode():
        for i in range(len(data)):
            b = data[i]
            out = model(b["x"])
            n = len(b["x"])
            total += float(loss_fn(out, b)) * n
            count += n
            outs.append(out)
            batches.append({k: v for k, v in b.items() if k != "x"})
    if world > 1:
        gathered: list[tuple[list, list]] = [([], []) for _ in range(world)]
        dist.all_gather_object(gathered, (outs, batches))
        outs = [o for g in gathered for o in g[0]]
        batches = [b for g in gathered for b in g[1]]
    metrics = (
        (contact_metrics if kind == "contact" else slip_metrics)(outs, batches) if outs else {}
    )
    return total, count, metrics


def train_model(
    config: TrainConfig,
    data: str | os.PathLike | ListEpisodes,
    out: str | os.PathLike,
    progress: bool = True,
) -> dict[str, Any]:
    """Train one model on a dataset folder (or in-memory episodes) and save it to ``out``.

    ``progress``: progress bars (on a terminal only, as ``tacdex dataset generate``'s) and a
    line per epoch.

    Returns the training report (also written to ``<out>.report.json``).
    """
    from tqdm import tqdm

    rank, world = _dist()
    torch.set_num_threads(config.threads)
    torch.use_deterministic_algorithms(True)
    n_total = len(data) if isinstance(data, ListEpisodes) else count_episodes(data)
    if config.max_episodes:
        n_total = min(n_total, config.max_episodes)
    train_ids, val_ids = split_episodes(n_total, config.val_fraction, config.seed)
    if len(train_ids) < world:
        raise DatasetError(f"{len(train_ids)} training episodes cannot be split over {world} ranks")
    my_val = val_ids[rank::world]
    if isinstance(data, ListEpisodes):
        source = data
    else:
        # a rank sees every training episode over the epochs (reshuffled), so it loads all
        source = DatasetEpisodes(data, indices=train_ids + my_val, progress=progress and rank == 0)
    t0 = time.perf_counter()
    flow = config.marker_flow
    train_set = EpisodeSamples(
        source,
        train_ids,
        config.kind,
        config.seed,
        config.augment,
        config.frames_per_episode,
        turn_prob=config.turn_prob,
        flow=flow,
    )
    val_set = EpisodeSamples(source, my_val, config.kind, config.seed + 1, None, flow=flow)
    torch.manual_seed(config.seed)
    model = build_model(config.kind, **({"flow": int(flow)} if config.kind == "slip" else {}))
    net: torch.nn.Module = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    loss_fn = contact_loss if config.kind == "contact" else slip_loss
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    per_rank = len(train_ids) // world
    steps_per_epoch = max(1, math.ceil(per_rank / config.batch_episodes))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=config.lr, total_steps=config.epochs * steps_per_epoch, pct_start=0.15
    )
    history: list[dict[str, float]] = []
    best, best_epoch, best_state, best_metrics = math.inf, -1, None, {}
    for epoch in range(config.epochs):
        train_set.set_epoch(epoch)
        order = np.random.default_rng(np.random.SeedSequence([config.seed, epoch, 7])).permutation(
            len(train_ids)
        )
        mine = order[rank * per_rank : (rank + 1) * per_rank]
        net.train()
        total, count = 0.0, 0
        bar = tqdm(
            range(steps_per_epoch),
            desc=f"{config.kind} epoch {epoch + 1}/{config.epochs}",
            disable=None if progress and rank == 0 else True,  # None: on a terminal only
            leave=False,
        )
        for step in bar:
            items = [
                train_set[int(i)]
                for i in mine[step * config.batch_episodes : (step + 1) * config.batch_episodes]
            ]
            batch = collate(items)
            loss = loss_fn(net(batch["x"]), batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(batch["x"])
            count += len(batch["x"])
            bar.set_postfix(loss=f"{total / count:.4f}")
        val_total, val_count, metrics = _evaluate(model, val_set, config.kind, world)
        sums = torch.tensor([total, count, val_total, val_count], dtype=torch.float64)
        if world > 1:
            import torch.distributed as dist

            dist.all_reduce(sums)
        train_loss = float(sums[0] / max(sums[1], 1))
        val_loss = float(sums[2] / max(sums[3], 1))
        history.append(
            {"epoch": epoch + 1, "train_loss": train_loss, "val_loss": val_loss, **metrics}
        )
        if rank == 0 and progress:
            shown = {k: round(v, 4) for k, v in metrics.items() if isinstance(v, float)}
            print(
                f"{config.kind} epoch {epoch + 1}: train {train_loss:.4f} "
                f"val {val_loss:.4f} {shown}",
                flush=True,
            )
        if val_loss < best:
            best, best_epoch, best_metrics = val_loss, epoch + 1, metrics
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            if rank == 0:  # the best model so far is on disk: a stopped run leaves it
                model.eval()
                save_checkpoint(
                    model,
                    out,
                    extra={
                        "training": {
                            "kind": config.kind,
                            "seed": config.seed,
                            "epochs_run": epoch + 1,
                            "best_epoch": best_epoch,
                            "best_val_loss": best,
                            "validation": best_metrics,
                            "complete": False,
                        }
                    },
                )
        elif epoch + 1 - best_epoch >= config.patience:
            break
    if best_state is not None:
        model.load_state_dict(best_state)
    report = {
        "kind": config.kind,
        "seed": config.seed,
        "world_size": world,
        "n_parameters": n_parameters(model),
        "episodes": {"train": len(train_ids), "validation": len(val_ids)},
        "epochs_run": len(history),
        "best_epoch": best_epoch,
        "best_val_loss": best,
        "validation": best_metrics,
        "train_time_s": time.perf_counter() - t0,
        "complete": True,
        "history": history,
    }
    if rank == 0:
        model.eval()
        save_checkpoint(
            model, out, extra={"training": {k: v for k, v in report.items() if k != "history"}}
        )
        json_path, png_path = report_paths(out)
        report["checkpoint_bytes"] = Path(out).stat().st_size
        _write_json(json_path, report)
        _plot(png_path, history, config.kind)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
    return report
