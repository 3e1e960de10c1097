"""Training losses and validation metrics of the two models.

Contact: binary cross-entropy on presence, cross-entropy on the type, and for each
regressed value with a ground truth a Gaussian negative log-likelihood with the predicted
log-variance, with the mean detached, so it calibrates the uncertainty head only, plus a
weighted squared error that trains the means. Slip: cross-entropy over the four states.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from tacdex.perception.cnn.layout import (  # noqa: F401 - split_contact re-exported
    LOGVAR_MAX,
    LOGVAR_MIN,
    N_REG,
    split_contact,
)

#: weight of the squared-error term of each regressed value (line terms matter most)
REG_WEIGHTS = (4.0, 4.0, 8.0, 8.0, 1.0, 2.0, 2.0, 0.5)


def contact_loss(out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean training loss of a contact batch."""
    pres, typ, reg, lv = split_contact(out)
    loss = F.binary_cross_entropy_with_logits(pres, batch["present"])
    loss = loss + F.cross_entropy(typ, batch["type"])
    have = batch["have"]
    err2 = (reg - batch["reg"]) ** 2 * have
    w = torch.tensor(REG_WEIGHTS, dtype=reg.dtype)
    denom = have.sum(dim=0).clamp(min=1.0)
    # the likelihood term trains only the variance head (mean detached): stable, and the
    # squared error alone drives the means
    nll = (0.5 * (torch.exp(-lv) * err2.detach() + lv * have)).sum(dim=0) / denom
    mse = (err2.sum(dim=0) / denom) * w
    return loss + 0.1 * nll.sum() + mse.sum()


def slip_loss(out: torch.Tensor, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean cross-entropy of a slip batch."""
    return F.cross_entropy(out, batch["y"])


def line_errors(
    reg: np.ndarray, truth: np.ndarray, mm_per_canvas: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Angle errors (deg) and signed-offset errors (mm) of line predictions vs truth.

    Args:
        reg: (N, >= 4) predicted (sin 2a, cos 2a, p0x, p0y, ...) in canvas units.
        truth: (N, >= 4) the same targets.
        mm_per_canvas: (N,) mm per canvas unit of each sample's image.
    """
    a_p = 0.5 * np.arctan2(reg[:, 0], reg[:, 1])
    a_t = 0.5 * np.arctan2(truth[:, 0], truth[:, 1])
    da = (a_p - a_t + math.pi / 2) % math.pi - math.pi / 2
    # offset measured along the true normal: the distance between the lines at the centre
    n_t = np.stack([-np.sin(a_t), np.cos(a_t)], axis=1)
    off_t = (n_t * truth[:, 2:4]).sum(axis=1)
    off_p = (n_t * reg[:, 2:4]).sum(axis=1)
    return np.degrees(np.abs(da)), np.abs(off_p - off_t) * mm_per_canvas


def contact_metrics(
    outs: list[torch.Tensor], batches: list[dict[str, torch.Tensor]]
) -> dict[str, float]:
    """Validation figures: presence/type accuracy, line angle and offset errors."""
    out = torch.cat(outs)
    pres, typ, reg, _ = split_contact(out)
    present = torch.cat([b["present"] for b in batches])
    types = torch.cat([b["type"] for b in batches])
    have = torch.cat([b["have"] for b in batches])[:, 0] > 0
    truth = torch.cat([b["reg"] for b in batches])
    scale = torch.cat([b["mm_per_canvas"] for b in batches])
    res = {
        "presence_accuracy": float(((pres > 0).float() == present).float().mean()),
        "type_accuracy": float((typ.argmax(1) == types).float().mean()),
        "n_line_frames": int(have.sum()),
    }
    if have.any():
        da, do = line_errors(reg[have].numpy(), truth[have].numpy(), scale[have].numpy())
        res.update(
            angle_err_median_deg=float(np.median(da)),
            angle_err_p95_deg=float(np.percentile(da, 95)),
            offset_err_median_mm=float(np.median(do)),
            offset_err_p95_mm=float(np.percentile(do, 95)),
        )
    return res


def slip_metrics(
    outs: list[torch.Tensor], batches: list[dict[str, torch.Tensor]]
) -> dict[str, float]:
    """Validation figures: accuracy overall and per true state."""
    pred = torch.cat(outs).argmax(1)
    y = torch.cat([b["y"] for b in batches])
    res: dict[str, float] = {"slip_accuracy": float((pred == y).float().mean())}
    for k, name in enumerate(("none", "stick", "partial", "gross")):
        sel = y == k
        if sel.any():
            res[f"accuracy_{name}"] = float((pred[sel] == k).float().mean())
    return res
