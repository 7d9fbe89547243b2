"""The robot description: MuJoCo and Newton load the same MJCF; mass, height and stance."""

import numpy as np
import pytest

from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.info import standing_height
from robotmdm.robot.kinematics import forward_kinematics, shape_frames, shape_z_extent


def test_counts_and_names(robot):
    assert robot.joint_count == 20
    assert len(robot.lower_body_dofs) == 10 and len(robot.upper_body_dofs) == 10
    for side in ("left", "right"):
        for j in ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch"):
            assert f"{side}_{j}" in robot.joint_names
        for j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow"):
            assert f"{side}_{j}" in robot.joint_names
    assert "neck_pitch" in robot.joint_names and "head_yaw" in robot.joint_names
    assert set(robot.shape_body.tolist()) == set(range(robot.body_count))


def test_mass_and_height(robot):
    assert robot.total_mass == pytest.approx(16.2, rel=0.01)
    assert standing_height(robot) == pytest.approx(0.84, abs=0.02)


def test_actuators_match_design(robot):
    legs, arms = robot.lower_body_dofs, robot.upper_body_dofs
    np.testing.assert_allclose(robot.actuator_torque_limit[legs], 33.5)
    np.testing.assert_allclose(robot.actuator_max_speed[legs], 21.0)
    np.testing.assert_allclose(robot.actuator_torque_limit[arms], 7.0)
    np.testing.assert_allclose(robot.actuator_max_speed[arms], 4.8)
    assert np.all(robot.joint_range[:, 0] < robot.joint_range[:, 1])
    assert np.all(robot.joint_armature > 0) and np.all(robot.joint_damping > 0)


def test_default_pose_feet_flat_on_ground(robot):
    body_pos, body_quat = forward_kinematics(
        robot, robot.default_root_pos, robot.default_root_quat, robot.default_joint_pos
    )
    sp, sq = shape_frames(robot, body_pos, body_quat)
    lo, _ = shape_z_extent(robot, sp, sq)
    feet = [robot.shape_names.index("left_foot"), robot.shape_names.index("right_foot")]
    np.testing.assert_allclose(lo[feet], 0.0, atol=1e-9)
    others = np.delete(lo, feet)
    assert others.min() > 0.03  # nothing else touches the ground
    # Flat: the sole's normal is vertical.
    for f in robot.foot_bodies:
        np.testing.assert_allclose(np.abs(body_quat[f]), [1, 0, 0, 0], atol=1e-9)


def test_mujoco_loads_and_stands_on_both_feet(robot):
    import mujoco

    m = robot.mujoco_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    touching = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, d.contact[i].geom2) for i in range(d.ncon)}
    assert touching == {"left_foot", "right_foot"}
    assert m.body_mass.sum() == pytest.approx(robot.total_mass)


def test_newton_loads_same_mjcf(robot):
    import newton
    import warp as wp

    wp.config.quiet = True
    builder = newton.ModelBuilder()
    builder.add_mjcf(str(robot.mjcf_path))
    model = builder.finalize(device="cpu")
    assert model.body_count == robot.body_count
    assert model.joint_dof_count == 6 + robot.joint_count
    assert float(model.body_mass.numpy().sum()) == pytest.approx(robot.total_mass, rel=1e-5)


def test_allowed_pairs_include_parent_child(robot):
    for b in range(1, robot.body_count):
        p = int(robot.body_parent[b])
        assert (min(p, b), max(p, b)) in robot.allowed_body_pairs
    left_foot, right_foot = robot.foot_bodies
    assert (int(left_foot), int(right_foot)) not in robot.allowed_body_pairs


def test_bad_mjcf_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body><geom size='0.1'/></worldbody></mujoco>")
    with pytest.raises(InputError, match="bad.xml"):
        load_robot(bad)
    with pytest.raises(InputError, match="not found"):
        load_robot(tmp_path / "missing.xml")


def test_shape_subset_equals_the_full_set(robot):
    """shape_frames / shape_z_extent of a subset of shapes are the full set's rows for it (sole_heights asks for the
    feet only), on random poses."""
    rng = np.random.default_rng(0)
    n = 16
    root_pos = rng.normal(0.0, 0.1, (n, 3)) + [0.0, 0.0, 0.5]
    root_quat = rng.normal(size=(n, 4))
    root_quat /= np.linalg.norm(root_quat, axis=1, keepdims=True)
    q = rng.uniform(robot.joint_range[:, 0], robot.joint_range[:, 1], (n, robot.joint_count))
    bp, bq = forward_kinematics(robot, root_pos, root_quat, q)
    sp, sq = shape_frames(robot, bp, bq)
    lo, hi = shape_z_extent(robot, sp, sq)
    subset = np.array([robot.shape_count - 1, 0, 3])
    sp_s, sq_s = shape_frames(robot, bp, bq, subset)
    np.testing.assert_array_equal(sp_s, sp[:, subset])
    np.testing.assert_array_equal(sq_s, sq[:, subset])
    lo_s, hi_s = shape_z_extent(robot, sp_s, sq_s, subset)
    np.testing.assert_array_equal(lo_s, lo[:, subset])
    np.testing.assert_array_equal(hi_s, hi[:, subset])
