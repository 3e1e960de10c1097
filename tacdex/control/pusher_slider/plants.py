"""Plants a closed loop runs on: the quasi-static model itself, or a pybullet world.

Both take a pusher *velocity* command (world frame, held for one controller period), as a
velocity-controlled robot does, and report the measured state ``[x, y, theta, p_y]``.
The controllers' force-form input is turned into that velocity with the controller's
own model (:func:`command_velocity`), so a plant whose physics differ from the model
(pybullet, or a model plant with other parameters) shows real model mismatch.
"""

from __future__ import annotations

import math

import numpy as np

from tacdex.control.pusher_slider.model import SEPARATED, PusherSliderModel, rot
from tacdex.control.pusher_slider.params import PusherParams, SliderParams, rectangle_mean_distance
from tacdex.errors import ConfigError, SimulationError


def command_velocity(model: PusherSliderModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """World-frame pusher velocity realising force-form input ``u`` at state ``x``."""
    return model.pusher_velocity_world(x, u)


class ModelPlant:
    """The quasi-static hybrid model driven by a pusher velocity (motion-cone resolution).

    The pusher is a point with its own world position; while it touches the face and moves
    into it the slider responds quasi-statically (sticking or sliding, from the motion
    cone); when it moves away it separates and the slider stays put.

    Args:
        model: the plant's physics (may differ from the controller's model).
        substeps: integration substeps per command.
    """

    name = "model"

    def __init__(self, model: PusherSliderModel, substeps: int = 10):
        if model.k != 1:
            raise ConfigError("pusher.kind", model.pusher.kind, "'point' for the model plant")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ConfigError("substeps", substeps, "an integer >= 1")
        self.model = model
        self.substeps = substeps
        self.x = np.zeros(4)
        self.pusher_w = np.zeros(2)
        self.last_mode = SEPARATED

    def _contact_point_w(self, x: np.ndarray) -> np.ndarray:
        return x[:2] + rot(float(x[2])) @ np.array([self.model.px, x[3]])

    def reset(self, x0: np.ndarray) -> None:
        """Place the slider at ``x0`` with the pusher touching the face at ``p_y = x0[3]``."""
        self.x = np.asarray(x0, dtype=float).copy()
        self.pusher_w = self._contact_point_w(self.x)

    def state(self) -> np.ndarray:
        """Measured ``[x, y, theta, p_y]`` (p_y of the pusher projected on the face)."""
        return self.x.copy()

    def pusher_position(self) -> np.ndarray:
        """Pusher position in the world (m)."""
        return self.pusher_w.copy()

    def _rate(self, x: np.ndarray, v_w: np.ndarray) -> tuple[np.ndarray, int]:
        m = self.model
        R = rot(float(x[2]))
        v_b = R.T @ v_w
        step = m.resolve_velocity(float(x[3]), v_b)
        vb = step.twist_body
        xdot = np.array([*(R @ vb[:2]), vb[2], step.u[2]])
        return xdot, step.mode

    def apply(self, v_pusher_w: np.ndarray, dt: float) -> None:
        """Move the pusher at ``v_pusher_w`` (world, m/s) for ``dt`` seconds."""
        m = self.model
        v_w = np.asarray(v_pusher_w, dtype=float)
        h = dt / self.substeps
        for _ in range(self.substeps):
            rel = rot(float(self.x[2])).T @ (self.pusher_w - self.x[:2])
            gap = m.px - rel[0]
            if gap > 1e-9:  # separated: the pusher moves freely, the slider stays
                self.pusher_w = self.pusher_w + h * v_w
                rel = rot(float(self.x[2])).T @ (self.pusher_w - self.x[:2])
                if rel[0] >= m.px and abs(rel[1]) <= 0.5 * m.slider.width_m:
                    self.x[3] = rel[1]
                    self.pusher_w = self._contact_point_w(self.x)
                self.last_mode = SEPARATED
                continue
            k1, mode = self._rate(self.x, v_w)
            xm = self.x + 0.5 * h * k1
            k2, _ = self._rate(xm, v_w)
            self.last_mode = mode
            if mode == SEPARATED:
                self.pusher_w = self.pusher_w + h * v_w
                continue
            self.x = self.x + h * k2
            self.pusher_w = self._contact_point_w(self.x)
        if abs(self.x[3]) > 0.5 * m.slider.width_m:
            # the pusher slid off the face: it loses contact for good
            self.x[3] = math.copysign(0.5 * m.slider.width_m, self.x[3])

    def close(self) -> None:
        """Nothing to release."""


class PybulletPlant:
    """A pybullet world: a velocity-controlled point pusher and a box on a table.

    - The box stands on a grid of small feet (``support_grid`` x ``support_grid`` spheres
      under its bottom face) with compliant contacts (``contact_stiffness``), so the load
      spreads over all feet (a rigid support leaves bullet's normal forces indeterminate and
      lumped on a few points) and shifts with the pusher's tipping moment. The grid is
      scaled so its mean distance from the centre equals that of a uniform pressure, i.e.
      the same maximum friction moment as the model's limit surface; its limit surface is
      that of a few points, not the model's ellipsoid, so mismatch stays.
    - The pusher is a vertical cylinder held by a fixed constraint whose target moves at
      the commanded velocity (velocity control with a force limit).
    - Friction: pybullet multiplies the two bodies' coefficients, so the box gets 1.0,
      the table ``mu_ground`` and the pusher ``mu_pusher``.

    Always uses its own ``p.DIRECT`` client; call :meth:`close` (or use it as a context
    manager) to disconnect.
    """

    name = "pybullet"

    def __init__(
        self,
        slider: SliderParams | None = None,
        pusher: PusherParams | None = None,
        *,
        sim_dt: float = 1.0 / 1000.0,
        support_grid: int = 3,
        pusher_max_force: float = 200.0,
        contact_stiffness: float = 3.0e4,
        contact_damping: float = 300.0,
        pusher_height_frac: float = 0.3,
    ):
        import pybullet as p

        self.p = p
        self.slider = slider or SliderParams()
        self.pusher = pusher or PusherParams()
        if self.pusher.kind != "point":
            raise ConfigError("pusher.kind", self.pusher.kind, "'point' for the pybullet plant")
        if not (isinstance(support_grid, int) and 2 <= support_grid <= 3):
            raise ConfigError(
                "support_grid", support_grid, "2 or 3 (bullet drops contacts of larger grids)"
            )
        if not (0 < sim_dt <= 0.01):
            raise ConfigError("sim_dt", sim_dt, "a physics step in (0, 0.01] s")
        self.sim_dt = sim_dt
        self.support_grid = support_grid
        self.max_force = pusher_max_force
        self.contact_stiffness = float(contact_stiffness)
        self.contact_damping = float(contact_damping)
        self.pusher_height_frac = float(pusher_height_frac)
        self.cid = p.connect(p.DIRECT)
        if self.cid < 0:
            raise SimulationError("pybullet could not connect (DIRECT)")
        self._closed = False
        try:
            self._build()
        except Exception:
            self.close()
            raise

    # ------------------------------------------------------------------- world
    def _build(self) -> None:
        p, cid, sl = self.p, self.cid, self.slider
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.sim_dt,
            numSolverIterations=50,
            enableConeFriction=1,
            physicsClientId=cid,
        )
        plane_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=cid)
        self.table = p.createMultiBody(0, plane_col, physicsClientId=cid)
        p.changeDynamics(
            self.table, -1, lateralFriction=sl.mu_ground, restitution=0.0, physicsClientId=cid
        )
        # slider: a box body raised on a grid of small spherical feet
        self.foot_r = 0.003
        drop = 0.004  # feet centres below the box bottom: the box itself never touches
        half = [0.5 * sl.length_m, 0.5 * sl.width_m, 0.5 * sl.height_m]
        n = self.support_grid
        inset = 0.5 / n
        gx = np.linspace(-0.5 + inset, 0.5 - inset, n) * sl.length_m
        gy = np.linspace(-0.5 + inset, 0.5 - inset, n) * sl.width_m
        feet = np.array([(fx, fy) for fx in gx for fy in gy])
        # scale the grid so the feet's mean distance from the centre equals the uniform
        # pressure's (same m_max as the model's limit surface), staying under the box
        scale = rectangle_mean_distance(sl.length_m, sl.width_m) / float(
            np.mean(np.hypot(feet[:, 0], feet[:, 1]))
        )
        scale = min(
            scale,
            0.5 * sl.length_m / np.max(np.abs(gx)) - 1e-3,
            0.5 * sl.width_m / np.max(np.abs(gy)) - 1e-3,
        )
        self.feet = feet * scale
        shapes = [p.GEOM_BOX]
        half_ext = [half]
        radii = [0.0]
        pos = [[0.0, 0.0, 0.0]]
        for fx, fy in self.feet:
            shapes.append(p.GEOM_SPHERE)
            half_ext.append([0.0, 0.0, 0.0])
            radii.append(self.foot_r)
            pos.append([float(fx), float(fy), -half[2] - drop])
        col = p.createCollisionShapeArray(
            shapeTypes=shapes,
            radii=radii,
            halfExtents=half_ext,
            collisionFramePositions=pos,
            physicsClientId=cid,
        )
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
        self.z0 = half[2] + drop + self.foot_r
        # inertia of a uniform box about its centre
        self.box = p.createMultiBody(
            baseMass=sl.mass_kg,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=[0, 0, self.z0],
            baseInertialFramePosition=[0, 0, 0],
            physicsClientId=cid,
        )
        p.changeDynamics(
            self.box,
            -1,
            lateralFriction=1.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
            restitution=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
            contactStiffness=self.contact_stiffness,
            contactDamping=self.contact_damping,
            physicsClientId=cid,
        )
        # pusher: vertical cylinder, held by a constraint, no contact with the table
        r = self.pusher.radius_m
        self.pusher_h = 0.03
        pcol = p.createCollisionShape(
            p.GEOM_CYLINDER, radius=r, height=self.pusher_h, physicsClientId=cid
        )
        pvis = p.createVisualShape(
            p.GEOM_CYLINDER, radius=r, length=self.pusher_h, physicsClientId=cid
        )
        self.pz = self.z0 - half[2] + self.pusher_height_frac * sl.height_m
        self.pusher_body = p.createMultiBody(
            baseMass=0.5,
            baseCollisionShapeIndex=pcol,
            baseVisualShapeIndex=pvis,
            basePosition=[-0.2, 0, self.pz],
            physicsClientId=cid,
        )
        p.changeDynamics(
            self.pusher_body,
            -1,
            lateralFriction=self.pusher.mu_pusher,
            spinningFriction=0.0,
            rollingFriction=0.0,
            restitution=0.0,
            physicsClientId=cid,
        )
        p.setCollisionFilterPair(self.pusher_body, self.table, -1, -1, 0, physicsClientId=cid)
        self.cons = p.createConstraint(
            self.pusher_body,
            -1,
            -1,
            -1,
            p.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            [-0.2, 0, self.pz],
            physicsClientId=cid,
        )
        p.changeConstraint(
            self.cons, [-0.2, 0, self.pz], maxForce=self.max_force, physicsClientId=cid
        )
        self.target = np.array([-0.2, 0.0])

    def _set_pusher(self, xy: np.ndarray) -> None:
        p, cid = self.p, self.cid
        self.target = np.asarray(xy, dtype=float).copy()
        p.resetBasePositionAndOrientation(
            self.pusher_body, [xy[0], xy[1], self.pz], [0, 0, 0, 1], physicsClientId=cid
        )
        p.resetBaseVelocity(self.pusher_body, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        p.changeConstraint(
            self.cons, [xy[0], xy[1], self.pz], maxForce=self.max_force, physicsClientId=cid
        )

    def reset(self, x0: np.ndarray) -> None:
        """Place the box at ``x0[:3]`` at rest and the pusher touching its face at ``x0[3]``."""
        p, cid = self.p, self.cid
        x0 = np.asarray(x0, dtype=float)
        q = p.getQuaternionFromEuler([0, 0, float(x0[2])])
        p.resetBasePositionAndOrientation(self.box, [x0[0], x0[1], self.z0], q, physicsClientId=cid)
        p.resetBaseVelocity(self.box, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        touch = x0[:2] + rot(float(x0[2])) @ np.array(
            [-0.5 * self.slider.length_m - self.pusher.radius_m, x0[3]]
        )
        self._set_pusher(touch)
        # let the box settle on its feet
        for _ in range(int(0.05 / self.sim_dt)):
            p.stepSimulation(physicsClientId=cid)

    def state(self) -> np.ndarray:
        """Measured ``[x, y, theta, p_y]`` from the box pose and the pusher position."""
        p, cid = self.p, self.cid
        pos, orn = p.getBasePositionAndOrientation(self.box, physicsClientId=cid)
        yaw = p.getEulerFromQuaternion(orn)[2]
        pp, _ = p.getBasePositionAndOrientation(self.pusher_body, physicsClientId=cid)
        rel = rot(yaw).T @ (np.array(pp[:2]) - np.array(pos[:2]))
        return np.array([pos[0], pos[1], yaw, rel[1]])

    def pusher_position(self) -> np.ndarray:
        """Pusher centre in the world (m)."""
        pp, _ = self.p.getBasePositionAndOrientation(self.pusher_body, physicsClientId=self.cid)
        return np.array(pp[:2])

    def gap(self) -> float:
        """Distance between the pusher surface and the pushed face (m; < 0 is penetration)."""
        p, cid = self.p, self.cid
        pos, orn = p.getBasePositionAndOrientation(self.box, physicsClientId=cid)
        yaw = p.getEulerFromQuaternion(orn)[2]
        rel = rot(yaw).T @ (self.pusher_position() - np.array(pos[:2]))
        return float(-0.5 * self.slider.length_m - rel[0] - self.pusher.radius_m)

    def apply(self, v_pusher_w: np.ndarray, dt: float) -> None:
        """Drive the pusher at ``v_pusher_w`` (world, m/s) for ``dt`` seconds."""
        p, cid = self.p, self.cid
        v = np.asarray(v_pusher_w, dtype=float)
        n = max(1, round(dt / self.sim_dt))
        for _ in range(n):
            self.target = self.target + self.sim_dt * v
            p.changeConstraint(
                self.cons,
                [self.target[0], self.target[1], self.pz],
                maxForce=self.max_force,
                physicsClientId=cid,
            )
            p.stepSimulation(physicsClientId=cid)

    def contact_forces(self) -> list[tuple[float, float]]:
        """(normal, lateral) force of each pusher-box contact point (N)."""
        pts = self.p.getContactPoints(self.pusher_body, self.box, physicsClientId=self.cid)
        return [(c[9], math.hypot(c[10], c[12])) for c in pts]

    def close(self) -> None:
        """Disconnect the pybullet client."""
        if not self._closed:
            self._closed = True
            try:
                self.p.disconnect(physicsClientId=self.cid)
            except Exception:  # pragma: no cover - already gone
                pass

    def __enter__(self) -> PybulletPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass
