"""Inference runtimes of the CNNs: ONNX Runtime when installed, else frozen TorchScript.

At batch 1 on one CPU core a model this small (a few million multiply-adds) spends most of
its time in framework overhead rather than in arithmetic, and ONNX Runtime's CPU kernels
carry much less of it than PyTorch's: ``python benchmarks/bench_cnn.py`` reports the
per-frame latency of the estimator with either runtime. Both runtimes compute the same
network from the same checkpoint (BN folded into the convolutions, no input checks); their
outputs agree to float32 round-off (``tests/perception/test_cnn_runtime.py``).

:func:`compile_model` turns a loaded model into a function of a (B, C, S, S) float32 array
that returns its raw (B, outputs) float32 array; :func:`load_model` does the same from a
checkpoint file. The ONNX graph is exported from the checkpoint's weights, never shipped;
:func:`load_model` keeps it in an on-disk cache keyed by the checkpoint's bytes
(:mod:`~tacdex.perception.cnn.onnx_cache`), so a later start reads the graph of those very
weights back without importing torch or ``onnx`` at all. torch is imported only to build,
trace or export a model.
"""

from __future__ import annotations

import copy
import importlib.util
import io
import os
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tacdex.errors import ConfigError
from tacdex.perception.cnn import onnx_cache
from tacdex.perception.cnn.onnx_cache import ModelInfo

if TYPE_CHECKING:  # torch is imported only where a model is built, traced or exported
    import torch

#: the runtimes :func:`compile_model` knows; ``auto`` is ONNX Runtime when importable
BACKENDS: tuple[str, ...] = ("auto", "onnxruntime", "torchscript")

CompiledModel = Callable[[np.ndarray], np.ndarray]


def _plain(model: torch.nn.Module) -> torch.nn.Module:
    """A copy of ``model`` without its Python-side input checks (graph ops only)."""
    import torch

    class Plain(torch.nn.Module):
        def __init__(self, inner: torch.nn.Module) -> None:
            super().__init__()
            self.inner = inner

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.inner.head_forward(x)

    return Plain(copy.deepcopy(model)).eval()


def onnxruntime_available() -> bool:
    """Whether the ``onnxruntime`` backend can be built: ``onnxruntime`` importable, and
    ``onnx`` installed (torch's exporter needs it; it is not imported here)."""
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return importlib.util.find_spec("onnx") is not None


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


def default_threads() -> int:
    """Intra-op threads when none are asked for: torch's own count when torch is loaded
    (so a process limited to one thread for torch is limited for both runtimes), else
    ``OMP_NUM_THREADS`` when set (torch would read it), else the cores this process may
    run on."""
    if "torch" in sys.modules:
        return int(sys.modules["torch"].get_num_threads())
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.strip().isdigit() and int(env) >= 1:
        return int(env)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _torchscript(model: torch.nn.Module) -> CompiledModel:
    """A frozen, channels-last TorchScript trace of ``model.head_forward``."""
    import torch

    layout = torch.channels_last
    x = torch.zeros(1, model.channels, model.size, model.size).contiguous(memory_format=layout)
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # TorchScript still works
        plain = _plain(model).to(memory_format=layout)
        traced = torch.jit.freeze(torch.jit.trace(plain, x))
        for _ in range(3):  # the profiling runs of the TorchScript executor
            traced(x)

    def run(inputs: np.ndarray) -> np.ndarray:
        t = torch.from_numpy(np.ascontiguousarray(inputs, np.float32))
        with torch.inference_mode():
            return traced(t.contiguous(memory_format=layout)).numpy()

    return run


