"""Quasi-static planar mechanics of a box held by palms and touching the table.

The model lives in the vertical plane of the manipulation: ``x`` horizontal, ``z`` up,
gravity along ``-z``. Torques are about the axis out of the plane, positive from +x towards
+z (counter-clockwise when x points right and z up), taken about the box's centre of mass.

Every contact ``i`` has a contact frame given by one angle ``angle_rad``: the tangent is
``t = (cos a, sin a)`` and the normal, pointing *into the object*, is ``n = (-sin a, cos a)``.
The force the environment (palm or table) applies on the box is ``f_i = t_i t + n_i n``,
stored as the local pair ``(t_i, n_i)`` in newtons. The quasi-static wrench balance is

    G(a) f + w_g = 0,   G = [G_1 ... G_k],  G_i = [[t, n], [r x t, r x n]]  (3 x 2),

with ``r`` the contact point relative to the centre of mass and ``w_g = (0, -m g, 0)``.
Coulomb friction: ``n_i >= 0`` and ``|t_i| <= mu_i n_i`` (sticking contacts) or
``t_i = -s mu_i n_i`` (contacts sliding with relative velocity along ``s t``).

Rotating palm ``j`` by ``da`` rotates the frames of all its contacts about their contact
points (the first-order effect of re-angling a palm about its contact line);
:func:`palm_angle_jacobian` gives the derivative of the net wrench with respect to it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from tacdex.errors import ConfigError, InputError

GRAVITY_M_S2: float = 9.81

#: Contact kinds: a palm (controlled) or the table (environment).
CONTACT_KINDS: tuple[str, ...] = ("palm", "table")
#: Contact modes: sticking, or sliding with the object moving along +t / -t relative to the
#: environment (kinetic friction then opposes that motion).
CONTACT_MODES: tuple[str, ...] = ("stick", "slide_pos", "slide_neg")


def rotation_2d(angle_rad: float) -> np.ndarray:
    """2 x 2 rotation matrix of ``angle_rad`` (rad) in the x-z plane."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def angle_from_normal(normal: Sequence[float]) -> float:
    """Contact-frame angle (rad) whose inward normal ``(-sin a, cos a)`` is ``normal``."""
    nx, nz = float(normal[0]), float(normal[1])
    if math.hypot(nx, nz) < 1e-12:
        raise InputError(f"normal {normal!r} has zero length")
    return math.atan2(-nx, nz)


def cross_2d(r: np.ndarray, f: np.ndarray) -> float:
    """Planar cross product ``r_x f_z - r_z f_x`` (torque of force ``f`` at arm ``r``)."""
    return float(r[0] * f[1] - r[1] * f[0])


@dataclass(frozen=True)
class Contact:
    """One point contact on the box.

    Attributes:
        name: label used in reports.
        point_m: contact point (x, z) in the plane (m).
        angle_rad: contact-frame angle (rad); tangent (cos, sin), inward normal (-sin, cos).
        mu: Coulomb friction coefficient (> 0).
        kind: ``"palm"`` or ``"table"``.
        palm: index of the palm owning the contact (>= 0 for palms, -1 for the table).
        mode: ``"stick"``, ``"slide_pos"`` or ``"slide_neg"``.
        normal_max_n: largest normal force this contact may carry (N).
    """

    name: str
    point_m: tuple[float, float]
    angle_rad: float
    mu: float
    kind: str = "palm"
    palm: int = -1
    mode: str = "stick"
    normal_max_n: float = math.inf

    def __post_init__(self) -> None:
        if len(self.point_m) != 2 or not all(math.isfinite(float(v)) for v in self.point_m):
            raise ConfigError("point_m", self.point_m, "two finite coordinates (m)")
        if not math.isfinite(self.angle_rad):
            raise ConfigError("angle_rad", self.angle_rad, "a finite angle (rad)")
        if not (math.isfinite(self.mu) and self.mu > 0.0):
            raise ConfigError("mu", self.mu, "a finite friction coefficient > 0")
        if self.kind not in CONTACT_KINDS:
            raise ConfigError("kind", self.kind, f"one of {CONTACT_KINDS}")
        if self.mode not in CONTACT_MODES:
            raise ConfigError("mode", self.mode, f"one of {CONTACT_MODES}")
        if (self.kind == "palm") != (self.palm >= 0) or self.palm < -1:
            raise ConfigError("palm", self.palm, "an index >= 0 for palm contacts, -1 otherwise")
        if not self.normal_max_n > 0.0:
            raise ConfigError("normal_max_n", self.normal_max_n, "> 0 N (inf allowed)")

    @property
    def tangent(self) -> np.ndarray:
        """Unit tangent of the contact frame."""
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])

    @property
    def normal(self) -> np.ndarray:
        """Unit inward normal of the contact frame."""
        return np.array([-math.sin(self.angle_rad), math.cos(self.angle_rad)])

    @property
    def slide_sign(self) -> int:
        """+1 / -1 for sliding along +t / -t, 0 when sticking."""
        return {"stick": 0, "slide_pos": 1, "slide_neg": -1}[self.mode]


