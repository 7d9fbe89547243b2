"""Motion checks on hand-made motions: each kind of violation is flagged, a clean stance is not."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import warp_devices

from robotmdm.kernels.motion_checks import check_motion, check_motions
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, ROOT_HEIGHT, ROOT_VEL_XY

FPS = 30.0


def standing(robot, n=60):
    f = np.zeros((n, FEATURE_DIM), dtype=np.float32)
    f[:, ROOT_HEIGHT] = robot.default_root_pos[2]
    f[:, JOINT_POS] = robot.default_joint_pos
    return f


def joint_col(robot, name, block=JOINT_POS):
    return block.start + robot.joint_names.index(name)


@pytest.mark.parametrize("device", warp_devices())
def test_standing_still_is_clean(robot, device):
    out = check_motion(robot, standing(robot), FPS, device=device)
    s = out["summary"]
    for key in ("frac_joint_limit", "frac_joint_speed", "frac_self_collision", "frac_penetrating", "frac_floating"):
        assert s[key] == 0.0, key
    assert s["max_penetration"] < 1e-5 and s["max_floating"] < 1e-5
    assert out["foot_contact"].all()
    assert s["mean_foot_skate_speed"] < 1e-5
    assert out["joint_limit_violation"].shape == (60, robot.joint_count)


@pytest.mark.parametrize("device", warp_devices())
def test_each_violation_is_flagged(robot, device):
    clean = standing(robot)
    past_limit = standing(robot)
    past_limit[10:20, joint_col(robot, "left_knee")] = -0.3  # knee range is [0, 2.3]
    fast = standing(robot)
    fast[:, joint_col(robot, "left_elbow", JOINT_VEL)] = 10.0  # arm servos: 4.8 rad/s
    sinking = standing(robot)
    sinking[:, ROOT_HEIGHT] -= np.linspace(0.0, 0.06, len(sinking))
    sliding = standing(robot)
    sliding[:, ROOT_VEL_XY] = [0.5, 0.0]  # the whole body glides forward at 0.5 m/s
    arm_in_chest = standing(robot)
    arm_in_chest[:, joint_col(robot, "left_shoulder_pitch")] = -0.6
    arm_in_chest[:, joint_col(robot, "left_shoulder_roll")] = -1.0
    arm_in_chest[:, joint_col(robot, "left_elbow")] = -1.5
    clips = [clean, past_limit, fast, sinking, sliding, arm_in_chest]
    out = check_motions(robot, clips, FPS, device=device)
    per = out["per_clip"]
    start = out["clip_start"]
    np.testing.assert_array_equal(start, np.arange(len(clips)) * 60)

    assert per["frac_joint_limit"].tolist() == pytest.approx([0, 10 / 60, 0, 0, 0, 1.0])
    knee = robot.joint_names.index("left_knee")
    np.testing.assert_allclose(out["joint_limit_violation"][start[1] + 10, knee], 0.3, atol=1e-6)
    assert per["max_joint_speed_excess"][2] == pytest.approx(10.0 - 4.8, abs=1e-5)
    assert per["frac_joint_speed"].tolist() == [0, 0, 1, 0, 0, 0]
    assert per["max_penetration"][3] == pytest.approx(0.06, abs=1e-4)
    assert per["max_penetration"][[0, 2, 4]].max() < 1e-5  # (the bent-back knee tips the foot)
    assert per["mean_foot_skate_speed"][4] == pytest.approx(0.5, abs=1e-3)
    assert per["mean_foot_skate_speed"][[0, 2, 3]].max() < 1e-5
    assert per["frac_self_collision"].tolist() == [0, 0, 0, 0, 0, 1]
    frames = slice(start[5], start[5] + 60)
    assert out["colliding_bodies"][frames, robot.body_index("left_forearm")].all()

    # The batched result equals the clip-by-clip one.
    single = check_motion(robot, sliding, FPS, device=device)
    np.testing.assert_allclose(single["foot_speed"], out["foot_speed"][start[4] : start[4] + 60], atol=1e-5)
    assert single["summary"]["mean_foot_skate_speed"] == pytest.approx(per["mean_foot_skate_speed"][4], abs=1e-5)


def test_floating_and_bad_input(robot):
    hovering = standing(robot, 10)
    hovering[:, ROOT_HEIGHT] += 0.05
    s = check_motion(robot, hovering, FPS)["summary"]
    assert s["frac_floating"] == 1.0 and s["max_floating"] == pytest.approx(0.05, abs=1e-5)
    assert s["mean_foot_skate_speed"] == 0.0  # no contact, no skating
    with pytest.raises(InputError, match="expected shape"):
        check_motion(robot, np.zeros((5, 10)), FPS)
    with pytest.raises(InputError, match="fps"):
        check_motions(robot, [hovering], fps=-1.0)


@pytest.mark.parametrize("device", warp_devices())
def test_nonfoot_lowest_point_matches_numpy_fk(robot, device):
    from robotmdm.robot.kinematics import forward_kinematics, shape_frames, shape_z_extent
    from robotmdm.robot.motion import states_from_features

    rng = np.random.default_rng(3)
    clip = standing(robot, 40)
    # A squat that sinks into the ground: hips and knees bend, the root goes down 0.3 m.
    bend = np.linspace(0.0, 1.0, 40)[:, None]
    for side in ("left", "right"):
        clip[:, joint_col(robot, f"{side}_hip_pitch")] = -1.2 * bend[:, 0]
        clip[:, joint_col(robot, f"{side}_knee")] = 2.2 * bend[:, 0]
    clip[:, ROOT_HEIGHT] -= 0.3 * bend[:, 0]
    clip[:, JOINT_POS] += rng.normal(0.0, 0.05, (40, robot.joint_count))
    out = check_motion(robot, clip, FPS, device=device)
    st = states_from_features(clip, FPS)
    pos, quat = forward_kinematics(robot, st.root_pos, st.root_quat, st.joint_pos)
    lo, _ = shape_z_extent(robot, *shape_frames(robot, pos, quat))
    nonfoot = ~np.isin(robot.shape_body, robot.foot_bodies)
    np.testing.assert_allclose(out["nonfoot_lowest_point"], lo[:, nonfoot].min(-1), atol=1e-5)
    np.testing.assert_allclose(out["lowest_point"], lo.min(-1), atol=1e-5)
    low = out["nonfoot_lowest_point"]
    assert low[0] > 0.02 and low[-1] < 0.0  # standing: the shanks clear the ground; the sunk squat: they dig in
