"""Small rigid-transform helpers. Poses are 4 x 4 homogeneous matrices named by frames
(``X_AB`` = pose of frame B in frame A); quaternions follow pybullet's (x, y, z, w)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation


def pose(
    R: np.ndarray | None = None, t: np.ndarray | tuple[float, ...] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Homogeneous 4 x 4 pose from a 3 x 3 rotation (identity if None) and a translation (m)."""
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = R
    X[:3, 3] = np.asarray(t, dtype=float)
    return X


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation Rz(yaw) Ry(pitch) Rx(roll) (rad), as pybullet's getQuaternionFromEuler reads."""
    return Rotation.from_euler("xyz", [roll, pitch, yaw]).as_matrix()


def rot_z(angle: float) -> np.ndarray:
    """Rotation about z by ``angle`` (rad)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def invert(X: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4 x 4 transform."""
    Xi = np.eye(4)
    R = X[:3, :3]
    Xi[:3, :3] = R.T
    Xi[:3, 3] = -R.T @ X[:3, 3]
    return Xi


def quat_matrix(quat_xyzw: tuple[float, ...]) -> np.ndarray:
    """Rotation matrix (3 x 3) of a quaternion (x, y, z, w), normalised first.

    The same arithmetic as scipy's ``Rotation.from_quat(q).as_matrix()`` (bit for bit), at a
    fraction of its call overhead: poses are queried every frame.
    """
    x, y, z, w = (float(v) for v in quat_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0 or not math.isfinite(n):
        return Rotation.from_quat(quat_xyzw).as_matrix()  # scipy's error for a bad quaternion
    x, y, z, w = x / n, y / n, z / n, w / n
    xx, yy, zz, ww = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array(
        [
            [xx - yy - zz + ww, 2 * (xy - zw), 2 * (xz + yw)],
            [2 * (xy + zw), -xx + yy - zz + ww, 2 * (yz - xw)],
            [2 * (xz - yw), 2 * (yz + xw), -xx - yy + zz + ww],
        ]
    )


def from_pos_quat(pos: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> np.ndarray:
    """Pose from a position (m) and a pybullet quaternion (x, y, z, w)."""
    X = np.eye(4)
    X[:3, :3] = quat_matrix(quat_xyzw)
    X[:3, 3] = pos
    return X


def to_pos_quat(X: np.ndarray) -> tuple[list[float], list[float]]:
    """Position (m) and pybullet quaternion (x, y, z, w) of a pose."""
    return list(X[:3, 3]), list(Rotation.from_matrix(X[:3, :3]).as_quat())


def quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a 3 x 3 rotation matrix (w >= 0)."""
    m = np.asarray(rot, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i, i] - m[j, j] - m[k, k], 1e-300))
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis x angle, rad, angle in [0, pi]) of a 3 x 3 rotation; via the
    quaternion, so exact near the identity and near half turns (as scipy's ``as_rotvec``)."""
    x, y, z, w = quat_from_matrix(R)
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return 2.0 * np.array([x, y, z])
    return (2.0 * math.atan2(s, w) / s) * np.array([x, y, z])


def rotation_angle(R: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of a 3 x 3 rotation: :func:`rotvec_from_matrix`'s norm."""
    x, y, z, w = quat_from_matrix(R)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)


def matrix_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """3 x 3 rotation of a rotation vector (axis x angle, rad)."""
    rx, ry, rz = (float(v) for v in rv)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = 0.5 - angle * angle / 48.0 if angle < 1e-6 else math.sin(0.5 * angle) / angle
    return quat_matrix((k * rx, k * ry, k * rz, math.cos(0.5 * angle)))


def mean_rotation(Rs: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of K rotations (K x 3 x 3): the principal eigenvector of the summed
    quaternion outer products (as scipy's ``Rotation.mean``)."""
    q = np.array([quat_from_matrix(R) for R in Rs])
    _, vecs = np.linalg.eigh(q.T @ q)
    return quat_matrix(vecs[:, -1])
