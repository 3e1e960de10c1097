"""The lab's tactile-dexterity setups as planar contact systems with force and step limits.

Published figures (thesis ch. 4, DESIGN.md §5): pull (box 0.144 x 0.09 m, 0.1 kg; palm mu
0.3, table 0.2; normal force 0–5 N, steps 2 N / 5 deg), pivot / levering (0–15 N,
0.5 N / 1 deg), grasp (0–10 N, 2 N / 5 deg). The press map is 300 N/m (a normal-force
increment ``dn`` becomes a palm displacement ``dn / 300`` m into the object).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.control.mechanics import Contact, PlanarSystem, angle_from_normal, rotation_2d
from tacdex.errors import ConfigError

SETUP_NAMES: tuple[str, ...] = ("pull", "pivot", "grasp")


@dataclass(frozen=True)
class StepLimits:
    """Limits of one control step.

    Attributes:
        normal_force_max_n: largest palm normal force (N).
        normal_step_n: largest change of a palm's normal force per step (N).
        angle_step_rad: largest change of a palm's angle per step (rad).
        press_stiffness_n_per_m: gel/palm stiffness mapping force increments to press depth.
    """

    normal_force_max_n: float
    normal_step_n: float
    angle_step_rad: float
    press_stiffness_n_per_m: float = 300.0

    def __post_init__(self) -> None:
        for name in (
            "normal_force_max_n",
            "normal_step_n",
            "angle_step_rad",
            "press_stiffness_n_per_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(name, v, "a finite value > 0")


@dataclass(frozen=True)
class DexSetup:
    """A contact system together with the limits its controller respects."""

    name: str
    system: PlanarSystem
    limits: StepLimits

    def __post_init__(self) -> None:
        if self.name not in SETUP_NAMES:
            raise ConfigError("name", self.name, f"one of {SETUP_NAMES}")


def _check_box(width_m: float, height_m: float, mass_kg: float) -> None:
    for name, v in (("width_m", width_m), ("height_m", height_m), ("mass_kg", mass_kg)):
        if not (math.isfinite(v) and v > 0.0):
            raise ConfigError(name, v, "a finite value > 0")


def pull_setup(
    width_m: float = 0.144,
    height_m: float = 0.09,
    mass_kg: float = 0.1,
    mu_palm: float = 0.3,
    mu_table: float = 0.2,
    palm_half_m: float = 0.03,
    direction: int = 1,
) -> DexSetup:
    """Palm on top drags the box along ``direction * x``; the table slides under both corners.

    Box centred at the origin, resting on the table at ``z = -height_m / 2``.
    """
    _check_box(width_m, height_m, mass_kg)
    if direction not in (-1, 1):
        raise ConfigError("direction", direction, "+1 or -1")
    limits = StepLimits(5.0, 2.0, math.radians(5.0))
    p = min(palm_half_m, width_m / 2.0)
    a_top = angle_from_normal((0.0, -1.0))  # palm presses down; its tangent is (-1, 0)
    top_mode = "stick"
    table_mode = "slide_pos" if direction == 1 else "slide_neg"
    contacts = (
        Contact(
            "palm_rear",
            (-p, height_m / 2),
            a_top,
            mu_palm,
            "palm",
            0,
            top_mode,
            limits.normal_force_max_n,
        ),
        Contact(
            "palm_front",
            (p, height_m / 2),
            a_top,
            mu_palm,
            "palm",
            0,
            top_mode,
            limits.normal_force_max_n,
        ),
        Contact(
            "table_rear", (-width_m / 2, -height_m / 2), 0.0, mu_table, "table", -1, table_mode
        ),
        Contact(
            "table_front", (width_m / 2, -height_m / 2), 0.0, mu_table, "table", -1, table_mode
        ),
    )
    return DexSetup("pull", PlanarSystem(contacts, mass_kg), limits)


def pivot_setup(
    width_m: float = 0.09,
    height_m: float = 0.052,
    mass_kg: float = 0.1,
    tilt_rad: float = math.radians(20.0),
    mu_palm: float = 0.5,
    mu_table: float = 0.5,
) -> DexSetup:
    """Box tipped by ``tilt_rad`` about its bottom +x edge, which rests on the table at 0.

    Palm 0 pushes the rear (-x) face, palm 1 holds the top (+z) face above the pivot; both
    ride the rotating box. The pivot contact must stick.
    """
    _check_box(width_m, height_m, mass_kg)
    if not (0.0 <= tilt_rad <= math.pi / 2):
        raise ConfigError("tilt_rad", tilt_rad, "[0, pi/2] rad")
    limits = StepLimits(15.0, 0.5, math.radians(1.0))
    rot = rotation_2d(-tilt_rad)  # tipping over +x is a clockwise rotation in x-z
    corner = np.array([width_m / 2, -height_m / 2])
    com = -rot @ corner

    def world(p_obj: tuple[float, float]) -> tuple[float, float]:
        w = com + rot @ np.asarray(p_obj)
        return (float(w[0]), float(w[1]))

    rear_n = rot @ np.array([1.0, 0.0])
    top_n = rot @ np.array([0.0, -1.0])
    contacts = (
        Contact(
            "palm_rear",
            world((-width_m / 2, height_m / 4)),
            angle_from_normal(rear_n),
            mu_palm,
            "palm",
            0,
            "stick",
            limits.normal_force_max_n,
        ),
        Contact(
            "palm_top",
            world((width_m / 4, height_m / 2)),
            angle_from_normal(top_n),
            mu_palm,
            "palm",
            1,
            "stick",
            limits.normal_force_max_n,
        ),
        Contact("table_pivot", (0.0, 0.0), 0.0, mu_table, "table", -1, "stick"),
    )
    system = PlanarSystem(contacts, mass_kg, com_m=(float(com[0]), float(com[1])))
    return DexSetup("pivot", system, limits)


def grasp_setup(
    width_m: float = 0.09,
    height_m: float = 0.052,
    mass_kg: float = 0.1,
    mu_palm: float = 0.5,
    palm_height_m: float = 0.0,
) -> DexSetup:
    """Two palms squeeze the lifted box on its -x / +x faces at height ``palm_height_m``."""
    _check_box(width_m, height_m, mass_kg)
    if abs(palm_height_m) > height_m / 2:
        raise ConfigError("palm_height_m", palm_height_m, f"|value| <= {height_m / 2} m")
    limits = StepLimits(10.0, 2.0, math.radians(5.0))
    contacts = (
        Contact(
            "palm_left",
            (-width_m / 2, palm_height_m),
            angle_from_normal((1.0, 0.0)),
            mu_palm,
            "palm",
            0,
            "stick",
            limits.normal_force_max_n,
        ),
        Contact(
            "palm_right",
            (width_m / 2, palm_height_m),
            angle_from_normal((-1.0, 0.0)),
            mu_palm,
            "palm",
            1,
            "stick",
            limits.normal_force_max_n,
        ),
    )
    return DexSetup("grasp", PlanarSystem(contacts, mass_kg), limits)


def make_setup(name: str, **kwargs: float) -> DexSetup:
    """Build the setup called ``name`` (one of :data:`SETUP_NAMES`)."""
    builders = {"pull": pull_setup, "pivot": pivot_setup, "grasp": grasp_setup}
    if name not in builders:
        raise ConfigError("setup", name, f"one of {SETUP_NAMES}")
    return builders[name](**kwargs)
