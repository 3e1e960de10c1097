"""Quasi-static pusher-slider model: limit surface, motion cones, contact modes, dynamics.

State ``x = [x, y, theta, p_y]``: slider pose in the world and the pusher's coordinate
along the pushed face (which lies at ``p_x = -length/2`` in the slider frame).
Input (force form) ``u = [f_n_1..f_n_k, f_t_1..f_t_k, dp_y]``: normal and tangential
contact forces on the slider at each of the ``k`` pusher points (``k = 1`` point pusher,
``k = 2`` line pusher, points at ``p_y + offset_i``) in the slider frame, and the sliding
speed of the pusher along the face.

Mechanics (ellipsoidal limit surface, Hogan & Rodriguez):

- wrench on the slider ``w = sum_i J_i^T [f_n_i, f_t_i]`` with
  ``J_i = [[1, 0, -(p_y + d_i)], [0, 1, p_x]]``;
- body twist ``V_b = L w``, ``L = diag(2/f_max^2, 2/f_max^2, 2/m_max^2)``;
- ``d/dt [x, y] = R(theta) V_b[:2]``, ``d theta/dt = V_b[2]``, ``d p_y/dt = dp_y``.

Modes: sticking (``|f_t| <= mu_p f_n``, ``dp_y = 0``), sliding up (``f_t = mu_p f_n``,
``dp_y >= 0``) and sliding down (``f_t = -mu_p f_n``, ``dp_y <= 0``). For a point pusher a
pusher velocity ``(v_n, v_t)`` (slider frame) sticks iff
``gamma_b <= v_t / v_n <= gamma_t`` (the motion cone).

Two linearisations are provided: :meth:`PusherSliderModel.linearize` gives the world-frame
Jacobians of ``f(x, u)``; :meth:`PusherSliderModel.linearize_error` gives the Jacobians of
the error dynamics written in the nominal slider frame (:meth:`error_dynamics`), which the
MPCs use because on constant-curvature segments they are time-invariant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.control.pusher_slider.params import DOWN, STICK, UP, PusherParams, SliderParams
from tacdex.errors import ConfigError, InputError

#: Mode value for a pusher that moves away from the face (not one of the MPC's modes).
SEPARATED = 3

_S = np.array([[0.0, -1.0], [1.0, 0.0]])


def rot(theta: float) -> np.ndarray:
    """2-D rotation matrix ``R(theta)``."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[-pi, pi)``."""
    w = (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi
    return float(w) if np.ndim(a) == 0 else w


@dataclass(frozen=True)
class HybridStep:
    """Result of resolving a pusher velocity through the motion cone.

    Attributes:
        mode: ``STICK``, ``UP``, ``DOWN`` or ``SEPARATED``.
        u: force-form input ``[f_n, f_t, dp_y]`` that the velocity corresponds to.
        twist_body: slider body twist ``[v_x, v_y, omega]``.
    """

    mode: int
    u: np.ndarray
    twist_body: np.ndarray


class PusherSliderModel:
    """The quasi-static pusher-slider with an ellipsoidal limit surface."""

    def __init__(self, slider: SliderParams | None = None, pusher: PusherParams | None = None):
        self.slider = slider or SliderParams()
        self.pusher = pusher or PusherParams()
        if self.pusher.kind == "line" and self.pusher.line_spacing_m >= self.slider.width_m:
            raise ConfigError(
                "line_spacing_m",
                self.pusher.line_spacing_m,
                f"< slider width {self.slider.width_m}",
            )
        self.px = -0.5 * self.slider.length_m
        self.mu = self.pusher.mu_pusher
        self.offsets = np.asarray(self.pusher.offsets, dtype=float)
        self.k = self.pusher.n_points
        self.nx = 4
        self.nu = 2 * self.k + 1
        self.L = self.slider.limit_surface
        self.l1 = float(self.L[0, 0])
        self.l3 = float(self.L[2, 2])
        self.c = self.slider.c
        self.py_limit = 0.5 * self.slider.width_m - float(np.max(np.abs(self.offsets)))

    # ------------------------------------------------------------------ basics
    def _check(self, x: np.ndarray, u: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        if x.shape != (4,) or not np.all(np.isfinite(x)):
            raise InputError(f"state must be 4 finite numbers [x, y, theta, p_y], got {x!r}")
        if u is None:
            return x, np.zeros(self.nu)
        u = np.asarray(u, dtype=float)
        if u.shape != (self.nu,) or not np.all(np.isfinite(u)):
            raise InputError(f"input must be {self.nu} finite numbers, got {u!r}")
        return x, u

    def split(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Split an input into ``(f_n[k], f_t[k], dp_y)``."""
        return u[: self.k], u[self.k : 2 * self.k], float(u[2 * self.k])

    def contact_jacobian(self, p_y: float, offset: float = 0.0) -> np.ndarray:
        """``J = [[1, 0, -(p_y + offset)], [0, 1, p_x]]`` of one contact point (2 x 3)."""
        return np.array([[1.0, 0.0, -(p_y + offset)], [0.0, 1.0, self.px]])

    def wrench(self, p_y: float, u: np.ndarray) -> np.ndarray:
        """Body wrench ``[f_x, f_y, m]`` the pusher applies to the slider."""
        fn, ft, _ = self.split(np.asarray(u, dtype=float))
        return np.array(
            [fn.sum(), ft.sum(), float(np.sum(-(p_y + self.offsets) * fn + self.px * ft))]
        )

    def body_twist(self, p_y: float, u: np.ndarray) -> np.ndarray:
        """Slider body twist ``V_b = L w`` (``[v_x, v_y, omega]`` in the slider frame)."""
        return self.L @ self.wrench(p_y, u)

    def dynamics(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``dx/dt = f(x, u)`` in the force form (any mode; no mode check)."""
        x, u = self._check(x, u)
        vb = self.body_twist(x[3], u)
        c, s = math.cos(x[2]), math.sin(x[2])
        return np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2], u[-1]])

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, substeps: int = 10) -> np.ndarray:
        """Integrate the force-form dynamics over ``dt`` with RK4 (input held constant)."""
        x = np.asarray(x, dtype=float).copy()
        h = dt / substeps
        for _ in range(substeps):
            k1 = self.dynamics(x, u)
            k2 = self.dynamics(x + 0.5 * h * k1, u)
            k3 = self.dynamics(x + 0.5 * h * k2, u)
            k4 = self.dynamics(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    # ------------------------------------------------------------ linearisation
    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-frame Jacobians ``(A, B) = (df/dx, df/du)`` of :meth:`dynamics`."""
        x, u = self._check(x, u)
        fn, _ft, _ = self.split(u)
        vb = self.body_twist(x[3], u)
        R = rot(x[2])
        A = np.zeros((4, 4))
        A[0:2, 2] = _S @ R @ vb[:2]
        A[2, 3] = -self.l3 * fn.sum()
        B = np.zeros((4, self.nu))
        k = self.k
        for i in range(k):
            B[0:2, i] = R @ np.array([self.l1, 0.0])
            B[0:2, k + i] = R @ np.array([0.0, self.l1])
            B[2, i] = -self.l3 * (x[3] + self.offsets[i])
            B[2, k + i] = self.l3 * self.px
        B[3, 2 * k] = 1.0
        return A, B

    def error_state(self, x: np.ndarray, x_nom: np.ndarray) -> np.ndarray:
        """Error in the nominal slider frame ``[R(th*)^T (p - p*), wrap(th - th*), p_y - p_y*]``."""
        x = np.asarray(x, dtype=float)
        x_nom = np.asarray(x_nom, dtype=float)
        d = x[:2] - x_nom[:2]
        c, s = math.cos(x_nom[2]), math.sin(x_nom[2])
        return np.array(
            [
                c * d[0] + s * d[1],
                -s * d[0] + c * d[1],
                wrap_angle(x[2] - x_nom[2]),
                x[3] - x_nom[3],
            ]
        )

    def state_from_error(self, e: np.ndarray, x_nom: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`error_state`."""
        e = np.asarray(e, dtype=float)
        p = np.asarray(x_nom[:2], dtype=float) + rot(float(x_nom[2])) @ e[:2]
        return np.array([p[0], p[1], x_nom[2] + e[2], x_nom[3] + e[3]])

    def error_dynamics(
        self,
        e: np.ndarray,
        du: np.ndarray,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        v_ref_body: np.ndarray | None = None,
        omega_ref: float | None = None,
        dpy_ref: float | None = None,
    ) -> np.ndarray:
        """Exact time derivative of :meth:`error_state` (nominal frame).

        ``v_ref_body``/``omega_ref``/``dpy_ref`` are the reference's own body velocity,
        turn rate and pusher sliding speed; by default those of ``f(x_nom, u_nom)`` (a
        dynamically consistent nominal), in which case the error dynamics vanish at zero.
        """
        x_nom = np.asarray(x_nom, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float)
        vb_nom = self.body_twist(x_nom[3], u_nom)
        if v_ref_body is None:
            v_ref_body = vb_nom[:2]
        if omega_ref is None:
            omega_ref = float(vb_nom[2])
        if dpy_ref is None:
            dpy_ref = float(u_nom[-1])
        e = np.asarray(e, dtype=float)
        u = u_nom + np.asarray(du, dtype=float)
        vb = self.body_twist(x_nom[3] + e[3], u)
        ep = e[:2]
        dep = -omega_ref * (_S @ ep) + rot(e[2]) @ vb[:2] - np.asarray(v_ref_body, dtype=float)
        return np.array([dep[0], dep[1], vb[2] - omega_ref, u[-1] - dpy_ref])

    def linearize_error(
        self, x_nom: np.ndarray, u_nom: np.ndarray, omega_ref: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of :meth:`error_dynamics` at ``e = 0, du = 0`` (continuous time)."""
        A, B = self.linearize_error_batch(
            np.asarray(x_nom, dtype=float)[None],
            np.asarray(u_nom, dtype=float)[None],
            None if omega_ref is None else np.array([omega_ref], dtype=float),
        )
        return A[0], B[0]

    def linearize_error_batch(
        self, x_nom: np.ndarray, u_nom: np.ndarray, omega_ref: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`linearize_error` for ``n`` nominal points: ``(n,4,4), (n,4,nu)``."""
        k = self.k
        fn = u_nom[:, :k]
        ft = u_nom[:, k : 2 * k]
        py = x_nom[:, 3]
        n = x_nom.shape[0]
        vbx = self.l1 * fn.sum(axis=1)
        vby = self.l1 * ft.sum(axis=1)
        if omega_ref is None:
            m = np.sum(-(py[:, None] + self.offsets[None, :]) * fn + self.px * ft, axis=1)
            omega_ref = self.l3 * m
        A = np.zeros((n, 4, 4))
        A[:, 0, 1] = omega_ref
        A[:, 1, 0] = -omega_ref
        A[:, 0, 2] = -vby
        A[:, 1, 2] = vbx
        A[:, 2, 3] = -self.l3 * fn.sum(axis=1)
        B = np.zeros((n, 4, self.nu))
        B[:, 0, :k] = self.l1
        B[:, 1, k : 2 * k] = self.l1
        B[:, 2, :k] = -self.l3 * (py[:, None] + self.offsets[None, :])
        B[:, 2, k : 2 * k] = self.l3 * self.px
        B[:, 3, 2 * k] = 1.0
        return A, B

    def error_dynamics_batch(
        self,
        e: np.ndarray,
        du: np.ndarray,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        v_ref_body: np.ndarray,
        omega_ref: np.ndarray,
        dpy_ref: np.ndarray,
    ) -> np.ndarray:
        """Vectorised :meth:`error_dynamics` for ``n`` points (all arguments stacked)."""
        k = self.k
        u = u_nom + du
        fn = u[:, :k]
        ft = u[:, k : 2 * k]
        py = x_nom[:, 3] + e[:, 3]
        vbx = self.l1 * fn.sum(axis=1)
        vby = self.l1 * ft.sum(axis=1)
        om = self.l3 * np.sum(-(py[:, None] + self.offsets[None]) * fn + self.px * ft, axis=1)
        c, s = np.cos(e[:, 2]), np.sin(e[:, 2])
        out = np.empty((e.shape[0], 4))
        out[:, 0] = omega_ref * e[:, 1] + c * vbx - s * vby - v_ref_body[:, 0]
        out[:, 1] = -omega_ref * e[:, 0] + s * vbx + c * vby - v_ref_body[:, 1]
        out[:, 2] = om - omega_ref
        out[:, 3] = u[:, 2 * k] - dpy_ref
        return out

    def linearize_error_at_batch(
        self,
        e: np.ndarray,
        du: np.ndarray,
        x_nom: np.ndarray,
        u_nom: np.ndarray,
        omega_ref: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of the error dynamics at arbitrary points ``(e, du)`` (not only 0).

        Used to linearise about the previous plan (shifted) rather than the nominal:
        the rotation ``R(e_theta)`` and the force-offset products are then evaluated where
        the plan actually goes. Shapes ``(n, 4, 4)`` and ``(n, 4, nu)``.
        """
        k = self.k
        u = u_nom + du
        fn = u[:, :k]
        ft = u[:, k : 2 * k]
        py = x_nom[:, 3] + e[:, 3]
        vbx = self.l1 * fn.sum(axis=1)
        vby = self.l1 * ft.sum(axis=1)
        c, s = np.cos(e[:, 2]), np.sin(e[:, 2])
        n = e.shape[0]
        A = np.zeros((n, 4, 4))
        A[:, 0, 1] = omega_ref
        A[:, 1, 0] = -omega_ref
        A[:, 0, 2] = -s * vbx - c * vby
        A[:, 1, 2] = c * vbx - s * vby
        A[:, 2, 3] = -self.l3 * fn.sum(axis=1)
        B = np.zeros((n, 4, self.nu))
        B[:, 0, :k] = (self.l1 * c)[:, None]
        B[:, 1, :k] = (self.l1 * s)[:, None]
        B[:, 0, k : 2 * k] = (-self.l1 * s)[:, None]
        B[:, 1, k : 2 * k] = (self.l1 * c)[:, None]
        B[:, 2, :k] = -self.l3 * (py[:, None] + self.offsets[None, :])
        B[:, 2, k : 2 * k] = self.l3 * self.px
        B[:, 3, 2 * k] = 1.0
        return A, B

    # ------------------------------------------------------------- motion cones
    def motion_cone(self, p_y: float) -> tuple[float, float]:
        """Closed-form motion-cone edges ``(gamma_t, gamma_b)`` of a point pusher at ``p_y``.

        With ``x_c = p_x = -length/2`` the contact's x coordinate (Hogan & Rodriguez):
        ``gamma_t = (mu c^2 - x_c p_y + mu x_c^2) / (c^2 + p_y^2 - mu x_c p_y)`` and
        ``gamma_b = (-mu c^2 - x_c p_y - mu x_c^2) / (c^2 + p_y^2 + mu x_c p_y)``.
        (DESIGN.md §5 writes them with ``r_x = +a/2`` in place of ``x_c``, which is the same
        formula for a contact on the ``+x`` face or with ``p_y`` mirrored.)
        """
        mu, c2, xc, py = self.mu, self.c**2, self.px, float(p_y)
        gt = (mu * c2 - xc * py + mu * xc**2) / (c2 + py**2 - mu * xc * py)
        gb = (-mu * c2 - xc * py - mu * xc**2) / (c2 + py**2 + mu * xc * py)
        return gt, gb

    def contact_compliance(self, p_y: float) -> np.ndarray:
        """``K = J L J^T`` (2 x 2): contact-point velocity per unit contact force (point pusher)."""
        J = self.contact_jacobian(p_y)
        return J @ self.L @ J.T

    def motion_cone_edges(self, p_y: float) -> tuple[np.ndarray, np.ndarray]:
        """Pusher velocities ``K [1, mu]`` and ``K [1, -mu]`` spanning the motion cone."""
        K = self.contact_compliance(p_y)
        return K @ np.array([1.0, self.mu]), K @ np.array([1.0, -self.mu])

    def pusher_velocity_body(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Pusher velocity ``(v_n, v_t)`` in the slider frame that realises input ``u``.

        Velocity of the slider's material point under the (first) contact plus the sliding
        speed along the face: ``J V_b + [0, dp_y]``.
        """
        x, u = self._check(x, u)
        vb = self.body_twist(x[3], u)
        J = self.contact_jacobian(x[3], float(self.offsets[0]) if self.k == 1 else 0.0)
        return J @ vb + np.array([0.0, u[-1]])

    def pusher_velocity_world(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """:meth:`pusher_velocity_body` rotated into the world frame."""
        return rot(float(x[2])) @ self.pusher_velocity_body(x, u)

    def mode_of_velocity(self, p_y: float, v_body: np.ndarray, tol: float = 1e-9) -> int:
        """Contact mode a point-pusher velocity ``(v_n, v_t)`` produces (motion-cone test)."""
        vn, vt = float(v_body[0]), float(v_body[1])
        if vn <= tol:
            return SEPARATED
        gt, gb = self.motion_cone(p_y)
        r = vt / vn
        if r > gt + tol:
            return UP
        if r < gb - tol:
            return DOWN
        return STICK

    def resolve_velocity(self, p_y: float, v_body: np.ndarray) -> HybridStep:
        """Quasi-static response of the slider to a point-pusher velocity (slider frame).

        Sticking: ``f = K^-1 v``. Sliding: ``f`` on the friction-cone edge with the normal
        velocity matched, the rest of ``v_t`` is sliding ``dp_y``. Separation: no force.
        """
        if self.k != 1:
            raise ConfigError("pusher.kind", self.pusher.kind, "'point' for velocity resolution")
        v = np.asarray(v_body, dtype=float)
        mode = self.mode_of_velocity(p_y, v)
        if mode == SEPARATED:
            return HybridStep(SEPARATED, np.array([0.0, 0.0, v[1]]), np.zeros(3))
        K = self.contact_compliance(p_y)
        if mode == STICK:
            f = np.linalg.solve(K, v)
            dpy = 0.0
        else:
            edge = np.array([1.0, self.mu if mode == UP else -self.mu])
            ke = K @ edge
            f = edge * (v[0] / ke[0])
            dpy = float(v[1] - (K @ f)[1])
        u = np.array([f[0], f[1], dpy])
        return HybridStep(mode, u, self.body_twist(p_y, u))

    def input_mode(self, u: np.ndarray, tol: float = 1e-6) -> int:
        """Mode an input satisfies: sliding if ``|dp_y| > tol`` (its sign), else sticking."""
        dpy = float(np.asarray(u)[-1])
        if dpy > tol:
            return UP
        if dpy < -tol:
            return DOWN
        return STICK
