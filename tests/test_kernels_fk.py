"""Warp forward kinematics against MuJoCo's mj_kinematics and the numpy reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import warp_devices

from robotmdm.kernels.fk import (
    forward_kinematics_batch,
    forward_kinematics_warp,
    kinematics_model,
    shape_transforms_warp,
    state_arrays,
)
from robotmdm.kernels.warp_util import transforms_to_numpy, wxyz_to_xyzw, xyzw_to_wxyz
from robotmdm.robot.kinematics import forward_kinematics, shape_frames
from robotmdm.robot.rotations import quat_normalize


def random_poses(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    root_pos = rng.uniform([-2.0, -2.0, 0.2], [2.0, 2.0, 1.0], size=(n, 3))
    root_quat = quat_normalize(rng.normal(size=(n, 4)))
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    joint_pos = rng.uniform(lo, hi, size=(n, robot.joint_count))
    return root_pos, root_quat, joint_pos


def quat_close(a, b):
    """Max error between quaternion sets up to sign (q and -q are the same rotation)."""
    s = np.sign(np.sum(a * b, axis=-1, keepdims=True))
    return float(np.abs(a - s * b).max())


def test_quat_layout_round_trip():
    q = np.random.default_rng(1).normal(size=(5, 4))
    np.testing.assert_array_equal(xyzw_to_wxyz(wxyz_to_xyzw(q)), q)
    np.testing.assert_array_equal(wxyz_to_xyzw(q)[:, 3], q[:, 0])


@pytest.mark.parametrize("device", warp_devices())
def test_fk_matches_mujoco(robot, device):
    import mujoco

    n = 64
    root_pos, root_quat, joint_pos = random_poses(robot, n)
    body_pos, body_quat = forward_kinematics_batch(robot, root_pos, root_quat, joint_pos, device=device)
    assert body_pos.shape == (n, robot.body_count, 3) and body_quat.shape == (n, robot.body_count, 4)

    m = robot.mujoco_model()
    d = mujoco.MjData(m)
    ref_pos = np.zeros_like(body_pos, dtype=np.float64)
    ref_quat = np.zeros_like(body_quat, dtype=np.float64)
    for i in range(n):
        d.qpos[:] = np.concatenate([root_pos[i], root_quat[i], joint_pos[i]])
        mujoco.mj_kinematics(m, d)
        ref_pos[i] = d.xpos[1:]
        ref_quat[i] = d.xquat[1:]
    assert np.abs(body_pos - ref_pos).max() < 1e-5
    assert quat_close(body_quat, ref_quat) < 1e-5


@pytest.mark.parametrize("device", warp_devices())
def test_fk_general_frames_match_numpy(robot, device):
    """Non-identity body rotations and non-zero hinge anchors (the shipped MJCF has neither)."""
    rng = np.random.default_rng(3)
    twisted = dataclasses.replace(
        robot,
        body_quat=quat_normalize(rng.normal(size=robot.body_quat.shape)),
        joint_pos=rng.uniform(-0.05, 0.05, size=robot.joint_pos.shape),
    )
    root_pos, root_quat, joint_pos = random_poses(robot, 16, seed=4)
    body_pos, body_quat = forward_kinematics_batch(twisted, root_pos, root_quat, joint_pos, device=device)
    ref_pos, ref_quat = forward_kinematics(twisted, root_pos, root_quat, joint_pos)
    assert np.abs(body_pos - ref_pos).max() < 1e-5
    assert quat_close(body_quat, ref_quat) < 1e-5


@pytest.mark.parametrize("device", warp_devices())
def test_warp_level_api_and_shape_frames(robot, device):
    import warp as wp

    model = kinematics_model(robot, device)
    root_pos, root_quat, joint_pos = random_poses(robot, 8, seed=5)
    rp, rq, jq = state_arrays(model, root_pos, root_quat, joint_pos)
    body_tf = wp.zeros((8, model.body_count), dtype=wp.transform, device=model.device)
    shape_tf = wp.zeros((8, model.shape_count), dtype=wp.transform, device=model.device)
    forward_kinematics_warp(model, rp, rq, jq, body_tf)
    shape_transforms_warp(model, body_tf, shape_tf)
    sp, sq = transforms_to_numpy(shape_tf.numpy())
    bp, bq = forward_kinematics(robot, root_pos, root_quat, joint_pos)
    ref_sp, ref_sq = shape_frames(robot, bp, bq)
    assert np.abs(sp - ref_sp).max() < 1e-5
    assert quat_close(sq, ref_sq) < 1e-5


def test_bad_shapes_raise(robot):
    from robotmdm.robot.errors import InputError

    with pytest.raises(InputError, match="joint_pos"):
        forward_kinematics_batch(robot, np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 5)))
