"""Pose of a box in the sensor frame from its contact line (plus palm kinematics).

A box pressed on one edge touches the gel along that edge. The estimated contact line gives
the edge's direction (the box yaw, modulo pi) and its lateral position; the contact region's
centroid places it along the line. The box's roll about the edge (the tilt of its faces,
which the image alone cannot tell) comes from the palm kinematics when given, else it is
taken as ``roll_rad`` (default 45 degrees); the press depth fixes the height. The planar
uncertainty (x, y, yaw) follows from the line fit's uncertainty by first-order propagation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tacdex.errors import ConfigError, EstimationError
from tacdex.perception.contact import ContactEstimate


@dataclass
class BoxPoseEstimate:
    """Estimated pose X_SO of a box in the sensor frame S.

    Attributes:
        X_SO: 4 x 4 homogeneous pose (m).
        covariance: 3 x 3 covariance of (x_m, y_m, yaw_rad) of the box centre.
        along_line_observed: False when the contact is cut by the image border, so the
            position along the edge is only known to within the box length.
    """

    X_SO: np.ndarray
    covariance: np.ndarray
    along_line_observed: bool

    def to_json(self) -> dict[str, object]:
        """Position (mm), yaw (deg) and 1-sigma uncertainties, as plain JSON values."""
        sd = np.sqrt(np.maximum(np.diag(self.covariance), 0.0))
        yaw = math.atan2(self.X_SO[1, 0], self.X_SO[0, 0])
        return {
            "position_mm": [float(v * 1e3) for v in self.X_SO[:3, 3]],
            "yaw_deg": math.degrees(yaw),
            "std_mm": [float(sd[0] * 1e3), float(sd[1] * 1e3)],
            "yaw_std_deg": math.degrees(float(sd[2])),
            "along_line_observed": bool(self.along_line_observed),
        }


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_pose_from_contact(
    contact: ContactEstimate,
    size_m: tuple[float, float, float],
    press_m: float,
    roll_rad: float = math.pi / 4,
    mm_per_px: float = 0.106,
) -> BoxPoseEstimate:
    """Box pose X_SO from a line contact along the box's x edge.

    Args:
        contact: a line contact estimate (``contact.type == "line"``).
        size_m: full box extents (x, y, z) in m; x runs along the touching edge.
        press_m: depth of the edge below the undeformed gel (m), e.g. from the palm
            kinematics or the commanded press.
        roll_rad: roll of the box about its x axis in S, in (-pi/2, pi/2) without 0 (from
            the palm kinematics when known).
        mm_per_px: image scale, used for the along-line position.
    """
    if contact.line is None or contact.centroid_px is None:
        raise EstimationError(f"box pose needs a line contact, got type {contact.type!r}")
    if len(size_m) != 3 or not all(math.isfinite(s) and s > 0 for s in size_m):
        raise ConfigError("size_m", size_m, "three box extents > 0 (m)")
    if not (math.isfinite(roll_rad) and 0 < abs(roll_rad) < math.pi / 2):
        raise ConfigError("roll_rad", roll_rad, "a roll in (-pi/2, pi/2), not 0 (rad)")
    if not (math.isfinite(press_m) and press_m >= 0):
        raise ConfigError("press_m", press_m, "a press depth >= 0 (m)")
    line = contact.line
    a = line.angle_rad
    t = np.array([math.cos(a), math.sin(a)])
    n = np.array([-math.sin(a), math.cos(a)])
    h, w = contact.shape
    m_px = mm_per_px * 1e-3
    c = (np.asarray(contact.centroid_px) - [(w - 1) / 2, (h - 1) / 2]) * m_px
    s_along = float(c @ t)
    edge_mid = line.offset_m * n + s_along * t
    # lowest edge of the box rotated by roll about x: the corner (y, z) of lowest height
    sy, sz = size_m[1] / 2, size_m[2] / 2
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    y_b, z_b = -math.copysign(sy, sr), -math.copysign(sz, cr)
    y_s = cr * y_b - sr * z_b  # the edge's lateral offset from the centre, rolled frame
    z_s = sr * y_b + cr * z_b  # and its height below the centre (< 0)
    centre_xy = edge_mid - y_s * n
    R = _rot_z(a) @ _rot_x(roll_rad)
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = [centre_xy[0], centre_xy[1], -press_m - z_s]
    # uncertainty: offset and angle from the line fit; along-line from the region
    ys, xs = np.nonzero(contact.mask_small)
    s = contact.scale
    border = ys.min() == 0 or xs.min() == 0 or ys.max() == h // s - 1 or xs.max() == w // s - 1
    sd_along = size_m[0] / math.sqrt(12.0) if border else 2 * m_px
    sd_off = line.offset_std_m if math.isfinite(line.offset_std_m) else m_px
    sd_ang = line.angle_std_rad if math.isfinite(line.angle_std_rad) else math.radians(0.5)
    # centre = off n + s t - y_s n; d/da: n' = -t, t' = n
    dcdang = -(line.offset_m - y_s) * t + s_along * n
    J = np.zeros((3, 3))  # rows (x, y, yaw), cols (offset, along, angle)
    J[:2, 0] = n
    J[:2, 1] = t
    J[:2, 2] = dcdang
    J[2, 2] = 1.0
    cov = J @ np.diag([sd_off**2, sd_along**2, sd_ang**2]) @ J.T
    return BoxPoseEstimate(X, cov, not border)
