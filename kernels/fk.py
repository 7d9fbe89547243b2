"""Batched forward kinematics in Warp (one thread per pose), checked against MuJoCo's mj_kinematics.

For body b with parent p, hinge axis a and anchor c (body frame) and angle q, as in
``robot/kinematics.py``:

    X_b = X_p * T(body_pos_b, body_quat_b) * T(c) * R(a, q) * T(-c)

so R_b = R_p R(body_quat_b) R(a, q) and x_b = x_p + R_p body_pos_b + R_p R(body_quat_b) (c - R(a, q) c).
Body 0 (the torso) is the floating root: X_0 = T(root_pos, root_quat).

Reusable ``@wp.func``s for other kernels (the simulator, the collision checks):

- :func:`hinge_local_transform` -- the body frame in its parent's frame for a hinge angle;
- :func:`hinge_body_transform` -- the body frame in the world from the parent's world frame;
- :func:`shape_world_transform` -- a collision shape's world frame from its body's world frame.

All transforms are ``wp.transform`` (position [m], quaternion (x, y, z, w)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import (
    as_batch,
    launch,
    np_float,
    resolve_device,
    transforms_to_numpy,
    wxyz_to_xyzw,
)
from robotmdm.robot.description import GEOM_BOX, GEOM_CAPSULE, GEOM_SPHERE, RobotDescription, load_robot
from robotmdm.robot.errors import InputError

wp.set_module_options({"enable_backward": False})


@wp.func
def hinge_local_transform(
    body_pos: wp.vec3, body_quat: wp.quat, axis: wp.vec3, anchor: wp.vec3, q: float
) -> wp.transform:
    """T(body_pos, body_quat) * T(anchor) * R(axis, q) * T(-anchor): the body frame in its parent's."""
    q_joint = wp.quat_from_axis_angle(axis, q)
    offset = anchor - wp.quat_rotate(q_joint, anchor)
    return wp.transform(body_pos + wp.quat_rotate(body_quat, offset), body_quat * q_joint)


@wp.func
def hinge_body_transform(
    parent_tf: wp.transform, body_pos: wp.vec3, body_quat: wp.quat, axis: wp.vec3, anchor: wp.vec3, q: float
) -> wp.transform:
    """World frame of a hinge-driven body from its parent's world frame ``parent_tf``."""
    return wp.transform_multiply(parent_tf, hinge_local_transform(body_pos, body_quat, axis, anchor, q))


@wp.func
def shape_world_transform(body_tf: wp.transform, shape_pos: wp.vec3, shape_quat: wp.quat) -> wp.transform:
    """World frame of a collision shape with local frame (shape_pos, shape_quat) on a body at body_tf."""
    return wp.transform_multiply(body_tf, wp.transform(shape_pos, shape_quat))


