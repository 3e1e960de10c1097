"""Pivot primitive: the box rotates by 90 deg about one of its bottom edges, which stays on
the table, and lands on the adjacent face.

Two palms ride a frame rotating about the pivot edge (as in the lab's port): palm 0 pushes
the rear face (opposite the tipping direction) a quarter height above its centre, palm 1
holds the top face a quarter width towards the pivot, i.e. nearly above the edge (the
planar contact model of :func:`tacdex.control.setups.pivot_setup`).
Phases: 0 = pushing the box ahead, flat on its face (with a goal further along the tipping
direction than a pure pivot lands it), 1 = turning about the edge, 2 = pushing the box back,
flat on its new face (with a goal short of where a pure pivot lands it). The rear palm
presses to its gel's limit through the first :data:`PIVOT_ONSET_RAD` of the turn.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.control.placements import Box, PlanarPose, rot_z
from tacdex.control.primitives.trajectory import (
    PoseTrajectory,
    PrimitivePlan,
    axis_angle,
    frame_from_z,
)
from tacdex.errors import ConfigError

#: Tipping directions in the box's yaw frame (``+x``: along R_z(yaw) e_x).
PIVOT_DIRECTIONS: tuple[str, ...] = ("+x", "-x", "+y", "-y")
ANGLE_STEP_RAD: float = math.radians(1.0)
#: Pivot onset: while the box starts to turn (the steps of the turn that start less than
#: ``PIVOT_ONSET_RAD`` into it), the rear palm (palm 0) presses as deep as its gel allows
#: (:attr:`~tacdex.control.primitives.trajectory.PrimitivePlan.full_press`): its friction
#: on the rear face must lift the box off its face, and a box that slides ahead instead of
#: turning leaves that palm sliding up its face. Ground-truth feedback does the same through
#: the contact-state controller (its palms in gross slip from the first frames: the press
#: rises to the limit and stays there past 20 deg); the estimators see a sliding box face
#: that fills the view as a steady shear, i.e. as stick (traced on trials 25, 49, 77 of
#: ``tacdex trial --primitive pivot --seed 7``: the box slid 10-20 mm on its face and was
#: never turned).
PIVOT_ONSET_RAD: float = math.radians(20.0)
_UP = np.array([0.0, 0.0, 1.0])


def pivot_direction(start: PlanarPose, direction: str) -> np.ndarray:
    """World unit vector (horizontal) of ``direction`` for a box at ``start``."""
    if direction not in PIVOT_DIRECTIONS:
        raise ConfigError("direction", direction, f"one of {PIVOT_DIRECTIONS}")
    local = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}
    lx, ly = local[direction]
    return rot_z(start.yaw_rad) @ np.array([lx, ly, 0.0])


def _geometry(
    box: Box, start: PlanarPose, direction: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    d = pivot_direction(start, direction)
    r0 = start.rotation()
    depth = float(np.abs(r0.T @ d) @ np.asarray(box.size_m))  # extent along d (m)
    h = box.height_on(start.face)
    pivot = start.position(box) + 0.5 * depth * d - 0.5 * h * _UP
    return d, np.cross(_UP, d), pivot, depth, h


def pivot_result(box: Box, start: PlanarPose, direction: str) -> PlanarPose:
    """The planar pose after pivoting ``start`` towards ``direction``."""
    _, axis, pivot, _, _ = _geometry(box, start, direction)
    rot = axis_angle(axis, math.pi / 2)
    centre = pivot + rot @ (start.position(box) - pivot)
    return PlanarPose.from_rotation(centre[0], centre[1], rot @ start.rotation())


def pivot_plan(
    box: Box,
    start: PlanarPose,
    direction: str,
    angle_step_rad: float = ANGLE_STEP_RAD,
    goal: PlanarPose | None = None,
) -> PrimitivePlan:
    """Pivot the box at ``start`` by 90 deg towards ``direction`` about its bottom edge.

    ``goal`` (optional, on the face the pivot lands on): the box lands on ``goal`` rather
    than where a pure pivot puts it (:func:`pivot_result`). The part of that shift along the
    tipping direction is made flat on a face, by the palm behind the box: a shift ahead
    first (phase 0: the rear palm pushes the box on its face), a shift back last (phase 2:
    the top palm, on the box's front face after the turn, pushes it back on its new face).
    The rest (across the tipping direction, and the turn about the vertical) is made while
    the box turns (phase 1): the edge slides on the table in proportion to the angle
    turned, the palms dragging it. (A box made to move ahead while turning tends to fall
    onto its new face early, and the rear palm, still sweeping its arc, then pushes it past
    the goal; an edge made to slide back while the box turns drags against the push that
    turns it.)
    """
    if not (math.isfinite(angle_step_rad) and 0 < angle_step_rad <= math.pi / 4):
        raise ConfigError("angle_step_rad", angle_step_rad, "(0, pi/4] rad")
    d, axis, pivot, depth, h = _geometry(box, start, direction)
    c0, r0 = start.position(box), start.rotation()
    shift, turn = np.zeros(3), 0.0
    if goal is not None:
        land = pivot_result(box, start, direction)
        if goal.face != land.face:
            raise ConfigError("goal", goal, f"a pose on face {land.face}, where the pivot lands")
        turn = (goal.yaw_rad - land.yaw_rad + math.pi) % (2 * math.pi) - math.pi
        centre = land.position(box)
        shift = goal.position(box) - pivot - rot_z(turn) @ (centre - pivot)
        shift[2] = 0.0
    palms0 = [
        (c0 - 0.5 * depth * d + 0.25 * h * _UP, frame_from_z(d, _UP)),
        (c0 + 0.25 * depth * d + 0.5 * h * _UP, frame_from_z(-_UP, d)),
    ]
    n = 1 + math.ceil((math.pi / 2) / angle_step_rad - 1e-9)
    # phase 0: the rear palm first pushes the box, flat on its face, along the tipping
    # direction by the forward part of the shift (steps of at most 1 mm); phase 1: it turns
    # about its edge, which slides across and turns with the angle turned; phase 2: the
    # front palm (the top palm before the turn) pushes it back by the backward part
    ahead = max(float(shift @ d), 0.0) * d
    behind = min(float(shift @ d), 0.0) * d
    pushes = math.ceil(float(np.linalg.norm(ahead)) / 1e-3)  # none without a goal ahead
    backs = math.ceil(float(np.linalg.norm(behind)) / 1e-3)  # none without a goal behind
    # (u, a, w): fraction of the push ahead made, angle turned, fraction of the push back
    steps = [(float(u), 0.0, 0.0) for u in np.linspace(0.0, 1.0, pushes + 1)[:-1]]
    steps += [(1.0, float(a), 0.0) for a in np.linspace(0.0, math.pi / 2, n)]
    steps += [(1.0, math.pi / 2, float(w)) for w in np.linspace(0.0, 1.0, backs + 1)[1:]]
    obj_p, obj_r = [], []
    palm_p: list[list[np.ndarray]] = [[], []]
    palm_r: list[list[np.ndarray]] = [[], []]
    for u, a, w in steps:
        f = a / (math.pi / 2)
        rot = rot_z(f * turn) @ axis_angle(axis, a)
        edge = pivot + u * ahead + f * (shift - ahead - behind) + w * behind
        obj_p.append(edge + rot @ (c0 - pivot))
        obj_r.append(rot @ r0)
        for j, (p, r) in enumerate(palms0):
            palm_p[j].append(edge + rot @ (p - pivot))
            palm_r[j].append(rot @ r)
    obj = PoseTrajectory.from_matrices(np.array(obj_p), np.array(obj_r))
    palms = tuple(
        PoseTrajectory.from_matrices(np.array(palm_p[j]), np.array(palm_r[j])) for j in range(2)
    )
    phase = np.r_[np.zeros(pushes, np.int64), np.ones(n, np.int64), np.full(backs, 2, np.int64)]
    # the rear palm's onset press: on every step of the turn that starts below the onset
    # angle (a step arrives at its sample, as the phase labels do)
    start_angle = np.array([a for _, a, _ in steps])
    start_angle = np.r_[start_angle[:1], start_angle[:-1]]
    full_press = np.zeros((len(steps), 2), bool)
    full_press[:, 0] = (phase == 1) & (start_angle < PIVOT_ONSET_RAD - 1e-9)
    return PrimitivePlan("pivot", obj, palms, phase, full_press)
