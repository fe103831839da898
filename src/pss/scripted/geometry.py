"""Rotation helpers for the scripted robosuite experts (quaternions are xyzw, as robosuite's)."""

from __future__ import annotations

import math

import numpy as np


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """xyzw quaternion -> 3x3 rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_of_quat(q: np.ndarray) -> float:
    """Heading (rotation about world z) of an xyzw quaternion, radians."""
    x, y, z, w = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def top_down(yaw: float) -> np.ndarray:
    """Gripper pointing straight down with its x axis at heading ``yaw`` (fingers close along y)."""
    return rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])


def gripper_yaw(R: np.ndarray) -> float:
    """Heading of the gripper's x axis."""
    return math.atan2(R[1, 0], R[0, 0])


def rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (log map)."""
    cos = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    ang = math.acos(cos)
    if ang < 1e-8:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if math.pi - ang < 1e-4:  # near 180 degrees: use the diagonal
        axis = np.sqrt(np.maximum((np.diag(R) + 1) / 2, 0))
        return axis * ang
    return v / (2 * math.sin(ang)) * ang


def wrap(a: float) -> float:
    """Angle in (-pi, pi]."""
    return (a + math.pi) % (2 * math.pi) - math.pi