@dataclass
class KinematicsModel:
    """Static kinematic and collision-geometry arrays of the robot on one Warp device.

    Quaternions are Warp's (x, y, z, w). Build with :meth:`from_robot` (or the cached
    :func:`kinematics_model`).
    """

    robot: RobotDescription
    device: wp.context.Device
    body_count: int
    joint_count: int
    shape_count: int
    pair_count: int
    body_parent: wp.array
    """Parent body, -1 for the root, shape (body_count,), int32."""
    body_pos: wp.array
    """Body origin in the parent's frame [m], shape (body_count,), vec3."""
    body_quat: wp.array
    """Body orientation in the parent's frame, shape (body_count,), quat."""
    joint_body: wp.array
    """Body moved by each hinge (tree order: parents before children), shape (joint_count,), int32."""
    joint_axis: wp.array
    """Hinge axis in the body frame (unit), shape (joint_count,), vec3."""
    joint_anchor: wp.array
    """Hinge anchor in the body frame [m], shape (joint_count,), vec3."""
    joint_lower: wp.array
    """Lower joint limit [rad], shape (joint_count,), float."""
    joint_upper: wp.array
    """Upper joint limit [rad], shape (joint_count,), float."""
    joint_max_speed: wp.array
    """Actuator no-load speed [rad/s], shape (joint_count,), float."""
    shape_body: wp.array
    """Body of each collision shape, shape (shape_count,), int32."""
    shape_pos: wp.array
    """Shape centre in the body frame [m], shape (shape_count,), vec3."""
    shape_quat: wp.array
    """Shape orientation in the body frame, shape (shape_count,), quat."""
    shape_type: wp.array
    """GEOM_SPHERE / GEOM_CAPSULE / GEOM_BOX, shape (shape_count,), int32."""
    shape_size: wp.array
    """Sphere (r, 0, 0), capsule (r, half length, 0), box half extents [m], shape (shape_count,), vec3."""
    shape_radius: wp.array
    """Bounding-sphere radius about the shape centre [m], shape (shape_count,), float."""
    pair_shape: wp.array
    """Self-collision shape pairs (a < b), shape (pair_count,), vec2i."""

    @classmethod
    def from_robot(cls, robot: RobotDescription, device: str | None = "cpu") -> KinematicsModel:
        dev = resolve_device(device)
        order = [int(b) for b in robot.joint_body]
        seen = {0}
        for b in order:
            if int(robot.body_parent[b]) not in seen:
                raise InputError(f"{robot.mjcf_path}: joints are not in tree order (parents first)")
            seen.add(b)
        size = np.asarray(robot.shape_size, dtype=np.float64)
        radius = np.where(
            robot.shape_type == GEOM_SPHERE,
            size[:, 0],
            np.where(robot.shape_type == GEOM_CAPSULE, size[:, 0] + size[:, 1], np.linalg.norm(size, axis=1)),
        )
        if not np.all(np.isin(robot.shape_type, [GEOM_SPHERE, GEOM_CAPSULE, GEOM_BOX])):
            raise InputError(f"{robot.mjcf_path}: unsupported collision shape type")
        pairs = robot.self_collision_pairs().astype(np.int32)

        def arr(x, dtype):
            return wp.array(np.ascontiguousarray(x), dtype=dtype, device=dev)

        f = np_float
        return cls(
            robot=robot,
            device=dev,
            body_count=robot.body_count,
            joint_count=robot.joint_count,
            shape_count=robot.shape_count,
            pair_count=int(pairs.shape[0]),
            body_parent=arr(robot.body_parent.astype(np.int32), wp.int32),
            body_pos=arr(robot.body_pos.astype(f), wp.vec3),
            body_quat=arr(wxyz_to_xyzw(robot.body_quat).astype(f), wp.quat),
            joint_body=arr(robot.joint_body.astype(np.int32), wp.int32),
            joint_axis=arr(robot.joint_axis.astype(f), wp.vec3),
            joint_anchor=arr(robot.joint_pos.astype(f), wp.vec3),
            joint_lower=arr(robot.joint_range[:, 0].astype(f), wp.float32),
            joint_upper=arr(robot.joint_range[:, 1].astype(f), wp.float32),
            joint_max_speed=arr(robot.actuator_max_speed.astype(f), wp.float32),
            shape_body=arr(robot.shape_body.astype(np.int32), wp.int32),
            shape_pos=arr(robot.shape_pos.astype(f), wp.vec3),
            shape_quat=arr(wxyz_to_xyzw(robot.shape_quat).astype(f), wp.quat),
            shape_type=arr(robot.shape_type.astype(np.int32), wp.int32),
            shape_size=arr(size.astype(f), wp.vec3),
            shape_radius=arr(radius.astype(f), wp.float32),
            pair_shape=arr(pairs.reshape(-1, 2), wp.vec2i),
        )


_MODELS: dict[tuple[int, str], tuple[RobotDescription, KinematicsModel]] = {}


def kinematics_model(robot: RobotDescription | KinematicsModel | None = None, device="cpu") -> KinematicsModel:
    """The :class:`KinematicsModel` of ``robot`` (default: the shipped biped) on ``device``, cached."""
    if isinstance(robot, KinematicsModel):
        return robot
    robot = robot if robot is not None else load_robot()
    dev = resolve_device(device)
    key = (id(robot), str(dev))
    hit = _MODELS.get(key)
    if hit is None or hit[0] is not robot:
        hit = (robot, KinematicsModel.from_robot(robot, dev))
        _MODELS[key] = hit
    return hit[1]


@wp.kernel
def forward_kinematics_kernel(
    # Model:
    joint_body: wp.array(dtype=wp.int32),
    body_parent: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    joint_q_in: wp.array2d(dtype=wp.float32),
    # State out:
    body_tf_out: wp.array2d(dtype=wp.transform),
):
    worldid = wp.tid()
    body_tf_out[worldid, 0] = wp.transform(root_pos_in[worldid], wp.normalize(root_quat_in[worldid]))
    # Joints are in tree order, so a parent's frame is written before its children read it.
    for jointid in range(joint_body.shape[0]):
        bodyid = joint_body[jointid]
        parent_tf = body_tf_out[worldid, body_parent[bodyid]]
        body_tf_out[worldid, bodyid] = hinge_body_transform(
            parent_tf,
            body_pos[bodyid],
            body_quat[bodyid],
            joint_axis[jointid],
            joint_anchor[jointid],
            joint_q_in[worldid, jointid],
        )


