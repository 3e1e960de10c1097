"""Shared, seeded test fixtures: scripted renders reused across the session."""

from __future__ import annotations

import math

import pytest

from tacdex.sim import ImageOptions, ScriptedPress, render_scripted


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
