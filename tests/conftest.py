"""Shared, seeded test fixtures: scripted renders reused across the session."""

from __future__ import annotations

import math
import os

import pytest

from tacdex.perception.cnn.onnx_cache import CACHE_ENV
from tacdex.sim import ImageOptions, ScriptedPress, render_scripted


@pytest.fixture(scope="session", autouse=True)
def _onnx_cache(tmp_path_factory):
    """The session's own cache of exported CNN graphs (never the user's; subprocesses
    started by tests inherit it)."""
    saved = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = str(tmp_path_factory.mktemp("cache"))
    yield
    if saved is None:
        os.environ.pop(CACHE_ENV, None)
    else:
        os.environ[CACHE_ENV] = saved


@pytest.fixture(scope="session")
def box_edge_slide():
    """A 30 mm box edge at 30 deg pressed 0.5 mm, sliding 2 mm and twisting 5 deg (noisy)."""
    scenario = ScriptedPress(
        object="box",
        size_mm=(30.0, 30.0, 30.0),
        rpy_rad=(math.pi / 4, 0.0, math.radians(30.0)),
        press_m=0.5e-3,
        slide_m=(0.002, 0.0),
        twist_rad=math.radians(5.0),
        frames=40,
    )
    return scenario, render_scripted(scenario, options=ImageOptions.noisy(), seed=7)
