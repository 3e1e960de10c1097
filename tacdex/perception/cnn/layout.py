"""The layout of the two models' inputs and outputs, without torch.

The estimator reads the models' raw outputs as numpy arrays from whichever runtime runs them
(:mod:`~tacdex.perception.cnn.runtime`), so what it needs to know about them lives here,
importable without torch: the contact model's output fields (:func:`split_contact`) and the
input check (:func:`check_input_shape`) the models themselves apply
(:func:`tacdex.perception.cnn.models.check_input`), and the checkpoint format's version.

Contact-model output (B, :data:`CONTACT_OUTPUTS`): presence logit, one logit per contact
type (:data:`tacdex.perception.contact.CONTACT_TYPES`), the :data:`REGRESSION_FIELDS`
(canvas units, see :func:`tacdex.perception.cnn.preprocess.line_labels`), then one
log-variance per regressed value; a model with a shape output (``ContactCNN(shape=1)``)
has one column more (:func:`shape_logit`). Slip-model output (B, :data:`SLIP_CLASSES`): logits of
none / stick / partial / gross.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tacdex.errors import InputError
from tacdex.perception.contact import CONTACT_TYPES

#: checkpoint format name and version (:mod:`~tacdex.perception.cnn.checkpoint`); a
#: checkpoint of another version is refused with a clear error
FORMAT = "tacdex-cnn"
CHECKPOINT_VERSION = 1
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
#: range the predicted log-variances are clipped to (training and inference alike)
LOGVAR_MIN, LOGVAR_MAX = -14.0, 4.0


def split_contact(out: Any) -> tuple:
    """(presence logit (B,), type logits (B, 4), values (B, 8), log-variances (B, 8)).

    Takes a torch tensor (training) or a numpy array (inference) and returns the same kind.
    """
    nt = len(CONTACT_TYPES)
    lv = out[:, 1 + nt + N_REG : CONTACT_OUTPUTS]
    if isinstance(lv, np.ndarray):
        lv = np.clip(lv, LOGVAR_MIN, LOGVAR_MAX)
    else:  # a torch tensor
        lv = lv.clamp(LOGVAR_MIN, LOGVAR_MAX)
    return out[:, 0], out[:, 1 : 1 + nt], out[:, 1 + nt : 1 + nt + N_REG], lv


def shape_logit(out: Any) -> Any:
    """The point-versus-patch logit (B,) of a model with a shape output, else None.

    It types a contact that is not a line: > 0 a point (a rounded indenter: a sphere's
    cap), <= 0 a patch (a flat face). Fitted on the frozen network's last hidden layer by
    ``python -m tacdex.perception.cnn.shape_fit``; the other outputs do not depend on it.
    """
    return out[:, CONTACT_OUTPUTS] if out.shape[1] > CONTACT_OUTPUTS else None


def check_input_shape(shape: tuple[int, ...], channels: int, size: int, what: str) -> None:
    """Raise :class:`InputError` unless ``shape`` is (B, channels, size, size)."""
    shape = tuple(int(n) for n in shape)
    if len(shape) != 4 or shape[1:] != (channels, size, size):
        raise InputError(
            f"{what} input must have shape (B, {channels}, {size}, {size}) (see "
            f"tacdex.perception.cnn.preprocess), got {shape}"
        )
