"""Inference runtimes of the CNNs: ONNX Runtime when installed, else frozen TorchScript.

At batch 1 on one CPU core a model this small (a few million multiply-adds) spends most of
its time in framework overhead rather than in arithmetic, and ONNX Runtime's CPU kernels
carry much less of it than PyTorch's: ``python benchmarks/bench_cnn.py`` reports the
per-frame latency of the estimator with either runtime. Both runtimes compute the same
network from the same checkpoint (BN folded into the convolutions, no input checks); their
outputs agree to float32 round-off (``tests/perception/test_cnn_runtime.py``).

:func:`compile_model` turns a loaded model into a function of a (B, C, S, S) float32 array
that returns its raw (B, outputs) float32 array. The ONNX graph is exported in memory from
the checkpoint each time (under a second), so it can never disagree with the weights; no
ONNX file is shipped or read.
"""

from __future__ import annotations

import copy
import io
import warnings
from collections.abc import Callable

import numpy as np
import torch

from tacdex.errors import ConfigError

#: the runtimes :func:`compile_model` knows; ``auto`` is ONNX Runtime when importable
BACKENDS: tuple[str, ...] = ("auto", "onnxruntime", "torchscript")
_LAYOUT = torch.channels_last

CompiledModel = Callable[[np.ndarray], np.ndarray]


class _Plain(torch.nn.Module):
    """The network without its Python-side input checks (graph ops only)."""

    def __init__(self, inner: torch.nn.Module) -> None:
        super().__init__()
        self.inner = inner

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.inner.head_forward(x)


def onnxruntime_available() -> bool:
    """Whether the ``onnxruntime`` backend can be built (``onnx`` and ``onnxruntime``)."""
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(backend: str) -> str:
    """``backend`` checked against :data:`BACKENDS`, with ``auto`` made concrete."""
    if backend not in BACKENDS:
        raise ConfigError("backend", backend, f"one of {', '.join(BACKENDS)}")
    if backend == "auto":
        return "onnxruntime" if onnxruntime_available() else "torchscript"
    if backend == "onnxruntime" and not onnxruntime_available():
        raise ConfigError(
            "backend", backend, "installed onnx and onnxruntime (pip install onnx onnxruntime)"
        )
    return backend


def _torchscript(model: torch.nn.Module) -> CompiledModel:
    """A frozen, channels-last TorchScript trace of ``model.head_forward``."""
    x = torch.zeros(1, model.channels, model.size, model.size).contiguous(memory_format=_LAYOUT)
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript still works
        plain = _Plain(copy.deepcopy(model)).eval().to(memory_format=_LAYOUT)
        traced = torch.jit.freeze(torch.jit.trace(plain, x))
        for _ in range(3):  # the profiling runs of the TorchScript executor
            traced(x)

    def run(inputs: np.ndarray) -> np.ndarray:
        t = torch.from_numpy(np.ascontiguousarray(inputs, np.float32))
        with torch.inference_mode():
            return traced(t.contiguous(memory_format=_LAYOUT)).numpy()

    return run


def onnx_bytes(model: torch.nn.Module, opset: int = 17) -> bytes:
    """The model's graph as ONNX (dynamic batch axis; input ``input``, output ``output``)."""
    buf = io.BytesIO()
    x = torch.zeros(1, model.channels, model.size, model.size)
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notes
        torch.onnx.export(
            _Plain(copy.deepcopy(model)).eval(),
            (x,),
            buf,
            input_names=["input"],
            output_names=["output"],
            dynamic_axes={"input": {0: "batch"}, "output": {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
    return buf.getvalue()


def _onnxruntime(model: torch.nn.Module, threads: int) -> CompiledModel:
    """An ONNX Runtime CPU session of ``model`` with ``threads`` intra-op threads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # idle worker threads sleep instead of spinning: the loop shares its core with physics,
    # rendering and the QPs
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(onnx_bytes(model), opts, providers=["CPUExecutionProvider"])

    def run(inputs: np.ndarray) -> np.ndarray:
        return session.run(None, {"input": np.ascontiguousarray(inputs, np.float32)})[0]

    return run


def compile_model(
    model: torch.nn.Module, backend: str = "auto", threads: int | None = None
) -> tuple[CompiledModel, str]:
    """An inference function of ``model`` and the runtime it uses.

    Args:
        model: a loaded :class:`~tacdex.perception.cnn.models.ContactCNN` or ``SlipCNN``.
        backend: one of :data:`BACKENDS`.
        threads: intra-op threads (default: ``torch.get_num_threads()``, so a process
            limited to one thread for torch is limited for both runtimes).

    Returns:
        ``(run, name)``: ``run`` maps a (B, C, S, S) float32 array of preprocessed inputs
        to the raw (B, outputs) float32 array; ``name`` is the concrete backend. With
        ``auto``, a model ONNX Runtime cannot take (its export or session fails) runs on
        TorchScript, with a ``RuntimeWarning`` naming the cause.
    """
    name = resolve_backend(backend)
    n = int(threads) if threads is not None else torch.get_num_threads()
    if n < 1:
        raise ConfigError("threads", threads, "an integer >= 1")
    if name == "onnxruntime":
        try:
            return _onnxruntime(model, n), name
        except Exception as exc:  # e.g. a torch release without this exporter
            if backend != "auto":
                raise
            warnings.warn(
                f"ONNX Runtime unavailable for this model ({type(exc).__name__}: {exc}); "
                "running it with TorchScript",
                RuntimeWarning,
                stacklevel=2,
            )
    return _torchscript(model), "torchscript"
