"""The pybullet adapter: a GelSlim mounted on a pybullet body.

pybullet supplies poses (and, for dynamic scenes, the contact dynamics); the engine-agnostic
:class:`~tacdex.sim.sensor_model.GelSlimModel` turns the object's pose in the sensor frame
into a frame. Porting to another engine means rewriting only this file's two pose queries.
"""

from __future__ import annotations

import numpy as np
import pybullet as pb

from tacdex.errors import ConfigError
from tacdex.sim.frame import TactileFrame
from tacdex.sim.sensor_model import GelSlimModel
from tacdex.sim.shapes import Box, Cylinder, Shape, Sphere
from tacdex.sim.transforms import from_pos_quat, invert, to_pos_quat

#: Thickness (m) of the palm body behind the gel.
PALM_THICKNESS_M = 0.01


def body_pose(client: int, body: int, link: int = -1) -> np.ndarray:
    """World pose X_WB (4 x 4, m) of a body's base (``link`` = -1) or of one of its links."""
    if link < 0:
        pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    else:
        state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
        pos, quat = state[4], state[5]
    return from_pos_quat(pos, quat)


def create_palm(client: int, model: GelSlimModel, X_WS: np.ndarray, mass: float = 0.0) -> int:
    """A palm body whose gel face is the sensor frame S at world pose ``X_WS``.

    The palm is a box of the gel pad's size and :data:`PALM_THICKNESS_M` thick, lying behind
    the gel (at negative z of S); its base frame is S itself, so ``X_BS`` is identity.
    """
    gx, gy = (v * 1e-3 / 2 for v in model.config.gel_size_mm)
    half = [gx, gy, PALM_THICKNESS_M / 2]
    offset = [0.0, 0.0, -PALM_THICKNESS_M / 2]
    col = pb.createCollisionShape(
        pb.GEOM_BOX, halfExtents=half, collisionFramePosition=offset, physicsClientId=client
    )
    vis = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=half,
        visualFramePosition=offset,
        rgbaColor=[0.5, 0.55, 0.5, 1],
        physicsClientId=client,
    )
    pos, quat = to_pos_quat(X_WS)
    return pb.createMultiBody(mass, col, vis, pos, quat, physicsClientId=client)


def create_object(client: int, shape: Shape, X_WO: np.ndarray, mass: float = 0.0) -> int:
    """A pybullet body for ``shape`` at world pose ``X_WO`` (mass 0: kinematic)."""
    kw: dict[str, object]
    if isinstance(shape, Box):
        kw = {"shapeType": pb.GEOM_BOX, "halfExtents": list(shape.half)}
        frame = {}
    elif isinstance(shape, Cylinder):
        kw = {"shapeType": pb.GEOM_CYLINDER, "radius": shape.radius_m}
        # pybullet cylinders run along their z axis; ours along x.
        q = pb.getQuaternionFromEuler([0.0, np.pi / 2, 0.0])
        frame = {"q": q}
    elif isinstance(shape, Sphere):
        kw = {"shapeType": pb.GEOM_SPHERE, "radius": shape.radius_m}
        frame = {}
    else:
        raise ConfigError("shape", shape, "a Box, Cylinder or Sphere")
    col_kw = dict(kw)
    vis_kw = dict(kw)
    if isinstance(shape, Cylinder):
        col_kw["height"] = shape.length_m
        vis_kw["length"] = shape.length_m
        col_kw["collisionFrameOrientation"] = frame["q"]
        vis_kw["visualFrameOrientation"] = frame["q"]
    col = pb.createCollisionShape(physicsClientId=client, **col_kw)
    vis = pb.createVisualShape(physicsClientId=client, rgbaColor=[0.8, 0.5, 0.2, 1], **vis_kw)
    pos, quat = to_pos_quat(X_WO)
    return pb.createMultiBody(mass, col, vis, pos, quat, physicsClientId=client)


class PybulletGelSlim:
    """A simulated GelSlim on a pybullet body, sensing one object.

    Args:
        client: pybullet physics client id.
        body, link: the body (and link, -1 for the base) the sensor is mounted on.
        model: the sensor model that renders frames.
        X_BS: pose of the sensor frame S in the body/link frame B (identity for
            :func:`create_palm` palms).
        force_source: ``"model"``: the gel's stiffness sets the contact pressure (kinematic
            scenes); ``"pybullet"``: pybullet's contact normal force sets its total, so the
            sensor reads the force that the dynamics resolved (dynamic scenes).

    Implements the :class:`~tacdex.sim.frame.TactileSensor` interface: :meth:`read`.
    """

    def __init__(
        self,
        client: int,
        body: int,
        model: GelSlimModel,
        link: int = -1,
        X_BS: np.ndarray | None = None,
        force_source: str = "model",
    ) -> None:
        if force_source not in ("model", "pybullet"):
            raise ConfigError("force_source", force_source, "'model' or 'pybullet'")
        self.force_source = force_source
        self.client = client
        self.body = body
        self.link = link
        self.model = model
        self.X_BS = np.eye(4) if X_BS is None else np.asarray(X_BS, float)
        self._object: tuple[int, Shape, float] | None = None
        self._reads = 0

    def track(self, body: int, shape: Shape, friction: float) -> None:
        """Sense ``body`` (of geometry ``shape``, gel friction ``friction``); resets memory."""
        self._object = (body, shape, float(friction))
        self.model.reset()

    def X_WS(self) -> np.ndarray:
        """World pose of the sensor frame (4 x 4, m)."""
        return body_pose(self.client, self.body, self.link) @ self.X_BS

    def X_SO(self) -> np.ndarray:
        """Pose of the tracked object in the sensor frame (4 x 4, m)."""
        if self._object is None:
            raise ConfigError("object", None, "an object registered with track()")
        return invert(self.X_WS()) @ body_pose(self.client, self._object[0])

    def contact_normal_force(self) -> float:
        """pybullet's total normal force (N) between the sensor body and the object."""
        if self._object is None:
            return 0.0
        pts = pb.getContactPoints(
            self.body, self._object[0], linkIndexA=self.link, physicsClientId=self.client
        )
        return float(sum(p[9] for p in pts))

    def read(self, t_s: float | None = None) -> TactileFrame:
        """Render the current frame (``t_s`` defaults to reads / fps)."""
        if self._object is None:
            raise ConfigError("object", None, "an object registered with track()")
        _, shape, friction = self._object
        t = self._reads / self.model.config.fps if t_s is None else t_s
        self._reads += 1
        force = self.contact_normal_force() if self.force_source == "pybullet" else None
        return self.model.render(shape, self.X_SO(), friction=friction, t_s=t, normal_force_n=force)
