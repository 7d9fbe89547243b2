"""Forward kinematics in numpy: the reference the Warp kernels are checked against, and the
kinematics used by code that runs once per clip (dataset building, retargeting set-up).

For body b with parent p, hinge axis a (body frame), anchor c and angle q:
    R_b = R_p * R(body_quat_b) * R(a, q)
    x_b = x_p + R_p * body_pos_b + R_p R(body_quat_b) (c - R(a, q) c)
The hinge rotates about its anchor c, so a non-zero anchor shifts the body origin.
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.description import RobotDescription
from robotmdm.robot.rotations import quat_from_axis_angle, quat_mul, quat_rotate


def forward_kinematics(
    robot: RobotDescription, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Body frames in the world for a batch of poses.

    Args:
        root_pos: root position [m], shape (..., 3).
        root_quat: root orientation (w, x, y, z), shape (..., 4).
        joint_pos: joint angles [rad], shape (..., joint_count).

    Returns:
        body_pos [m], shape (..., body_count, 3), and body_quat, shape (..., body_count, 4).
    """
    batch = np.broadcast_shapes(root_pos.shape[:-1], root_quat.shape[:-1], joint_pos.shape[:-1])
    pos = np.zeros(batch + (robot.body_count, 3))
    quat = np.zeros(batch + (robot.body_count, 4))
    pos[..., 0, :] = root_pos
    quat[..., 0, :] = root_quat
    for j in range(robot.joint_count):
        b = int(robot.joint_body[j])
        p = int(robot.body_parent[b])
        q_frame = quat_mul(quat[..., p, :], np.broadcast_to(robot.body_quat[b], batch + (4,)))
        q_joint = quat_from_axis_angle(robot.joint_axis[j], joint_pos[..., j])
        anchor = robot.joint_pos[j]
        offset = anchor - quat_rotate(q_joint, np.broadcast_to(anchor, batch + (3,)))
        pos[..., b, :] = (
            pos[..., p, :]
            + quat_rotate(quat[..., p, :], np.broadcast_to(robot.body_pos[b], batch + (3,)))
            + quat_rotate(q_frame, offset)
        )
        quat[..., b, :] = quat_mul(q_frame, q_joint)
    return pos, quat


def shape_frames(
    robot: RobotDescription, body_pos: np.ndarray, body_quat: np.ndarray, shapes: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """World frames of the collision shapes from body frames.

    Args:
        body_pos: shape (..., body_count, 3); body_quat: shape (..., body_count, 4).
        shapes: indices of the shapes wanted, (S,) (None: all ``shape_count``).

    Returns:
        shape_pos [m], shape (..., S, 3), and shape_quat, shape (..., S, 4).
    """
    idx = np.arange(robot.shape_count) if shapes is None else np.asarray(shapes)
    bp = body_pos[..., robot.shape_body[idx], :]
    bq = body_quat[..., robot.shape_body[idx], :]
    sp = bp + quat_rotate(bq, np.broadcast_to(robot.shape_pos[idx], bp.shape))
    sq = quat_mul(bq, np.broadcast_to(robot.shape_quat[idx], bq.shape))
    return sp, sq


def lowest_point(robot: RobotDescription, shape_pos: np.ndarray, shape_quat: np.ndarray) -> np.ndarray:
    """Lowest z over all collision shapes [m], shape (...)."""
    return shape_z_extent(robot, shape_pos, shape_quat)[0].min(axis=-1)


def highest_point(robot: RobotDescription, shape_pos: np.ndarray, shape_quat: np.ndarray) -> np.ndarray:
    """Highest z over all collision shapes [m], shape (...)."""
    return shape_z_extent(robot, shape_pos, shape_quat)[1].max(axis=-1)


def shape_z_extent(
    robot: RobotDescription, shape_pos: np.ndarray, shape_quat: np.ndarray, shapes: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Lowest and highest z of each collision shape [m], each of shape (..., S): the frames of the shapes
    ``shapes`` (None: all ``shape_count``), as :func:`shape_frames` gives them for the same ``shapes``."""
    from robotmdm.robot.description import GEOM_BOX, GEOM_CAPSULE, GEOM_SPHERE

    idx = np.arange(robot.shape_count) if shapes is None else np.asarray(shapes)
    lo = np.zeros(shape_pos.shape[:-1])
    hi = np.zeros(shape_pos.shape[:-1])
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    for k, s in enumerate(idx):
        t, size = robot.shape_type[s], robot.shape_size[s]
        c, q = shape_pos[..., k, :], shape_quat[..., k, :]
        if t == GEOM_SPHERE:
            half = np.full(c.shape[:-1], size[0])
        elif t == GEOM_CAPSULE:
            axis = quat_rotate(q, np.broadcast_to([0.0, 0.0, 1.0], c.shape))
            half = np.abs(axis[..., 2]) * size[1] + size[0]
        elif t == GEOM_BOX:
            pts = quat_rotate(q[..., None, :], np.broadcast_to(corners * size, q.shape[:-1] + (8, 3)))
            half = np.abs(pts[..., 2]).max(axis=-1)
        else:  # pragma: no cover - description.py only admits the three types
            raise ValueError(t)
        lo[..., k] = c[..., 2] - half
        hi[..., k] = c[..., 2] + half
    return lo, hi
