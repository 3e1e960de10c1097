"""The dual-palm pybullet scene: a table, a box and two pose-controlled palms with GelSlims.

:class:`PalmWorld` is a pybullet DIRECT world. Each palm is a floating body (the gel pad
plus a thin backing, :func:`~tacdex.sim.pybullet_sensor.create_palm`) held by a fixed
constraint to the world whose target pose is commanded and whose force is limited, so a palm
follows its command until the contact pushes back harder than ``palm_max_force_n``. The gel
is a compliant contact (pybullet contact stiffness / damping on the palm); each palm carries
a simulated GelSlim whose pressure is scaled to pybullet's contact force
(``force_source="pybullet"``). Physics runs at ``physics_hz`` (240 Hz default), sensors
render at ``sensor_hz`` (90 Hz default) when :meth:`PalmWorld.read` is called.

Friction: pybullet multiplies the two bodies' coefficients, so the box is given 1.0 and the
palms and table carry the object-gel and object-table coefficients.

Ground truth (:meth:`PalmWorld.box_pose`) is for evaluation and the ``oracle`` mode only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from tacdex.errors import ConfigError
from tacdex.sim.config import ImageOptions, SensorConfig, gelslim3
from tacdex.sim.frame import TactileFrame
from tacdex.sim.shapes import Box

GRAVITY_M_S2 = 9.81
#: Where an unused palm waits (m): far above the table.
PARK_HEIGHT_M = 0.5


def _finite_pos(name: str, v: float) -> None:
    if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
        raise ConfigError(name, v, "a finite number > 0")


def reduced_gelslim(scale: int = 2) -> SensorConfig:
    """GelSlim 3.0 imaged at ``1 / scale`` resolution (same gel, markers, field of view).

    ``scale = 1`` is the full 427 x 320 px camera; ``scale = 2`` (214 x 160 px at 0.212
    mm/px) renders and estimates about 3 x faster, which the live loop uses by default.
    """
    if not (isinstance(scale, int) and 1 <= scale <= 4):
        raise ConfigError("sensor_scale", scale, "an integer in [1, 4]")
    full = gelslim3()
    if scale == 1:
        return full
    return full.with_(
        height_px=round(full.height_px / scale),
        width_px=round(full.width_px / scale),
        mm_per_px=full.mm_per_px * scale,
        marker_radius_mm=max(full.marker_radius_mm, 0.2 * scale),
    )


@dataclass(frozen=True)
class PalmWorldConfig:
    """Scene parameters (SI units).

    Attributes:
        box_size_m: full box extents (x, y, z) in its body frame (m).
        box_mass_kg: box mass (kg).
        mu_object_gel: box-gel Coulomb coefficient.
        mu_object_table: box-table Coulomb coefficient.
        physics_hz: pybullet step rate (Hz).
        sensor_hz: GelSlim frame rate (Hz), <= physics_hz.
        gel_stiffness_n_per_m: pybullet contact stiffness of the gel (N/m) per contact
            point; a flat face touches a palm at 4 points, so its press stiffness is 4 x this
            (:attr:`face_stiffness_n_per_m`).
        gel_damping_n_s_per_m: pybullet contact damping of the gel (N s/m) per point.
        palm_mass_kg: mass of each palm body (kg).
        palm_max_force_n: force limit of each palm's pose constraint (N).
        sensor_scale: GelSlim image reduction (1 = full 427 x 320 px), see
            :func:`reduced_gelslim`.
        image_noise: render with the noisy image preset (:meth:`ImageOptions.noisy`).
        seed: seed of the sensors' image randomisation.
    """

    box_size_m: tuple[float, float, float] = (0.09, 0.143, 0.052)
    box_mass_kg: float = 0.1
    mu_object_gel: float = 0.5
    mu_object_table: float = 0.15
    physics_hz: float = 240.0
    sensor_hz: float = 90.0
    gel_stiffness_n_per_m: float = 1500.0
    gel_damping_n_s_per_m: float = 15.0
    palm_mass_kg: float = 0.3
    palm_max_force_n: float = 60.0
    sensor_scale: int = 2
    image_noise: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if len(self.box_size_m) != 3:
            raise ConfigError("box_size_m", self.box_size_m, "three extents (m)")
        for v in self.box_size_m:
            if not (math.isfinite(v) and 0.01 <= v <= 0.5):
                raise ConfigError("box_size_m", self.box_size_m, "three extents in [0.01, 0.5] m")
        if not (math.isfinite(self.box_mass_kg) and 0.005 <= self.box_mass_kg <= 5.0):
            raise ConfigError("box_mass_kg", self.box_mass_kg, "[0.005, 5] kg")
        for name in ("mu_object_gel", "mu_object_table"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 2.0):
                raise ConfigError(name, v, "a coefficient in (0, 2]")
        for name in (
            "physics_hz",
            "sensor_hz",
            "gel_stiffness_n_per_m",
            "gel_damping_n_s_per_m",
            "palm_mass_kg",
            "palm_max_force_n",
        ):
            _finite_pos(name, getattr(self, name))
        if self.sensor_hz > self.physics_hz:
            raise ConfigError("sensor_hz", self.sensor_hz, f"<= physics_hz {self.physics_hz}")
        if not (isinstance(self.sensor_scale, int) and 1 <= self.sensor_scale <= 4):
            raise ConfigError("sensor_scale", self.sensor_scale, "an integer in [1, 4]")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ConfigError("seed", self.seed, "an integer")

    def randomised(
        self,
        rng: np.random.Generator,
        friction: float = 0.3,
        size: float = 0.2,
        mass: float = 0.5,
    ) -> PalmWorldConfig:
        """A copy with friction, size and mass scaled by uniform factors in ``1 +- frac``.

        The two friction coefficients get independent factors; the three box extents share
        one size factor (so the box keeps its proportions).
        """
        for name, v in (("friction", friction), ("size", size), ("mass", mass)):
            if not (math.isfinite(v) and 0.0 <= v < 1.0):
                raise ConfigError(name, v, "a fraction in [0, 1)")
        f_gel, f_table, s, m = 1.0 + rng.uniform(-1.0, 1.0, 4) * [friction, friction, size, mass]
        return replace(
            self,
            box_size_m=tuple(float(v * s) for v in self.box_size_m),
            box_mass_kg=float(self.box_mass_kg * m),
            mu_object_gel=float(self.mu_object_gel * f_gel),
            mu_object_table=float(self.mu_object_table * f_table),
        )

    @property
    def face_stiffness_n_per_m(self) -> float:
        """Normal stiffness (N/m) of a flat box face pressed on a gel (4 contact points)."""
        return 4.0 * self.gel_stiffness_n_per_m

    @property
    def sensor(self) -> SensorConfig:
        """The GelSlim configuration of both palms."""
        return reduced_gelslim(self.sensor_scale)

    @property
    def options(self) -> ImageOptions:
        """Image randomisation of both sensors."""
        return ImageOptions.noisy() if self.image_noise else ImageOptions()


@dataclass
class _Palm:
    body: int
    constraint: int
    sensor: object  # PybulletGelSlim (kept untyped so the module imports without pybullet)
    target: np.ndarray = field(default_factory=lambda: np.eye(4))


class PalmWorld:
    """pybullet DIRECT world with a table, a box and two pose-controlled GelSlim palms.

    Args:
        config: scene parameters.
        X_WO: initial box pose (4 x 4, m); default: resting on its -z face at the origin.
    """

    def __init__(self, config: PalmWorldConfig | None = None, X_WO: np.ndarray | None = None):
        import pybullet as pb

        from tacdex.sim.pybullet_sensor import PybulletGelSlim, create_object, create_palm
        from tacdex.sim.sensor_model import GelSlimModel

        self._pb = pb
        self.config = cfg = config or PalmWorldConfig()
        self.client = c = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -GRAVITY_M_S2, physicsClientId=c)
        pb.setTimeStep(1.0 / cfg.physics_hz, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=50, physicsClientId=c)
        self.dt_s = 1.0 / cfg.physics_hz
        self.steps = 0
        half = [0.6, 0.6, 0.025]
        col = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.6, 0.65, 1], physicsClientId=c
        )
        self.table = pb.createMultiBody(0, col, vis, [0, 0, -half[2]], physicsClientId=c)
        pb.changeDynamics(self.table, -1, lateralFriction=cfg.mu_object_table, physicsClientId=c)
        self.shape = Box(tuple(cfg.box_size_m))
        if X_WO is None:
            X_WO = np.eye(4)
            X_WO[2, 3] = cfg.box_size_m[2] / 2
        self.box = create_object(c, self.shape, np.asarray(X_WO, float), mass=cfg.box_mass_kg)
        pb.changeDynamics(
            self.box,
            -1,
            lateralFriction=1.0,
            spinningFriction=0.0,
            rollingFriction=0.0,
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=c,
        )
        self.palms: list[_Palm] = []
        for j in range(2):
            model = GelSlimModel(cfg.sensor, cfg.options, seed=cfg.seed * 2 + j, saturate=True)
            X_park = self.park_pose(j)
            body = create_palm(c, model, X_park, mass=cfg.palm_mass_kg)
            pb.changeDynamics(
                body,
                -1,
                lateralFriction=cfg.mu_object_gel,
                contactStiffness=cfg.gel_stiffness_n_per_m,
                contactDamping=cfg.gel_damping_n_s_per_m,
                physicsClientId=c,
            )
            pos, quat = _pos_quat(X_park)
            cid = pb.createConstraint(
                body,
                -1,
                -1,
                -1,
                pb.JOINT_FIXED,
                [0, 0, 0],
                [0, 0, 0],
                pos,
                physicsClientId=c,
                childFrameOrientation=quat,
            )
            pb.changeConstraint(cid, pos, quat, maxForce=cfg.palm_max_force_n, physicsClientId=c)
            sensor = PybulletGelSlim(c, body, model, force_source="pybullet")
            sensor.track(self.box, self.shape, cfg.mu_object_gel)
            self.palms.append(_Palm(body, cid, sensor, X_park))
        # no palm-palm and palm-table collisions: palms only touch the box
        for a in (p.body for p in self.palms):
            pb.setCollisionFilterPair(a, self.table, -1, -1, 0, physicsClientId=c)
        pb.setCollisionFilterPair(
            self.palms[0].body, self.palms[1].body, -1, -1, 0, physicsClientId=c
        )

    @staticmethod
    def park_pose(palm: int) -> np.ndarray:
        """Pose (4 x 4) where palm ``palm`` waits when unused: high above the table."""
        X = np.eye(4)
        X[:3, 3] = [0.0, -0.2 + 0.4 * palm, PARK_HEIGHT_M]
        return X

    # -- time ---------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time (s)."""
        return self.steps * self.dt_s

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``1 / physics_hz`` s."""
        for _ in range(n):
            self._pb.stepSimulation(physicsClientId=self.client)
        self.steps += n

    def step_until(self, t_s: float) -> int:
        """Step the physics until the simulated time reaches ``t_s`` (s); returns steps run."""
        n = max(0, math.ceil(t_s * self.config.physics_hz - self.steps - 1e-9))
        self.step(n)
        return n

    # -- palms --------------------------------------------------------------------------
    def command_palm(self, palm: int, X_WP: np.ndarray) -> None:
        """Set palm ``palm``'s target pose (4 x 4, m); it moves there under the force limit."""
        X = np.asarray(X_WP, float)
        if X.shape != (4, 4) or not np.all(np.isfinite(X)):
            raise ConfigError("X_WP", X, "a finite 4 x 4 pose")
        p = self.palms[palm]
        p.target = X.copy()
        pos, quat = _pos_quat(X)
        self._pb.changeConstraint(
            p.constraint,
            pos,
            quat,
            maxForce=self.config.palm_max_force_n,
            physicsClientId=self.client,
        )

    def teleport_palm(self, palm: int, X_WP: np.ndarray) -> None:
        """Put palm ``palm`` at ``X_WP`` at rest at once (for set-up, not during contact)."""
        p = self.palms[palm]
        pos, quat = _pos_quat(np.asarray(X_WP, float))
        self._pb.resetBasePositionAndOrientation(p.body, pos, quat, physicsClientId=self.client)
        self._pb.resetBaseVelocity(p.body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        self.command_palm(palm, X_WP)

    def palm_pose(self, palm: int) -> np.ndarray:
        """Measured palm pose X_WP (4 x 4, m): the sensor frame S of its GelSlim."""
        sensor = self.palms[palm].sensor
        return self._base_pose(self.palms[palm].body) @ sensor.X_BS

    def _base_pose(self, body: int) -> np.ndarray:
        """World pose (4 x 4, m) of a body's base, from pybullet's own quaternion map."""
        pos, quat = self._pb.getBasePositionAndOrientation(body, physicsClientId=self.client)
        X = np.eye(4)
        X[:3, :3] = np.reshape(self._pb.getMatrixFromQuaternion(quat), (3, 3))
        X[:3, 3] = pos
        return X

    def read(self, palm: int, t_s: float | None = None) -> TactileFrame:
        """Render palm ``palm``'s GelSlim frame now (``t_s`` defaults to the simulated time)."""
        return self.palms[palm].sensor.read(self.t_s if t_s is None else t_s)

    def contact_force(self, palm: int) -> float:
        """pybullet's total normal force (N) between palm ``palm`` and the box (truth)."""
        return self.palms[palm].sensor.contact_normal_force()

    def palm_contacts(self, palm: int) -> np.ndarray:
        """pybullet's contact points between palm ``palm`` and the box (truth): an (N, 5)
        array of the point on the box (x, y, z in W, m), the normal force (N) and the
        magnitude of the friction force (N). For evaluation and tracing only."""
        pts = self._pb.getContactPoints(
            self.box, self.palms[palm].body, physicsClientId=self.client
        )
        out = np.zeros((len(pts), 5))
        for i, p in enumerate(pts):
            out[i, :3] = p[5]
            out[i, 3] = p[9]
            out[i, 4] = math.hypot(p[10], p[12])
        return out

    def table_force(self) -> float:
        """pybullet's total normal force (N) between the table and the box (truth)."""
        pts = self._pb.getContactPoints(self.box, self.table, physicsClientId=self.client)
        return float(sum(p[9] for p in pts))

    def reset_sensors(self) -> None:
        """Clear both gels' shear memory (as after a release)."""
        for p in self.palms:
            p.sensor.model.reset()

    # -- box (ground truth: evaluation and oracle only) --------------------------------
    def box_pose(self) -> np.ndarray:
        """Ground-truth box pose X_WO (4 x 4, m). For evaluation / oracle mode only."""
        return self._base_pose(self.box)

    def box_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth linear (m/s) and angular (rad/s) box velocity."""
        v, w = self._pb.getBaseVelocity(self.box, physicsClientId=self.client)
        return np.array(v), np.array(w)

    def set_box_pose(self, X_WO: np.ndarray) -> None:
        """Put the box at ``X_WO`` (4 x 4, m) at rest."""
        pos, quat = _pos_quat(np.asarray(X_WO, float))
        self._pb.resetBasePositionAndOrientation(self.box, pos, quat, physicsClientId=self.client)
        self._pb.resetBaseVelocity(self.box, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self.client is not None and self.client >= 0:
            try:
                self._pb.disconnect(physicsClientId=self.client)
            except Exception:
                pass
            self.client = -1

    def __enter__(self) -> PalmWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _pos_quat(X: np.ndarray) -> tuple[list[float], list[float]]:
    """Position (m) and unit quaternion (x, y, z, w) of a rigid pose (Shepperd's method).

    Plain float arithmetic: the loop commands both palms at every physics step.
    """
    m = X[:3, :3].tolist()
    tr = m[0][0] + m[1][1] + m[2][2]
    if tr > 0.0:
        r = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2][1] - m[1][2]) / r, (m[0][2] - m[2][0]) / r, (m[1][0] - m[0][1]) / r, r / 4]
    else:
        i = max(range(3), key=lambda a: m[a][a])
        j, k = (i + 1) % 3, (i + 2) % 3
        r = 2.0 * math.sqrt(max(1.0 + m[i][i] - m[j][j] - m[k][k], 1e-300))
        q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / r]
        q[i] = r / 4
        q[j] = (m[j][i] + m[i][j]) / r
        q[k] = (m[k][i] + m[i][k]) / r
    norm = math.sqrt(sum(v * v for v in q))
    return [float(v) for v in X[:3, 3]], [v / norm for v in q]
