"""The two small convnets: :class:`ContactCNN` (one frame) and :class:`SlipCNN` (a clip).

Both take the tensors of :mod:`tacdex.perception.cnn.preprocess` and check them
(:func:`check_input`): a wrong shape, channel count, dtype or a non-finite value raises
:class:`tacdex.errors.InputError` naming what was expected.

ContactCNN output (B, ``CONTACT_OUTPUTS``), see :data:`CONTACT_FIELDS`: presence logit,
four contact-type logits (none, point, line, patch), the line (sin 2a, cos 2a, p0x, p0y,
length: canvas units, see ``preprocess.line_labels``), centroid (x, y) and log area
(canvas units), then one log-variance per regressed value (a Gaussian likelihood head:
``exp(logvar / 2)`` is the predicted 1-sigma uncertainty); ``ContactCNN(shape=1)`` adds
the point-versus-patch logit (:func:`~tacdex.perception.cnn.layout.shape_logit`). The
layout lives in :mod:`~tacdex.perception.cnn.layout`.

SlipCNN output (B, 4): logits of none / stick / partial / gross. Its input is the clip's image
channels, and the tracked markers' flow channels too for ``SlipCNN(flow=1)``.
"""

from __future__ import annotations

import torch
from torch import nn

from tacdex.errors import ConfigError, InputError
from tacdex.perception.cnn.layout import (  # noqa: F401 - the layout, re-exported
    CONTACT_OUTPUTS,
    N_REG,
    REGRESSION_FIELDS,
    SLIP_CLASSES,
    check_input_shape,
)
from tacdex.perception.cnn.preprocess import (
    CONTACT_CHANNELS,
    CONTACT_SIZE,
    SLIP_CHANNELS,
    SLIP_FLOW_INPUT_CHANNELS,
    SLIP_SIZE,
)
from tacdex.perception.contact import CONTACT_TYPES  # noqa: F401 - the type outputs, in order


def check_input(x: torch.Tensor, channels: int, size: int, what: str) -> None:
    """Raise :class:`InputError` unless ``x`` is a finite float (B, channels, size, size)."""
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{what} input must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64, torch.float16, torch.bfloat16):
        raise InputError(f"{what} input must be a float tensor, got {x.dtype}")
    check_input_shape(tuple(x.shape), channels, size, what)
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

    Input: (B, 4, 80, 80) from :func:`~tacdex.perception.cnn.preprocess.contact_input`.
    Four stride-2 convolutions bring the canvas to 5 x 5 cells; the first adds a learned
    per-position bias (the network can read positions, like appended coordinate channels
    but at no cost), and a fully connected head reads the cells in place. About 3.5 M
    multiply-adds per frame. ``shape=1`` adds one output row to the head, the
    point-versus-patch logit (fitted afterwards on the frozen :meth:`hidden` layer).
    """

    kind = "contact"
    channels = CONTACT_CHANNELS
    size = CONTACT_SIZE

    def __init__(self, width: int = 16, hidden: int = 128, shape: int = 0) -> None:
        super().__init__()
        if shape not in (0, 1):
            raise ConfigError("shape", shape, "0 (no shape output) or 1 (point-versus-patch)")
        self.config = {"width": int(width), "hidden": int(hidden)}
        if shape:  # left out at 0: checkpoints without it read as before
            self.config["shape"] = 1
        self.outputs = CONTACT_OUTPUTS + int(shape)
        w = width
        half = self.size // 2
        self.stem = nn.Conv2d(self.channels, w, 3, stride=2, padding=1, bias=False)
        self.position = nn.Parameter(torch.zeros(1, w, half, half))
        self.features = nn.Sequential(
            nn.BatchNorm2d(w),
            nn.ReLU(inplace=True),
            _block(w, 2 * w, 2),  # 20
            _block(2 * w, 3 * w, 2),  # 10
            _block(3 * w, 4 * w, 2),  # 5
        )
        cells = (self.size // 16) ** 2
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(4 * w * cells, hidden),
            nn.ReLU(inplace=True),
            nn.Linear(hidden, self.outputs),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 4, 80, 80) float -> (B, :attr:`outputs`) raw outputs (see module doc)."""
        check_input(x, self.channels, self.size, "ContactCNN")
        return self.head_forward(x.float())

    def head_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network without the input checks (for tracing and ONNX export)."""
        return self.head[3](self._hidden(x))

    def hidden(self, x: torch.Tensor) -> torch.Tensor:
        """The last hidden layer (B, ``hidden``) the output rows read, for a checked input."""
        check_input(x, self.channels, self.size, "ContactCNN")
        return self._hidden(x.float())

    def _hidden(self, x: torch.Tensor) -> torch.Tensor:
        return self.head[:3](self.features(self.stem(x) + self.position))


class SlipCNN(nn.Module):
    """Slip state (none / stick / partial / gross) from a short clip.

    Input: (B, 6, 80, 80) from :func:`~tacdex.perception.cnn.preprocess.slip_input`, the
    clip's image channels; with ``flow=1``, (B, 17, 80, 80), the image and the tracked
    markers' flow channels. Four stride-2 convolutions to 5 x 5 cells, then mean and max
    pooling over the cells (slip shows anywhere in the contact: the same evidence counts
    wherever it lies) and a small fully connected head. About 7 M multiply-adds per frame
    (9.5 M with the flow).
    """

    kind = "slip"
    channels = SLIP_CHANNELS
    size = SLIP_SIZE

    def __init__(self, width: int = 16, hidden: int = 64, flow: int = 0) -> None:
        super().__init__()
        if flow not in (0, 1):
            raise ConfigError("flow", flow, "0 (image channels only) or 1 (and marker flow)")
        self.config = {"width": int(width), "hidden": int(hidden), "flow": int(flow)}
        self.flow = bool(flow)
        self.channels = SLIP_FLOW_INPUT_CHANNELS if flow else SLIP_CHANNELS
        w = width
        self.features = nn.Sequential(
            _block(self.channels, w, 2),  # 40
            _block(w, 2 * w, 2),  # 20
            _block(2 * w, 4 * w, 2),  # 10
            _block(4 * w, 8 * w, 2),  # 5
        )
        self.head = nn.Sequential(
            nn.Linear(16 * w, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, SLIP_CLASSES)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, 80, 80) float (C = :attr:`channels`) -> (B, 4) slip-state logits."""
        check_input(x, self.channels, self.size, "SlipCNN")
        return self.head_forward(x.float())

    def head_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network without the input checks (for tracing and ONNX export)."""
        f = self.features(x)
        return self.head(torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3))], dim=1))


MODEL_KINDS: dict[str, type[nn.Module]] = {"contact": ContactCNN, "slip": SlipCNN}


def build_model(kind: str, **kwargs: int) -> nn.Module:
    """A fresh model of ``kind`` (``contact`` or ``slip``)."""
    if kind not in MODEL_KINDS:
        raise ConfigError("kind", kind, f"one of {sorted(MODEL_KINDS)}")
    return MODEL_KINDS[kind](**kwargs)


def n_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