@dataclass(frozen=True)
class PlanarSystem:
    """A box in the plane with its contacts.

    Attributes:
        contacts: the point contacts (palms numbered 0..n_palms-1 without gaps).
        mass_kg: box mass (kg).
        com_m: centre of mass (x, z) (m); torques are taken about it.
        gravity_m_s2: gravitational acceleration (m/s^2), acting along -z.
    """

    contacts: tuple[Contact, ...]
    mass_kg: float
    com_m: tuple[float, float] = (0.0, 0.0)
    gravity_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if len(self.contacts) == 0:
            raise ConfigError("contacts", self.contacts, "at least one contact")
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0.0):
            raise ConfigError("mass_kg", self.mass_kg, "a finite mass > 0 kg")
        if not (math.isfinite(self.gravity_m_s2) and self.gravity_m_s2 >= 0.0):
            raise ConfigError("gravity_m_s2", self.gravity_m_s2, "a finite value >= 0")
        palms = sorted({c.palm for c in self.contacts if c.palm >= 0})
        if palms != list(range(len(palms))):
            raise ConfigError("contacts", palms, "palm indices 0..n_palms-1 without gaps")

    @property
    def n_contacts(self) -> int:
        """Number of point contacts."""
        return len(self.contacts)

    @property
    def n_palms(self) -> int:
        """Number of distinct palms."""
        return 1 + max((c.palm for c in self.contacts), default=-1)

    def palm_contacts(self, palm: int) -> list[int]:
        """Indices of the contacts owned by ``palm``."""
        return [i for i, c in enumerate(self.contacts) if c.palm == palm]

    def with_palm_angles(self, delta_rad: Sequence[float]) -> PlanarSystem:
        """A copy with palm ``j``'s contact frames rotated by ``delta_rad[j]`` (rad)."""
        delta = np.asarray(delta_rad, dtype=float).reshape(-1)
        if delta.shape != (self.n_palms,):
            raise InputError(f"delta_rad must have {self.n_palms} entries, got {delta.shape}")
        contacts = tuple(
            replace(c, angle_rad=c.angle_rad + float(delta[c.palm])) if c.palm >= 0 else c
            for c in self.contacts
        )
        return replace(self, contacts=contacts)

    def with_offsets(self, offsets_m: Sequence[float]) -> PlanarSystem:
        """A copy with contact ``i`` moved by ``offsets_m[i]`` (m) along its tangent."""
        off = np.asarray(offsets_m, dtype=float).reshape(-1)
        if off.shape != (self.n_contacts,):
            raise InputError(f"offsets_m must have {self.n_contacts} entries, got {off.shape}")
        contacts = tuple(
            replace(c, point_m=tuple(float(v) for v in np.asarray(c.point_m) + o * c.tangent))
            for c, o in zip(self.contacts, off, strict=True)
        )
        return replace(self, contacts=contacts)


