"""The two small convnets: :class:`ContactCNN` (one frame) and :class:`SlipCNN` (a clip).

Both take the tensors of :mod:`tacdex.perception.cnn.preprocess` and check them
(:func:`check_input`): a wrong shape, channel count, dtype or a non-finite value raises
:class:`tacdex.errors.InputError` naming what was expected.

ContactCNN output (B, ``CONTACT_OUTPUTS``), see :data:`CONTACT_FIELDS`: presence logit,
four contact-type logits (none, point, line, patch), the line (sin 2a, cos 2a, p0x, p0y,
length: canvas units, see ``preprocess.line_labels``), centroid (x, y) and log area
(canvas units), then one log-variance per regressed value (a Gaussian likelihood head:
``exp(logvar / 2)`` is the predicted 1-sigma uncertainty).

SlipCNN output (B, 4): logits of none / stick / partial / gross.
"""

from __future__ import annotations

import torch
from torch import nn

from tacdex.errors import InputError
from tacdex.perception.cnn.preprocess import (
    CONTACT_CHANNELS,
    CONTACT_SIZE,
    SLIP_CHANNELS,
    SLIP_SIZE,
)

CONTACT_TYPES: tuple[str, ...] = ("none", "point", "line", "patch")
#: regressed values of the contact model, in output order
REGRESSION_FIELDS: tuple[str, ...] = (
    "sin2",
    "cos2",
    "p0x",
    "p0y",
    "length",
    "cx",
    "cy",
    "log_area",
)
N_REG = len(REGRESSION_FIELDS)
CONTACT_OUTPUTS = 1 + len(CONTACT_TYPES) + 2 * N_REG
SLIP_CLASSES = 4


def check_input(x: torch.Tensor, channels: int, size: int, what: str) -> None:
    """Raise :class:`InputError` unless ``x`` is a finite float (B, channels, size, size)."""
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{what} input must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        raise InputError(f"{what} input must be a float tensor, got {x.dtype}")
    if x.ndim != 4 or x.shape[1] != channels or x.shape[2] != size or x.shape[3] != size:
        raise InputError(
            f"{what} input must have shape (B, {channels}, {size}, {size}) (see "
            f"tacdex.perception.cnn.preprocess), got {tuple(x.shape)}"
        )
    if not bool(torch.isfinite(x).all()):
        raise InputError(f"{what} input contains non-finite values (NaN or inf)")


def _block(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class ContactCNN(nn.Module):
    """Contact presence, type, line, centroid and area with per-output uncertainty.

    Input: (B, 4, 96, 96) from :func:`~tacdex.perception.cnn.preprocess.contact_input`;
    two coordinate channels (x, y in [-1, 1]) are appended inside, so positions can be read.
    """

    kind = "contact"
    channels = CONTACT_CHANNELS
    size = CONTACT_SIZE

    def __init__(self, width: int = 16) -> None:
        super().__init__()
        self.config = {"width": int(width)}
        w = width
        self.features = nn.Sequential(
            _block(self.channels + 2, w, 2),  # 48
            _block(w, 2 * w, 2),  # 24
            _block(2 * w, 2 * w, 1),
            _block(2 * w, 4 * w, 2),  # 12
            _block(4 * w, 4 * w, 1),
            _block(4 * w, 6 * w, 2),  # 6
            _block(6 * w, 4 * w, 1),
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(4 * w * 36, 96),
            nn.ReLU(inplace=True),
            nn.Linear(96, CONTACT_OUTPUTS),
        )
        ys, xs = torch.meshgrid(
            torch.linspace(-1, 1, self.size), torch.linspace(-1, 1, self.size), indexing="ij"
        )
        self.register_buffer("coords", torch.stack([xs, ys])[None], persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 4, 96, 96) float -> (B, ``CONTACT_OUTPUTS``) raw outputs (see module doc)."""
        check_input(x, self.channels, self.size, "ContactCNN")
        return self.head_forward(x.float())

    def head_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network without the input checks (for tracing and ONNX export)."""
        x = torch.cat([x, self.coords.expand(x.shape[0], -1, -1, -1)], dim=1)
        return self.head(self.features(x))


class SlipCNN(nn.Module):
    """Slip state (none / stick / partial / gross) from a short clip.

    Input: (B, 10, 64, 64) from :func:`~tacdex.perception.cnn.preprocess.slip_input`.
    """

    kind = "slip"
    channels = SLIP_CHANNELS
    size = SLIP_SIZE

    def __init__(self, width: int = 24) -> None:
        super().__init__()
        self.config = {"width": int(width)}
        w = width
        self.features = nn.Sequential(
            _block(self.channels, w, 2),  # 32
            _block(w, 2 * w, 1),
            _block(2 * w, 3 * w, 2),  # 16
            _block(3 * w, 4 * w, 2),  # 8
            _block(4 * w, 4 * w, 1),
            _block(4 * w, 5 * w, 2),  # 4
        )
        self.head = nn.Sequential(
            nn.Linear(10 * w, 64), nn.ReLU(inplace=True), nn.Linear(64, SLIP_CLASSES)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 10, 64, 64) float -> (B, 4) slip-state logits."""
        check_input(x, self.channels, self.size, "SlipCNN")
        return self.head_forward(x.float())

    def head_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network without the input checks (for tracing and ONNX export)."""
        f = self.features(x)
        pooled = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1)
        return self.head(pooled)


MODEL_KINDS: dict[str, type[nn.Module]] = {"contact": ContactCNN, "slip": SlipCNN}


def build_model(kind: str, **kwargs: int) -> nn.Module:
    """A fresh model of ``kind`` (``contact`` or ``slip``)."""
    from tacdex.errors import ConfigError

    if kind not in MODEL_KINDS:
        raise ConfigError("kind", kind, f"one of {sorted(MODEL_KINDS)}")
    return MODEL_KINDS[kind](**kwargs)


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
