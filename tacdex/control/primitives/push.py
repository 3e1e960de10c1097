"""Push primitive: the box follows a Dubins path between planar poses, pushed by one palm.

Dubins paths (shortest curves of bounded curvature with fixed start and end headings) are
built from the six words LSL, RSR, LSR, RSL, RLR, LRL; each candidate is integrated in closed
form and kept only when it really ends at the goal, and the shortest is taken. The lab's
port used a turning radius of 0.125 m and samples every 7.5 mm.

The palm pushes the box's face opposite to its body +x axis (box heading = path heading);
its z axis points along the heading into the box. A push takes the gentlest turns that
reach the goal without looping back (:func:`push_path`), and the palm sits across the face
where the path's turns need the push line (:func:`push_palm_offset_m`): a flat palm turns
the box by moving its centre of pressure across the face, which it can do only up to half
its width from its own centre, and a palm centred on the face left the contact on its rim
while the box turned at 0.55-0.66 of the palm's rate (``benchmarks/push_trace.py``).
Phases: 0 = pushing along the path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.control.placements import Box, PlanarPose, face_rotation
from tacdex.control.primitives.trajectory import PoseTrajectory, PrimitivePlan, frame_from_z
from tacdex.errors import ConfigError, InfeasibleError

TURNING_RADIUS_M: float = 0.125
SAMPLE_STEP_M: float = 0.0075
#: Largest turning radius a push tries (m). Quasi-statically, a box on its four corners
#: turning at radius R needs its push line off the face centre by a distance that grows as
#: R shrinks (:func:`push_line_offset_m`): 31 mm for the default box at 0.125 m, 13 mm at
#: 0.2 m. A palm centred on the face can move its centre of pressure only half its width
#: (20 mm for the palms' 40 mm pads); past that the contact rolls onto the palm's rim and the
#: box turns less than the palm.
GENTLEST_RADIUS_M: float = 0.3
#: Half the width of the palms' gel pads across the pushed face (m): the farthest a flat palm
#: can move its centre of pressure from its own centre.
PAD_HALF_WIDTH_M: float = 0.02
#: The palm's centre stays this far inside its pad's reach of the face centre (m), so the pad
#: still covers the centre line and can push straight (see :func:`push_palm_offset_m`).
PAD_MARGIN_M: float = 0.005
#: Radii tried, geometrically spaced from the gentlest down to the turning radius.
RADIUS_STEPS: int = 8
#: A path longer than LOOP_FACTOR x the straight distance + LOOP_EXTRA_M loops back.
LOOP_FACTOR: float = 1.25
LOOP_EXTRA_M: float = 0.01
_TAU = 2.0 * math.pi


def corner_friction_wrench(half_x_m: float, half_y_m: float, yaw_rate_per_m: float) -> np.ndarray:
    """Table friction wrench (f_x, f_y, m_z) on a box moving at unit speed along its +x.

    The box rests on its four footprint corners (+-``half_x_m``, +-``half_y_m``), each
    carrying a quarter of the load; it turns at ``yaw_rate_per_m`` (rad per m travelled, the
    path's curvature). Each corner's Coulomb friction opposes its velocity. Units: the total
    friction force (mu m g), and that times metres for m_z, about the box centre.
    """
    w = np.zeros(3)
    for x in (-half_x_m, half_x_m):
        for y in (-half_y_m, half_y_m):
            v = np.array([1.0 - yaw_rate_per_m * y, yaw_rate_per_m * x])
            f = -0.25 * v / np.linalg.norm(v)
            w += (f[0], f[1], x * f[1] - y * f[0])
    return w


def push_line_offset_m(size_m: tuple[float, float, float], radius_m: float) -> float:
    """How far from the rear face's centre (m, along body +y) a pure push must act to turn the
    box (extents ``size_m``, on its -z face) at ``radius_m`` (m, > 0: to the left)."""
    f_x, _, m_z = corner_friction_wrench(0.5 * size_m[0], 0.5 * size_m[1], 1.0 / radius_m)
    # the palm cancels the friction: a push -f_x along +x at (-a, p) has moment p f_x = -m_z
    return float(-m_z / f_x)


def _arc_push_lines(
    path: DubinsPath, size_m: tuple[float, float, float]
) -> list[tuple[float, float]]:
    """(length m, push line m off the face centre) of each arc of ``path``: the line is to
    the right of the centre (< 0) on a left turn (see :func:`push_line_offset_m`)."""
    need_left = push_line_offset_m(size_m, path.radius_m)
    return [
        (seg, need_left if kind == "L" else -need_left)
        for kind, seg in zip(path.word, path.segments_m, strict=True)
        if kind != "S"
    ]


def push_palm_offset_m(
    path: DubinsPath,
    size_m: tuple[float, float, float],
    pad_half_width_m: float = PAD_HALF_WIDTH_M,
    margin_m: float = PAD_MARGIN_M,
) -> float:
    """Where the palm's centre sits across the pushed face for ``path`` (m from the face
    centre, along the box's lateral axis, + to the left of the heading).

    ``size_m``: the box's extents along the heading, across it and up (m). Each arc of the
    path needs the push line :func:`push_line_offset_m` off the face centre (to the right
    on a left turn); the palm sits at the mean of those offsets weighted by the arcs' turn
    angles, so its pad's reach (+- ``pad_half_width_m``) covers the dominant turns, and at
    most ``pad_half_width_m - margin_m`` off centre, so it still covers the centre line
    (straight pushing). A palm centred on the face reaches only +- ``pad_half_width_m``; past
    that the contact stays on the pad's rim and the box turns less than the palm (traced by
    ``benchmarks/push_trace.py``). The offset is fixed for the whole push: the pad sticks to
    the face, a palm that slid across it would drag the box sideways.
    """
    if not (math.isfinite(pad_half_width_m) and pad_half_width_m > 0):
        raise ConfigError("pad_half_width_m", pad_half_width_m, "a finite half-width > 0 m")
    if not (math.isfinite(margin_m) and 0 <= margin_m <= pad_half_width_m):
        raise ConfigError("margin_m", margin_m, f"in [0, {pad_half_width_m}] m")
    arcs = _arc_push_lines(path, size_m)
    turn = sum(seg for seg, _ in arcs)
    if turn <= 0.0:
        return 0.0
    # all arcs share the radius, so arc lengths weigh them as their turn angles do
    mean = sum(seg * need for seg, need in arcs)
    limit = pad_half_width_m - margin_m
    return float(np.clip(mean / turn, -limit, limit))


def pad_reaches(
    path: DubinsPath,
    size_m: tuple[float, float, float],
    palm_offset_m: float,
    pad_half_width_m: float = PAD_HALF_WIDTH_M,
) -> bool:
    """Whether a palm ``palm_offset_m`` across the face (m, see :func:`push_palm_offset_m`)
    reaches the push line every arc of ``path`` needs with its pad (+- ``pad_half_width_m``)
    on a box of extents ``size_m`` (along the heading, across it, up; m)."""
    return all(
        abs(need - palm_offset_m) <= pad_half_width_m
        for seg, need in _arc_push_lines(path, size_m)
        if seg > 0.0
    )


def face_extents(box: Box, face: int) -> tuple[float, float, float]:
    """The box's extents (m) along a push's heading, across it and up, resting on ``face``."""
    e = np.abs(face_rotation(face)) @ np.asarray(box.size_m)
    return float(e[0]), float(e[1]), float(e[2])


def plan_palm_offset_m(plan: PrimitivePlan) -> float:
    """The palm's offset across the pushed face in a :func:`push_plan` plan (m, + left of
    the heading), measured at its first sample: re-plans keep it, so the pad does not slide."""
    heading = plan.palms[0].rotations()[0][:, 2]  # the palm's z axis points along the heading
    lateral = np.array([-heading[1], heading[0], 0.0])
    d = plan.palms[0].positions_m[0] - plan.object.positions_m[0]
    return float(d @ lateral / max(float(np.linalg.norm(lateral)), 1e-12))


def _mod2pi(a: float) -> float:
    r = a % _TAU
    return 0.0 if r > _TAU - 1e-10 else r  # a turn of 2 pi - eps is a rounding artefact


@dataclass(frozen=True)
class DubinsPath:
    """A Dubins path: start pose (x, y, heading) (m, m, rad), word, segment lengths (m)."""

    start: tuple[float, float, float]
    word: str
    segments_m: tuple[float, float, float]
    radius_m: float

    @property
    def length_m(self) -> float:
        """Total path length (m)."""
        return float(sum(self.segments_m))

    def pose_at(self, s_m: float) -> tuple[float, float, float]:
        """Pose (x, y, heading) after arc length ``s_m`` (clipped to the path)."""
        x, y, th = self.start
        left = min(max(s_m, 0.0), self.length_m)
        for kind, seg in zip(self.word, self.segments_m, strict=True):
            d = min(left, seg)
            x, y, th = _advance(x, y, th, kind, d, self.radius_m)
            left -= d
            if left <= 0.0:
                break
        return x, y, th

    def sample(self, step_m: float = SAMPLE_STEP_M) -> np.ndarray:
        """(N, 3) poses every ``step_m`` along the path, both ends included."""
        n = max(1, math.ceil(self.length_m / step_m - 1e-9))
        return np.array([self.pose_at(s) for s in np.linspace(0.0, self.length_m, n + 1)])


def _advance(
    x: float, y: float, th: float, kind: str, d: float, r: float
) -> tuple[float, float, float]:
    if kind == "S":
        return x + d * math.cos(th), y + d * math.sin(th), th
    sign = 1.0 if kind == "L" else -1.0
    dth = sign * d / r
    x += sign * r * (math.sin(th + dth) - math.sin(th))
    y -= sign * r * (math.cos(th + dth) - math.cos(th))
    return x, y, th + dth


def _words(alpha: float, beta: float, d: float) -> dict[str, tuple[float, float, float]]:
    """Normalised (unit radius) segment lengths of each feasible Dubins word."""
    sa, sb, ca, cb = math.sin(alpha), math.sin(beta), math.cos(alpha), math.cos(beta)
    cab = math.cos(alpha - beta)
    out: dict[str, tuple[float, float, float]] = {}
    p2 = 2 + d * d - 2 * cab + 2 * d * (sa - sb)
    if p2 >= -1e-10:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out["LSL"] = (_mod2pi(-alpha + tmp), math.sqrt(max(p2, 0.0)), _mod2pi(beta - tmp))
    p2 = 2 + d * d - 2 * cab + 2 * d * (sb - sa)
    if p2 >= -1e-10:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out["RSR"] = (_mod2pi(alpha - tmp), math.sqrt(max(p2, 0.0)), _mod2pi(-beta + tmp))
    p2 = -2 + d * d + 2 * cab + 2 * d * (sa + sb)
    if p2 >= -1e-10:
        p = math.sqrt(max(p2, 0.0))
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out["LSR"] = (_mod2pi(-alpha + tmp), p, _mod2pi(-beta + tmp))
    p2 = -2 + d * d + 2 * cab - 2 * d * (sa + sb)
    if p2 >= -1e-10:
        p = math.sqrt(max(p2, 0.0))
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out["RSL"] = (_mod2pi(alpha - tmp), p, _mod2pi(beta - tmp))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sa - sb)) / 8
    if abs(tmp) <= 1:
        p = _mod2pi(_TAU - math.acos(tmp))
        t = _mod2pi(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2)
        out["RLR"] = (t, p, _mod2pi(alpha - beta - t + p))
    tmp = (6 - d * d + 2 * cab + 2 * d * (sb - sa)) / 8
    if abs(tmp) <= 1:
        p = _mod2pi(_TAU - math.acos(tmp))
        t = _mod2pi(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2)
        out["LRL"] = (t, p, _mod2pi(-alpha + beta - t + p))
    return out


def dubins_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    radius_m: float = TURNING_RADIUS_M,
) -> DubinsPath:
    """Shortest Dubins path from ``start`` to ``goal`` (x, y, heading) in (m, m, rad)."""
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ConfigError("radius_m", radius_m, "a finite radius > 0 m")
    x0, y0, th0 = (float(v) for v in start)
    x1, y1, th1 = (float(v) for v in goal)
    dx, dy = x1 - x0, y1 - y0
    d = math.hypot(dx, dy) / radius_m
    phi = math.atan2(dy, dx) if d > 0 else 0.0
    alpha, beta = _mod2pi(th0 - phi), _mod2pi(th1 - phi)
    best: DubinsPath | None = None
    for word, segs in _words(alpha, beta, d).items():
        cand = DubinsPath((x0, y0, th0), word, tuple(s * radius_m for s in segs), radius_m)
        ex, ey, eth = cand.pose_at(cand.length_m)
        err = math.hypot(ex - x1, ey - y1) + radius_m * abs(
            math.atan2(math.sin(eth - th1), math.cos(eth - th1))
        )
        if err < 1e-6 * max(1.0, radius_m) and (best is None or cand.length_m < best.length_m):
            best = cand
    if best is None:  # pragma: no cover - every pair of poses has a Dubins path
        raise InfeasibleError("no Dubins path found", problem=(start, goal), status="no word")
    return best


def push_path(
    start: tuple[float, float, float],
    goal: tuple[float, float, float],
    radius_m: float = TURNING_RADIUS_M,
    max_radius_m: float = GENTLEST_RADIUS_M,
) -> DubinsPath:
    """The Dubins path of a push from ``start`` to ``goal`` (x, y, heading; m, m, rad).

    The gentlest of :data:`RADIUS_STEPS` turning radii from ``max_radius_m`` down to
    ``radius_m`` (m) whose path does not loop back (no longer than :data:`LOOP_FACTOR` x the
    straight distance + :data:`LOOP_EXTRA_M`); the shortest path of radius ``radius_m`` when
    none qualifies, or when ``max_radius_m <= radius_m``.
    """
    if not (math.isfinite(max_radius_m) and max_radius_m > 0):
        raise ConfigError("max_radius_m", max_radius_m, "a finite radius > 0 m")
    if max_radius_m > radius_m:
        dist = math.hypot(goal[0] - start[0], goal[1] - start[1])
        for r in np.geomspace(max_radius_m, radius_m, RADIUS_STEPS)[:-1]:
            path = dubins_path(start, goal, float(r))
            if path.length_m <= LOOP_FACTOR * dist + LOOP_EXTRA_M:
                return path
    return dubins_path(start, goal, radius_m)


def push_plan(
    box: Box,
    start: PlanarPose,
    goal: PlanarPose,
    radius_m: float = TURNING_RADIUS_M,
    step_m: float = SAMPLE_STEP_M,
    max_radius_m: float = GENTLEST_RADIUS_M,
    palm_offset_m: float | None = None,
) -> PrimitivePlan:
    """Push the box from ``start`` to ``goal`` (same placement) along the Dubins path of
    :func:`push_path` (turning radius between ``radius_m`` and ``max_radius_m``, m), the
    palm ``palm_offset_m`` across the face from its centre (m, + left of the heading; None:
    :func:`push_palm_offset_m` of the path)."""
    if start.face != goal.face:
        raise ConfigError(
            "goal.face", goal.face, f"the start face {start.face} (push keeps the placement)"
        )
    path = push_path(
        (start.x_m, start.y_m, start.yaw_rad),
        (goal.x_m, goal.y_m, goal.yaw_rad),
        radius_m,
        max_radius_m,
    )
    return push_plan_along(box, start.face, path, step_m, palm_offset_m)


def push_plan_along(
    box: Box,
    face: int,
    path: DubinsPath,
    step_m: float = SAMPLE_STEP_M,
    palm_offset_m: float | None = None,
) -> PrimitivePlan:
    """The push plan of :func:`push_plan` along a given Dubins ``path`` of the box resting on
    ``face``: samples every ``step_m`` (m), the palm ``palm_offset_m`` across the face."""
    if not (math.isfinite(step_m) and step_m > 0):
        raise ConfigError("step_m", step_m, "a finite step > 0 m")
    samples = path.sample(step_m)
    # The heading is R_z(yaw) e_x; in the body it is R_face^T e_x for every yaw.
    extents = face_extents(box, face)
    half = 0.5 * extents[0]
    if palm_offset_m is None:
        palm_offset_m = push_palm_offset_m(path, extents)
    elif not math.isfinite(palm_offset_m) or abs(palm_offset_m) >= 0.5 * extents[1]:
        raise ConfigError("palm_offset_m", palm_offset_m, "a point on the face (m from centre)")
    obj_p, obj_r, palm_p, palm_r = [], [], [], []
    for x, y, th in samples:
        pose = PlanarPose(x, y, th, face)
        centre = pose.position(box)
        heading = np.array([math.cos(th), math.sin(th), 0.0])
        obj_p.append(centre)
        obj_r.append(pose.rotation())
        lateral = np.array([-math.sin(th), math.cos(th), 0.0])  # the face's +y direction
        palm_p.append(centre - half * heading + palm_offset_m * lateral)
        palm_r.append(frame_from_z(heading, np.array([0.0, 0.0, 1.0])))
    obj = PoseTrajectory.from_matrices(np.array(obj_p), np.array(obj_r))
    palm = PoseTrajectory.from_matrices(np.array(palm_p), np.array(palm_r))
    return PrimitivePlan("push", obj, (palm,), np.zeros(len(obj), dtype=np.int64))