def onnx_bytes(model: torch.nn.Module, opset: int = 17) -> bytes:
    """The model's graph as ONNX (dynamic batch axis; input ``input``, output ``output``)."""
    import torch

    buf = io.BytesIO()
    x = torch.zeros(1, model.channels, model.size, model.size)
    with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notes
        torch.onnx.export(
            _plain(model),
            (x,),
            buf,
            input_names=["input"],
            output_names=["output"],
            dynamic_axes={"input": {0: "batch"}, "output": {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
    return buf.getvalue()


def onnxruntime_session(graph: bytes, threads: int) -> CompiledModel:
    """An ONNX Runtime CPU session of an ONNX ``graph`` with ``threads`` intra-op threads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # idle worker threads sleep instead of spinning: the loop shares its core with physics,
    # rendering and the QPs
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(graph, opts, providers=["CPUExecutionProvider"])

    def run(inputs: np.ndarray) -> np.ndarray:
        return session.run(None, {"input": np.ascontiguousarray(inputs, np.float32)})[0]

    return run


def _thread_count(threads: int | None) -> int:
    n = int(threads) if threads is not None else default_threads()
    if n < 1:
        raise ConfigError("threads", threads, "an integer >= 1")
    return n


def compile_model(
    model: torch.nn.Module,
    backend: str = "auto",
    threads: int | None = None,
    on_export: Callable[[bytes], Any] | None = None,
) -> tuple[CompiledModel, str]:
    """An inference function of ``model`` and the runtime it uses.

    Args:
        model: a loaded :class:`~tacdex.perception.cnn.models.ContactCNN` or ``SlipCNN``.
        backend: one of :data:`BACKENDS`.
        threads: intra-op threads (default :func:`default_threads`).
        on_export: called with the ONNX graph once ONNX Runtime has accepted it.

    Returns:
        ``(run, name)``: ``run`` maps a (B, C, S, S) float32 array of preprocessed inputs
        to the raw (B, outputs) float32 array; ``name`` is the concrete backend. With
        ``auto``, a model ONNX Runtime cannot take (its export or session fails) runs on
        TorchScript, with a ``RuntimeWarning`` naming the cause.
    """
    name = resolve_backend(backend)
    n = _thread_count(threads)
    if name == "onnxruntime":
        try:
            graph = onnx_bytes(model)
            run = onnxruntime_session(graph, n)
        except Exception as exc:  # e.g. a torch release without this exporter
            if backend != "auto":
                raise
            warnings.warn(
                f"ONNX Runtime unavailable for this model ({type(exc).__name__}: {exc}); "
                "running it with TorchScript",
                RuntimeWarning,
                stacklevel=2,
            )
        else:
            if on_export is not None:
                on_export(graph)
            return run, name
    return _torchscript(model), "torchscript"


@dataclass
class LoadedModel:
    """A checkpoint ready to run: :attr:`run` maps a (B, C, S, S) float32 array of
    preprocessed inputs to the raw (B, outputs) float32 array on :attr:`backend`;
    :attr:`info` describes the model. :meth:`module` builds the torch module itself."""

    path: Path
    info: ModelInfo
    run: CompiledModel
    backend: str
    _module: Any = None

    def module(self) -> torch.nn.Module:
        """The checkpoint's torch model (built, and torch imported, on first use)."""
        if self._module is None:
            from tacdex.perception.cnn.checkpoint import load_checkpoint

            self._module = load_checkpoint(self.path, self.info.kind)[0]
        return self._module


def load_model(
    path: str | os.PathLike, kind: str, backend: str = "auto", threads: int | None = None
) -> LoadedModel:
    """Load the checkpoint ``path`` (of model ``kind``) onto an inference runtime.

    On ONNX Runtime the exported graph is kept in the on-disk cache
    (:mod:`~tacdex.perception.cnn.onnx_cache`): a checkpoint exported before, by any
    process, starts without torch or ``onnx`` being imported. Otherwise as
    :func:`compile_model` over :func:`~tacdex.perception.cnn.checkpoint.load_checkpoint`,
    with its errors (a missing file, a checkpoint of another kind or version).
    """
    name = resolve_backend(backend)
    n = _thread_count(threads)
    p = Path(path)
    if name == "onnxruntime" and p.is_file():
        cached = onnx_cache.read(p, kind)
        if cached is not None:
            graph, info = cached
            try:
                return LoadedModel(p, info, onnxruntime_session(graph, n), name)
            except Exception:  # a graph this onnxruntime refuses: export anew
                pass
    from tacdex.perception.cnn.checkpoint import load_checkpoint

    model, meta = load_checkpoint(p, kind)
    info = ModelInfo(
        kind=kind,
        channels=int(model.channels),
        size=int(model.size),
        flow=bool(getattr(model, "flow", False)),
        meta=meta,
    )
    run, used = compile_model(
        model, backend, n, on_export=lambda graph: onnx_cache.write(p, graph, info)
    )
    return LoadedModel(p, info, run, used, model)
