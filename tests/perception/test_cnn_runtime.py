"""The CNNs' inference runtimes compute the eager network, and the estimator does not care
which one it runs on."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tacdex.errors import ConfigError
from tacdex.perception.cnn import runtime
from tacdex.perception.cnn.estimator import CNNEstimator
from tacdex.perception.cnn.models import CONTACT_OUTPUTS, ContactCNN, SlipCNN
from tacdex.perception.cnn.onnx_cache import CACHE_ENV


@pytest.mark.parametrize("cls", [ContactCNN, SlipCNN])
@pytest.mark.parametrize("backend", ["onnxruntime", "torchscript"])
def test_a_compiled_model_computes_the_eager_network(cls, backend):
    torch.manual_seed(0)
    model = cls().eval()
    # non-trivial batch-norm statistics, so folding them into the convolutions is tested
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    run, name = runtime.compile_model(model, backend, threads=1)
    assert name == backend
    x = np.random.default_rng(1).standard_normal((5, cls.channels, cls.size, cls.size))
    x = x.astype(np.float32)
    with torch.inference_mode():
        want = model(torch.from_numpy(x)).numpy()
    for batch in (x[:1], x):  # batch 1 and a batch of 5 (dynamic batch axis)
        got = run(batch)
        assert got.shape == (len(batch), want.shape[1]) and got.dtype == np.float32
        np.testing.assert_allclose(got, want[: len(batch)], rtol=1e-4, atol=1e-4)


def test_the_estimates_do_not_depend_on_the_runtime(box_edge_slide):
    _, frames = box_edge_slide
    results, outputs = {}, {}
    for backend in ("onnxruntime", "torchscript"):
        est = CNNEstimator(backend=backend)
        assert est.backend == backend
        results[backend] = [est.estimate(f) for f in frames[:12]]
        est._reference(frames[0].rgb_ref)
        x = np.stack([est.pre.inputs(est._half(f.rgb))[0] for f in frames[:12]])
        outputs[backend] = est.contact_outputs(x)
    # the networks agree to float32 round-off ...
    np.testing.assert_allclose(outputs["onnxruntime"], outputs["torchscript"], rtol=0, atol=1e-5)
    for a, b in zip(results["onnxruntime"], results["torchscript"], strict=True):
        assert a.contact.contact == b.contact.contact and a.contact.type == b.contact.type
        assert a.slip.state == b.slip.state
        if a.contact.line is not None:
            # ... and the refinement carries it on: a strip pixel can cross the noise floor
            # under one runtime and not the other (a step of ~0.01 deg, seen on AVX-512
            # CPUs), far inside the line's own stated uncertainty
            la, lb = a.contact.line, b.contact.line
            da = (la.angle_rad - lb.angle_rad + math.pi / 2) % math.pi - math.pi / 2
            assert abs(da) < 0.25 * la.angle_std_rad
            assert abs(la.offset_m - lb.offset_m) < 0.25 * la.offset_std_m


def test_auto_prefers_onnxruntime_and_falls_back_to_torchscript(monkeypatch):
    assert runtime.resolve_backend("auto") == "onnxruntime"  # installed with the package
    monkeypatch.setattr(runtime, "onnxruntime_available", lambda: False)
    assert runtime.resolve_backend("auto") == "torchscript"
    with pytest.raises(ConfigError, match="onnxruntime"):
        runtime.resolve_backend("onnxruntime")


def test_unknown_runtime_or_thread_count_is_refused():
    with pytest.raises(ConfigError, match="backend"):
        CNNEstimator(backend="tensorrt")
    with pytest.raises(ConfigError, match="threads"):
        runtime.compile_model(ContactCNN().eval(), "torchscript", threads=0)


def test_auto_falls_back_to_torchscript_when_the_export_fails(monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("no exporter in this torch")

    monkeypatch.setattr(runtime, "onnx_bytes", broken)
    model = ContactCNN().eval()
    with pytest.warns(RuntimeWarning, match="no exporter"):
        run, name = runtime.compile_model(model, "auto", threads=1)
    out = run(np.zeros((1, ContactCNN.channels, ContactCNN.size, ContactCNN.size), np.float32))
    assert name == "torchscript" and out.shape == (1, CONTACT_OUTPUTS)
    with pytest.raises(RuntimeError, match="no exporter"):  # asked for by name: no fallback
        runtime.compile_model(model, "onnxruntime", threads=1)


def test_the_estimator_names_both_runtimes_when_one_model_fell_back(monkeypatch):
    monkeypatch.setenv(CACHE_ENV, "")  # no cached graph: both models are exported
    real = runtime.onnx_bytes

    def slip_fails(model, *args, **kwargs):
        if isinstance(model, SlipCNN):
            raise RuntimeError("no exporter for this model")
        return real(model, *args, **kwargs)

    monkeypatch.setattr(runtime, "onnx_bytes", slip_fails)
    with pytest.warns(RuntimeWarning, match="no exporter"):
        est = CNNEstimator()
    assert est.backend == "onnxruntime+torchscript"