@wp.kernel
def shape_transforms_kernel(
    # Model:
    shape_body: wp.array(dtype=wp.int32),
    shape_pos: wp.array(dtype=wp.vec3),
    shape_quat: wp.array(dtype=wp.quat),
    # State in:
    body_tf_in: wp.array2d(dtype=wp.transform),
    # State out:
    shape_tf_out: wp.array2d(dtype=wp.transform),
):
    worldid, shapeid = wp.tid()
    shape_tf_out[worldid, shapeid] = shape_world_transform(
        body_tf_in[worldid, shape_body[shapeid]], shape_pos[shapeid], shape_quat[shapeid]
    )


def forward_kinematics_warp(
    model: KinematicsModel,
    root_pos: wp.array,
    root_quat: wp.array,
    joint_q: wp.array,
    body_tf_out: wp.array,
) -> wp.array:
    """Launch FK on device arrays, no host round trip.

    Args:
        root_pos: (N,) vec3 [m]; root_quat: (N,) quat (x, y, z, w); joint_q: (N, joint_count) [rad].
        body_tf_out: preallocated (N, body_count) transform array, written in place and returned.
    """
    n = root_pos.shape[0]
    launch(
        forward_kinematics_kernel,
        dim=n,
        inputs=[
            model.joint_body,
            model.body_parent,
            model.body_pos,
            model.body_quat,
            model.joint_axis,
            model.joint_anchor,
            root_pos,
            root_quat,
            joint_q,
        ],
        outputs=[body_tf_out],
        device=model.device,
    )
    return body_tf_out


def shape_transforms_warp(model: KinematicsModel, body_tf: wp.array, shape_tf_out: wp.array) -> wp.array:
    """Collision-shape world frames (N, shape_count) from body frames (N, body_count), in place."""
    launch(
        shape_transforms_kernel,
        dim=(body_tf.shape[0], model.shape_count),
        inputs=[model.shape_body, model.shape_pos, model.shape_quat, body_tf],
        outputs=[shape_tf_out],
        device=model.device,
    )
    return shape_tf_out


def state_arrays(
    model: KinematicsModel, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray
) -> tuple[wp.array, wp.array, wp.array]:
    """Numpy poses (root_pos (N,3), root_quat (N,4) wxyz, joint_pos (N,J)) -> device arrays."""
    rp = as_batch(root_pos, 3, "root_pos")
    rq = as_batch(root_quat, 4, "root_quat")
    jq = as_batch(joint_pos, model.joint_count, "joint_pos")
    if not (rp.shape[0] == rq.shape[0] == jq.shape[0]):
        raise InputError(f"poses: batch sizes differ ({rp.shape[0]}, {rq.shape[0]}, {jq.shape[0]})")
    dev = model.device
    return (
        wp.array(rp.astype(np_float), dtype=wp.vec3, device=dev),
        wp.array(wxyz_to_xyzw(rq).astype(np_float), dtype=wp.quat, device=dev),
        wp.array(np.ascontiguousarray(jq, dtype=np_float), dtype=wp.float32, device=dev),
    )


def forward_kinematics_batch(
    model_or_robot: KinematicsModel | RobotDescription | None,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    joint_pos: np.ndarray,
    device: str | None = "cpu",
) -> tuple[np.ndarray, np.ndarray]:
    """Body world frames for N poses.

    Args:
        root_pos: (N, 3) [m]; root_quat: (N, 4) (w, x, y, z); joint_pos: (N, joint_count) [rad].

    Returns:
        body_pos (N, body_count, 3) [m] and body_quat (N, body_count, 4) (w, x, y, z), float32.
    """
    model = kinematics_model(model_or_robot, device)
    rp, rq, jq = state_arrays(model, root_pos, root_quat, joint_pos)
    out = wp.empty((rp.shape[0], model.body_count), dtype=wp.transform, device=model.device)
    forward_kinematics_warp(model, rp, rq, jq, out)
    return transforms_to_numpy(out.numpy())
