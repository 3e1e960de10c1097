"""Stable placements of a box on the table and planar poses on them.

A box of full extents ``size_m = (a, b, c)`` along its body axes x, y, z has 6 stable
placements, one per face touching the table, named by the body face that points down:
``"-z"`` (resting on its bottom), ``"+z"``, ``"-x"``, ``"+x"``, ``"-y"``, ``"+y"``.
A :class:`PlanarPose` ``(x, y, yaw, face)`` puts the box on ``face`` with its centre above
``(x, y)`` and orientation ``R = R_z(yaw) @ R_face`` where ``R_face`` is the canonical
rotation that turns ``face`` down (below).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.errors import ConfigError, InputError

#: Face names, index = face id used by the CLI.
FACES: tuple[str, ...] = ("-z", "+z", "-x", "+x", "-y", "+y")


def face_index(face: str | int) -> int:
    """Face id (0..5) from a name in :data:`FACES` or an id."""
    if isinstance(face, str):
        key = face.strip()
        if key in FACES:
            return FACES.index(key)
        if key.lstrip("+-").isdigit():
            face = int(key)
        else:
            raise ConfigError("face", face, f"one of {FACES} or 0..5")
    if isinstance(face, bool) or not isinstance(face, int | np.integer) or not 0 <= face < 6:
        raise ConfigError("face", face, f"one of {FACES} or 0..5")
    return int(face)


def face_axis(face: str | int) -> tuple[int, int]:
    """(body axis 0/1/2, sign +1/-1) of a face."""
    name = FACES[face_index(face)]
    return "xyz".index(name[1]), (1 if name[0] == "+" else -1)


def rot_z(yaw_rad: float) -> np.ndarray:
    """Rotation about the world z axis by ``yaw_rad`` (rad)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


_FACE_ROT = {
    "-z": np.eye(3),
    "+z": _rx(math.pi),
    "-x": _ry(-math.pi / 2),
    "+x": _ry(math.pi / 2),
    "-y": _rx(math.pi / 2),
    "+y": _rx(-math.pi / 2),
}


def face_rotation(face: str | int) -> np.ndarray:
    """Canonical rotation ``R_face`` that points body face ``face`` along world -z."""
    return _FACE_ROT[FACES[face_index(face)]].copy()


def down_face(rot: np.ndarray) -> int:
    """Id of the body face whose outward normal points most nearly along world -z."""
    down_body = np.asarray(rot, dtype=float).T @ np.array([0.0, 0.0, -1.0])
    axis = int(np.argmax(np.abs(down_body)))
    return face_index(("+" if down_body[axis] > 0 else "-") + "xyz"[axis])


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi) (rad)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Box:
    """A uniform box.

    Attributes:
        size_m: full extents (a, b, c) along its body x, y, z axes (m).
        mass_kg: mass (kg).
    """

    size_m: tuple[float, float, float] = (0.09, 0.143, 0.052)
    mass_kg: float = 0.1

    def __post_init__(self) -> None:
        if len(self.size_m) != 3 or not all(
            math.isfinite(v) and 0.005 <= v <= 1.0 for v in self.size_m
        ):
            raise ConfigError("size_m", self.size_m, "three extents in [0.005, 1.0] m")
        if not (math.isfinite(self.mass_kg) and 0.0 < self.mass_kg <= 50.0):
            raise ConfigError("mass_kg", self.mass_kg, "(0, 50] kg")

    def extent(self, axis: int) -> float:
        """Full extent (m) along body axis ``axis``."""
        return float(self.size_m[axis])

    def height_on(self, face: str | int) -> float:
        """Height (m) of the box resting on ``face``."""
        return self.extent(face_axis(face)[0])

    def world_extents(self, rot: np.ndarray) -> np.ndarray:
        """Axis-aligned world extents (m) of the box with orientation ``rot``."""
        return np.abs(np.asarray(rot)) @ np.asarray(self.size_m, dtype=float)


@dataclass(frozen=True)
class PlanarPose:
    """A box pose on a stable placement: centre above (x, y) (m), yaw (rad), down face."""

    x_m: float
    y_m: float
    yaw_rad: float
    face: int = 0

    def __post_init__(self) -> None:
        for name in ("x_m", "y_m", "yaw_rad"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(name, getattr(self, name), "a finite value")
        object.__setattr__(self, "face", face_index(self.face))

    def rotation(self) -> np.ndarray:
        """World orientation ``R_z(yaw) @ R_face``."""
        return rot_z(self.yaw_rad) @ face_rotation(self.face)

    def position(self, box: Box) -> np.ndarray:
        """World position (m) of the box centre resting on the table (z = 0)."""
        return np.array([self.x_m, self.y_m, box.height_on(self.face) / 2])

    def matrix(self, box: Box) -> np.ndarray:
        """4 x 4 world pose of the box."""
        out = np.eye(4)
        out[:3, :3] = self.rotation()
        out[:3, 3] = self.position(box)
        return out

    @classmethod
    def from_rotation(cls, x_m: float, y_m: float, rot: np.ndarray) -> PlanarPose:
        """The planar pose of a box resting with orientation ``rot`` at (x, y)."""
        face = down_face(rot)
        m = np.asarray(rot) @ face_rotation(face).T
        if abs(m[2, 2] - 1.0) > 1e-6:
            raise InputError("orientation is not a stable placement (tilted box)")
        return cls(float(x_m), float(y_m), wrap_angle(math.atan2(m[1, 0], m[0, 0])), face)

    def as_json(self) -> dict[str, float | str]:
        """JSON-ready dict with display units in the keys."""
        return {
            "x_m": round(self.x_m, 6),
            "y_m": round(self.y_m, 6),
            "yaw_deg": round(math.degrees(self.yaw_rad), 4),
            "face": FACES[self.face],
        }


def adjacent_faces(face: str | int) -> list[int]:
    """The 4 faces a pivot about a bottom edge can put down from ``face``."""
    axis, _ = face_axis(face)
    return [i for i in range(6) if face_axis(i)[0] != axis]