def _forces(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    arr = np.asarray(f, dtype=float).reshape(-1)
    if arr.shape != (2 * system.n_contacts,):
        raise InputError(f"forces must have {2 * system.n_contacts} entries (t, n per contact)")
    return arr


def contact_wrench_basis(contact: Contact, com_m: Sequence[float]) -> np.ndarray:
    """3 x 2 map from the local force ``(t, n)`` (N) to the wrench ``(f_x, f_z, tau)``."""
    r = np.asarray(contact.point_m, dtype=float) - np.asarray(com_m, dtype=float)
    t, n = contact.tangent, contact.normal
    return np.array([[t[0], n[0]], [t[1], n[1]], [cross_2d(r, t), cross_2d(r, n)]])


def wrench_matrix(system: PlanarSystem) -> np.ndarray:
    """Grasp matrix ``G`` (3 x 2k): the net contact wrench is ``G f``; also ``d(Gf)/df``."""
    return np.hstack([contact_wrench_basis(c, system.com_m) for c in system.contacts])


def gravity_wrench(system: PlanarSystem) -> np.ndarray:
    """Gravity wrench on the box about its centre of mass: ``(0, -m g, 0)`` (N, N, N m)."""
    return np.array([0.0, -system.mass_kg * system.gravity_m_s2, 0.0])


def net_wrench(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    """Residual of the wrench balance ``G f + w_g`` (zero at equilibrium)."""
    return wrench_matrix(system) @ _forces(system, f) + gravity_wrench(system)


def palm_angle_jacobian(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    """Analytic ``d(G(a) f)/d a_palm`` (3 x n_palms) at fixed local forces ``f``.

    The frame of a contact rotated by ``da`` has ``dt/da = n`` and ``dn/da = -t``.
    """
    f = _forces(system, f)
    jac = np.zeros((3, system.n_palms))
    for i, c in enumerate(system.contacts):
        if c.palm < 0:
            continue
        r = np.asarray(c.point_m) - np.asarray(system.com_m)
        d_force = f[2 * i] * c.normal - f[2 * i + 1] * c.tangent
        jac[:2, c.palm] += d_force
        jac[2, c.palm] += cross_2d(r, d_force)
    return jac


def contact_offset_jacobian(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    """Analytic ``d(G f)/d s`` (3 x k) for contact points moved by ``s_i`` along their tangents."""
    f = _forces(system, f)
    jac = np.zeros((3, system.n_contacts))
    for i, c in enumerate(system.contacts):
        force = f[2 * i] * c.tangent + f[2 * i + 1] * c.normal
        jac[2, i] = cross_2d(c.tangent, force)
    return jac


def friction_cone_rows(system: PlanarSystem) -> tuple[np.ndarray, np.ndarray]:
    """Linear friction constraints ``lo <= C f <= hi`` stacked for every contact.

    Sticking contact: rows ``t - mu n <= 0``, ``-t - mu n <= 0`` and ``0 <= n <= n_max``.
    Sliding contact: the equality ``t + s mu n = 0`` and ``0 <= n <= n_max``.
    Returns ``(C, bounds)`` with ``bounds`` of shape (rows, 2) holding ``(lo, hi)``.
    """
    rows: list[np.ndarray] = []
    bounds: list[tuple[float, float]] = []
    k = system.n_contacts
    for i, c in enumerate(system.contacts):

        def row(a_t: float, a_n: float, _i: int = i) -> np.ndarray:
            r = np.zeros(2 * k)
            r[2 * _i], r[2 * _i + 1] = a_t, a_n
            return r

        if c.slide_sign == 0:
            rows += [row(1.0, -c.mu), row(-1.0, -c.mu)]
            bounds += [(-math.inf, 0.0), (-math.inf, 0.0)]
        else:
            rows.append(row(1.0, c.slide_sign * c.mu))
            bounds.append((0.0, 0.0))
        rows.append(row(0.0, 1.0))
        bounds.append((0.0, c.normal_max_n))
    return np.vstack(rows), np.array(bounds, dtype=float)


def sticking_margins(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    """Sticking margin ``n_i - |t_i| / mu_i`` (N) of every contact (negative: outside cone)."""
    f = _forces(system, f).reshape(-1, 2)
    mu = np.array([c.mu for c in system.contacts])
    return f[:, 1] - np.abs(f[:, 0]) / mu


def palm_normal_forces(system: PlanarSystem, f: np.ndarray) -> np.ndarray:
    """Total normal force (N) each palm applies (sum over its contacts)."""
    f = _forces(system, f).reshape(-1, 2)
    out = np.zeros(system.n_palms)
    for i, c in enumerate(system.contacts):
        if c.palm >= 0:
            out[c.palm] += f[i, 1]
    return out


def is_feasible(system: PlanarSystem, f: np.ndarray, tol: float = 1e-6) -> bool:
    """True when ``f`` balances the box and satisfies every friction law within ``tol``."""
    f = _forces(system, f)
    if np.max(np.abs(net_wrench(system, f))) > tol:
        return False
    c_mat, bounds = friction_cone_rows(system)
    v = c_mat @ f
    return bool(np.all(v >= bounds[:, 0] - tol) and np.all(v <= bounds[:, 1] + tol))
