"""Rigid-transform helpers (numpy only; tf2 is not in the PyPI wheels).

Conventions: 4×4 homogeneous matrices T_a_b map points from frame b to frame
a; quaternions are (x, y, z, w) as in geometry_msgs; rotation vectors are
axis × angle (radians).
"""
import math

import cv2
import numpy as np


def make_transform(rotation: np.ndarray, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = np.asarray(translation, dtype=np.float64).ravel()
    return T


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def rotvec_to_matrix(rotvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))[0]


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(R, dtype=np.float64))[0].ravel()


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    angle_axis = matrix_to_rotvec(R)
    angle = float(np.linalg.norm(angle_axis))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = angle_axis / angle
    q = np.append(axis * math.sin(angle / 2.0), math.cos(angle / 2.0))
    return q if q[3] >= 0 else -q


def quaternion_to_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quaternion_to_euler(q):
    """(roll, pitch, yaw) in radians, Z-Y-X convention (REP 103)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rotation_angle_between(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking R_a to R_b."""
    return float(np.linalg.norm(matrix_to_rotvec(R_a.T @ R_b)))


def wrap_angle(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
