"""Batched rotation helpers in numpy. Quaternions are (w, x, y, z), unit, shape (..., 4)."""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, shape (..., 4)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for (..., 3) arrays (broadcast); np.cross's result, without its per-call axis handling, which
    dominated forward kinematics on short clips (robot/plant_feet.py: 13k calls per 20 clips)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by q (..., 4): v' = v + 2 w (u x v) + 2 u x (u x v)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices, shape (..., 3, 3)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """axis (..., 3) unit, angle (...) [rad] -> quaternion (..., 4)."""
    half = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_from_rotvec(r: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) (..., 3) -> quaternion (..., 4); exact near zero."""
    angle = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(a/2)/a with its Taylor series 1/2 - a^2/48 below 1e-4 rad.
    k = np.where(angle > 1e-4, np.sin(half) / np.maximum(angle, 1e-12), 0.5 - angle * angle / 48.0)
    return np.concatenate([np.cos(half), k * r], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Quaternion (..., 4) -> rotation vector (..., 3) with angle in [0, pi]."""
    q = np.where(q[..., :1] < 0.0, -q, q)  # pick the hemisphere with w >= 0
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-8, angle / np.maximum(s, 1e-12), 2.0 + (2.0 / 3.0) * s * s)
    return k * q[..., 1:]


def tilt_rad(q: np.ndarray) -> np.ndarray:
    """Angle [rad] (...) between the up axis of rotations q (..., 4) and the world's: arccos of the rotated e_z's z
    component, 1 - 2 (x^2 + y^2). A turn about the world's vertical leaves it as it is."""
    q = np.asarray(q, dtype=np.float64)
    return np.arccos(np.clip(1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1.0, 1.0))


def quat_from_yaw(yaw: np.ndarray) -> np.ndarray:
    """Rotation about +z by yaw [rad], shape (..., 4)."""
    yaw = np.asarray(yaw, dtype=np.float64)
    z = np.zeros_like(yaw)
    return np.stack([np.cos(0.5 * yaw), z, z, np.sin(0.5 * yaw)], axis=-1)


def yaw_from_quat(q: np.ndarray) -> np.ndarray:
    """Heading [rad]: the angle of the body x axis projected on the ground plane, shape (...)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    # First column of the rotation matrix: (1 - 2(y^2 + z^2), 2(xy + wz), ...).
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def rotate_z(v: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate the x, y components of v (..., 2 or 3) about +z by angle (...)."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.array(v, dtype=np.float64, copy=True)
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out
