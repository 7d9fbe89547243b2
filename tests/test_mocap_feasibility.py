"""The projection onto the robot's limits (robot/mocap/feasibility.py) and the augmentations
(robot/augment.py): bounds hold, timing is kept, feasible motions pass unchanged, feet stay down."""

from __future__ import annotations

import numpy as np
import pytest

from robotmdm.robot.augment import AugmentConfig, augment_clips
from robotmdm.robot.clip import Clip
from robotmdm.robot.description import load_robot
from robotmdm.robot.mocap.feasibility import (
    FeasibilityConfig,
    joint_inertia_diagonal,
    joint_limits,
    motion_feasibility,
    project_motion,
    project_trajectories,
    smoothing_weight,
    sole_heights,
)
from robotmdm.robot.mocap.synthetic import robot_source
from robotmdm.robot.motion import MotionStates, features_from_states, joint_velocities, states_from_features

FPS = 30.0


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_projection_meets_every_bound_and_is_the_closest(robot):
    rng = np.random.default_rng(0)
    t = np.arange(150) / FPS
    # a 3 Hz, 1.2 rad sine (22 rad/s peak) plus noise: far over the arm servos' 4.8 rad/s
    x = 1.2 * np.sin(2 * np.pi * 3.0 * t)[:, None] + 0.05 * rng.standard_normal((150, 3))
    lo, hi = np.array([-0.5, -2.0, -2.0]), np.array([0.5, 2.0, 2.0])
    vmax, amax = np.array([4.0, 4.0, 21.0]), np.array([100.0, 100.0, 1e4])
    y = project_trajectories(x, FPS, lo, hi, vmax, amax, iterations=2000)
    assert np.all(y >= lo - 1e-9) and np.all(y <= hi + 1e-9)
    assert np.all(np.abs(np.diff(y, axis=0)) * FPS <= vmax * 1.002)
    assert np.all(np.abs(np.diff(y, 2, axis=0)) * FPS**2 <= amax * 1.002)
    # optimality of the L2 projection onto a convex set C: <x - y, z - y> <= 0 for every z in C;
    # C holds 0 (inside every box), hence 0.5 y, and a slow small sine
    slow = 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(3)
    for z in (np.zeros_like(y), 0.5 * y, slow):
        assert np.sum((x - y) * (z - y)) <= 1e-3 * np.sum((x - y) ** 2)
    assert np.sum((x - y) ** 2) > 1.0  # the bounds were active


def test_smoothing_keeps_timing_and_passes_slow_motion():
    t = np.arange(300) / FPS
    slow = np.sin(2 * np.pi * 0.5 * t)[:, None]
    lam = smoothing_weight(6.0, FPS)
    y = project_trajectories(slow, FPS, smooth=lam)
    assert np.abs(y - slow).max() < 5e-3  # 0.5 Hz passes a 6 Hz cut-off
    fast = slow + 0.2 * np.sin(2 * np.pi * 12.0 * t)[:, None]
    y = project_trajectories(fast, FPS, smooth=lam)
    inner = slice(20, -20)
    assert np.abs(y - slow)[inner].max() < 0.06  # 12 Hz is damped
    lags = range(-5, 6)
    corr = [np.dot(np.roll(y[inner, 0], k), slow[inner, 0]) for k in lags]
    assert list(lags)[int(np.argmax(corr))] == 0  # zero phase: no time shift


def test_acceleration_bound_comes_from_torque_and_inertia(robot):
    m = joint_inertia_diagonal(robot)
    assert np.all(m > 0)
    names = list(robot.joint_names)
    # the hip pitch moves the whole leg, the ankle only the foot
    assert m[names.index("left_hip_pitch")] > 10 * m[names.index("left_ankle_pitch")]
    lim = joint_limits(robot, FeasibilityConfig())
    np.testing.assert_allclose(lim["vmax"], 0.85 * robot.actuator_max_speed)
    assert np.all(lim["amax"] > 0) and np.all(lim["lo"] < lim["hi"])


def test_feasible_motion_is_nearly_unchanged_and_grounded(robot):
    src = robot_source(150, seed=1, amplitude=0.2)
    q = src["joint_pos"]
    st, rep = project_motion(src["root_pos"], src["root_quat"], q, None, FPS, robot)
    assert rep["frames_range_clipped"] == 0
    assert np.degrees(np.abs(st.joint_pos - q).max()) < 3.0
    assert rep["sole_min_after_m"] >= -1e-6


def test_infeasible_arm_speed_is_projected_and_feet_are_put_down(robot):
    src = robot_source(150, seed=2, amplitude=0.2)
    q = src["joint_pos"].copy()
    t = np.arange(150) / FPS
    arm = list(robot.joint_names).index("left_elbow")
    q[:, arm] = -1.2 + 1.0 * np.sin(2 * np.pi * 2.5 * t)  # 15.7 rad/s peak
    pos = src["root_pos"].copy()
    pos[:, 2] += 0.03  # floating 3 cm
    contacts = np.ones((150, 2), dtype=bool)
    before = motion_feasibility(
        features_from_states(MotionStates(pos, src["root_quat"], q, joint_velocities(q, FPS), FPS)), FPS
    )
    assert before["peak_speed_arm_frac"] > 3.0
    st, rep = project_motion(pos, src["root_quat"], q, contacts, FPS, robot)
    after = motion_feasibility(features_from_states(st), FPS)
    assert after["peak_speed_arm_frac"] <= 0.86 and after["frames_over_speed"] == 0
    soles = sole_heights(robot, st.root_pos, st.root_quat, st.joint_pos)
    assert np.abs(soles.min(axis=1)).max() < 2e-3  # the lower foot is on the ground in every frame
    assert rep["frames_changed_1deg"] > 0


def _clip(robot, seed: int) -> Clip:
    src = robot_source(120, seed=seed, amplitude=0.15)
    q = src["joint_pos"]
    feats = features_from_states(MotionStates(src["root_pos"], src["root_quat"], q, joint_velocities(q, FPS), FPS))
    return Clip(feats, ["a person moves"], "train", {"clip_id": f"c{seed}", "family": "test"}, FPS)


def test_augmentations_are_seeded_feasible_and_grounded(robot):
    clips = [_clip(robot, 3), _clip(robot, 4)]
    cfg = AugmentConfig(copies=2, seed=7, crouch_rad=(0.4, 0.5), tilt_pitch_deg=(8.0, 10.0), mirror_prob=0.0)
    a = augment_clips(clips, cfg)
    b = augment_clips(clips, cfg)
    assert [c.meta["clip_id"] for c in a] == ["c3_aug0", "c3_aug1", "c4_aug0", "c4_aug1"]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.features, y.features)
    for c in a:
        src = clips[0] if c.meta["augmented_from"] == "c3" else clips[1]
        m, m0 = motion_feasibility(c.features, FPS), motion_feasibility(src.features, FPS)
        assert m["frames_over_speed"] == 0 and m["frames_out_of_range"] == 0
        assert m["root_height_median_m"] < m0["root_height_median_m"] - 0.01  # crouched
        assert m["root_tilt_median_deg"] > 5.0  # leaning forward
        p = c.meta["augment"]
        assert abs(c.n_frames - src.n_frames / p["speed"]) < 0.2 * src.n_frames  # time-warped
        st = states_from_features(c.features, FPS)
        soles = sole_heights(robot, st.root_pos, st.root_quat, st.joint_pos)
        assert soles.min() > -2e-3 and np.median(soles.min(axis=1)) < 5e-3  # on the ground, not below
    defective = Clip(clips[0].features, ["x"], "train", {"clip_id": "d", "defects": ["too_fast"]}, FPS)
    assert augment_clips([defective], cfg) == []


def test_hull_distance_and_standing_balance(robot):
    from robotmdm.robot.mocap.feasibility import balance_report, hull_distance

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.5, 0.5]])
    assert hull_distance(square, np.array([0.5, 0.5])) == pytest.approx(-0.5)
    assert hull_distance(square, np.array([0.9, 0.5])) == pytest.approx(-0.1)
    assert hull_distance(square, np.array([2.0, 0.5])) == pytest.approx(1.0)
    assert hull_distance(square[:2], np.array([0.0, 0.0])) == float("inf")  # a line is no support
    n = 30
    q = np.tile(robot.default_joint_pos, (n, 1))
    pos = np.tile(robot.default_root_pos, (n, 1))
    quat = np.tile(robot.default_root_quat, (n, 1))
    soles = sole_heights(robot, pos, quat, q)
    pos[:, 2] -= soles.min()
    standing = balance_report(MotionStates(pos, quat, q, np.zeros_like(q), FPS), robot)
    assert standing["zmp_outside_frac"] == 0.0 and standing["com_outside_frac"] == 0.0
    # Swaying the whole robot sideways at 2 Hz, 3 cm: the CoM stays over the feet (|y| <= 10.5 cm),
    # the ZMP c - z / g c'' swings 3 cm * (1 + z w^2 / g), about 20 cm for z near 0.4 m: outside
    # in most frames.
    t = np.arange(n * 2) / FPS
    sway = np.tile(pos[:1], (len(t), 1))
    sway[:, 1] += 0.03 * np.sin(2 * np.pi * 2.0 * t)
    moving = MotionStates(
        sway, np.tile(quat[:1], (len(t), 1)), np.tile(q[:1], (len(t), 1)), np.zeros((len(t), 20)), FPS
    )
    r = balance_report(moving, robot)
    assert r["com_outside_frac"] == 0.0 and r["zmp_outside_frac"] > 0.3, r


def test_rebalance_moves_the_body_not_the_feet(robot):
    from robotmdm.robot.mocap.keypoints import KP
    from robotmdm.robot.mocap.retarget import RetargetResult, rebalance, robot_keypoints_np

    src = robot_source(90, seed=5, amplitude=0.15)
    q = src["joint_pos"].copy()
    names = list(robot.joint_names)
    for side in ("left", "right"):  # lean the whole body back over the heels: CoM behind the feet
        q[:, names.index(f"{side}_ankle_pitch")] = 0.45
        q[:, names.index(f"{side}_hip_roll")] = 0.0
    pos = src["root_pos"].copy()
    pos[:, 2] -= sole_heights(robot, pos, src["root_quat"], q).min(axis=1)
    feats = features_from_states(MotionStates(pos, src["root_quat"], q, joint_velocities(q, FPS), FPS))
    r = RetargetResult(feats, pos, src["root_quat"], q, np.ones((90, 2), dtype=bool), {})
    new, rep = rebalance(r, robot)
    assert rep["com_outside_frac_before"] > 0.5, rep
    assert rep["com_outside_frac_after"] < rep["com_outside_frac_before"] - 0.3, rep
    k0 = robot_keypoints_np(robot, r.root_pos, r.root_quat, r.joint_pos)
    k1 = robot_keypoints_np(robot, new.root_pos, new.root_quat, new.joint_pos)
    feet = [KP[n] for n in ("left_ankle", "right_ankle", "left_toe", "right_toe")]
    assert np.abs(k1[:, feet, :2] - k0[:, feet, :2]).max() < 0.02


def test_swing_bump_lifts_only_swing_phases():
    from robotmdm.robot.augment import swing_bump

    swing = np.zeros(40, dtype=bool)
    swing[5:15] = True  # a 10-frame swing
    swing[20:22] = True  # a 2-frame flicker: below min_frames
    b = swing_bump(swing, min_frames=4)
    assert np.all(b[~swing] == 0) and np.all(b[20:22] == 0)
    assert np.all(b[5:15] > 0) and b.max() <= 1.0 and np.argmax(b) in (9, 10)
    np.testing.assert_allclose(b[5:15], b[5:15][::-1], atol=1e-12)  # symmetric over the phase


def _only(**draws) -> AugmentConfig:
    """An AugmentConfig whose every draw is degenerate (no warp, tilt, ..., mirror, projection) but ``draws``."""
    base = dict(
        speed=(1.0, 1.0), warp_amplitude=0.0, tilt_pitch_deg=(0.0, 0.0), tilt_roll_deg=0.0, crouch_rad=(0.0, 0.0),
        toe_out_rad=(0.0, 0.0), shoulder_pitch_rad=0.0, shoulder_roll_rad=0.0, elbow_rad=0.0,
        neck_pitch_rad=(0.0, 0.0), step_height_rad=(0.0, 0.0), mirror_prob=0.0, project=False,
    )  # fmt: skip
    return AugmentConfig(**(base | draws))


def test_higher_step_raises_the_swing_foot_and_keeps_the_stance(robot):
    """Only the step-height augmentation (every other draw degenerate, no warp, no projection): joints
    of frames with both feet down are untouched, the swing sole rises at mid-swing by about
    2 l (1 - cos h), and the foot keeps its pitch (hip + knee + ankle changes sum to zero)."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.motion import JOINT_POS

    walk = generate_clip("walk_forward", np.random.default_rng(3), LibraryConfig(min_duration=4.0, max_duration=4.0))
    feats = walk.solved.features
    cfg = _only(step_height_rad=(0.5, 0.5))
    out, p = augment_features(feats, FPS, np.random.default_rng(0), cfg, robot)
    assert p["step_height_rad"] == 0.5 and out.shape == feats.shape
    s0, s1 = states_from_features(feats, FPS), states_from_features(out, FPS)
    sole0 = sole_heights(robot, s0.root_pos, s0.root_quat, s0.joint_pos)
    sole1 = sole_heights(robot, s1.root_pos, s1.root_quat, s1.joint_pos)
    down = sole0 <= cfg.contact_height  # (n, 2) the source's contacts
    both = down.all(axis=1)
    assert both.sum() > 5 and (~down).any()
    np.testing.assert_allclose(out[both][:, JOINT_POS], feats[both][:, JOINT_POS], atol=1e-6)
    names = list(robot.joint_names)
    for k, side in enumerate(("left", "right")):
        dq = out[:, JOINT_POS] - feats[:, JOINT_POS]
        chain = [names.index(f"{side}_{n}") for n in ("hip_pitch", "knee", "ankle_pitch")]
        np.testing.assert_allclose(dq[:, chain].sum(axis=1), 0.0, atol=1e-6)  # foot pitch kept
        rise = sole1[:, k] - sole0[:, k]
        assert rise.min() > -1e-3  # no foot goes lower
        # Mid-swing of the longest swing phase of this foot: the bump is near 1 there.
        d = np.diff(np.concatenate([[0], (~down[:, k]).astype(np.int8), [0]]))
        a, b = max(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)), key=lambda r: r[1] - r[0])
        assert rise[(a + b) // 2] > 0.02, (side, rise[a:b])


def test_pelvis_twist_turns_the_body_over_the_planted_feet(robot):
    """The twist augmentation alone (every other draw degenerate, no warp, no projection): the root's heading moves by
    psi_off (peak as drawn, yaw rates far above the library's), both hip yaws by -psi_off, the planted feet slide
    hardly more than in the source, and the twist's own stream leaves every other draw of a copy as it was."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.motion import JOINT_POS, heading_decompose
    from robotmdm.robot.plant_feet import foot_slide

    walk = generate_clip("walk_forward", np.random.default_rng(3), LibraryConfig(min_duration=4.0, max_duration=4.0))
    feats = walk.solved.features
    out, p = augment_features(feats, FPS, np.random.default_rng(0), _only(twist_deg=25.0), robot)
    same, p0 = augment_features(feats, FPS, np.random.default_rng(0), _only(), robot)
    np.testing.assert_allclose(same, feats, atol=1e-5)  # off by default: nothing changes
    assert "twist_peak_deg" not in p0 and 0.0 < p["twist_peak_deg"] <= 25.0
    s0, s1 = states_from_features(feats, FPS), states_from_features(out, FPS)
    psi0, psi1 = (np.unwrap(heading_decompose(s.root_quat)[0]) for s in (s0, s1))
    twist = psi1 - psi0
    assert abs(np.degrees(np.abs(twist).max()) - p["twist_peak_deg"]) < 0.5
    names = list(robot.joint_names)
    for side in ("left", "right"):
        hy = names.index(f"{side}_hip_yaw")
        np.testing.assert_allclose(out[:, JOINT_POS][:, hy] - feats[:, JOINT_POS][:, hy], -twist, atol=2e-3)
    assert np.percentile(np.abs(np.diff(psi1)) * FPS, 95) > 1.0 > np.percentile(np.abs(np.diff(psi0)) * FPS, 95)
    assert foot_slide(out, FPS)["planted_speed_mps"] < foot_slide(feats, FPS)["planted_speed_mps"] + 0.01
    # With every default draw on, the twist changes none of the other parameters a copy draws.
    _, q_on = augment_features(feats, FPS, np.random.default_rng(5), AugmentConfig(twist_deg=25.0), robot)
    _, q_off = augment_features(feats, FPS, np.random.default_rng(5), AugmentConfig(), robot)
    assert {k: v for k, v in q_on.items() if k != "twist_peak_deg"} == q_off


def test_turn_while_stepping_keeps_the_planted_feet_heading(robot):
    """The turn augmentation alone (every other draw degenerate, no warp, no projection): the heading gains the
    drawn total only while one foot is down, each planted foot keeps its heading in the world over its stance (the
    pelvis turns over it at yaw rates far above the library's), the hip yaws stay in range, the planted feet slide
    hardly more than in the source, and the turn's own stream leaves every other draw of a copy as it was."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.motion import JOINT_POS, heading_decompose, runs_of
    from robotmdm.robot.plant_feet import foot_slide

    walk = generate_clip("walk_forward", np.random.default_rng(3), LibraryConfig(min_duration=6.0, max_duration=6.0))
    feats = walk.solved.features
    out, p = augment_features(feats, FPS, np.random.default_rng(2), _only(turn_deg=180.0), robot)
    assert 45.0 < abs(p["turn_deg"]) <= 180.0, p
    s0, s1 = states_from_features(feats, FPS), states_from_features(out, FPS)
    psi0, psi1 = (np.unwrap(heading_decompose(s.root_quat)[0]) for s in (s0, s1))
    turn = psi1 - psi0
    assert abs(np.degrees(turn[-1]) - p["turn_deg"]) < 0.5 and abs(turn[0]) < 1e-6
    on = sole_heights(robot, s0.root_pos, s0.root_quat, s0.joint_pos) <= 0.01  # (n, 2) the source's contacts
    both = on.all(axis=1)
    assert both.sum() > 5 and np.abs(np.diff(turn)[both[1:]]).max() < 1e-6  # no turn with both feet down
    assert np.percentile(np.abs(np.diff(psi1)) * FPS, 95) > 1.5 > 0.1 > np.percentile(np.abs(np.diff(psi0)) * FPS, 95)
    _, bq = forward_kinematics(robot, s1.root_pos, s1.root_quat, s1.joint_pos)
    for k in range(2):
        foot_yaw = np.unwrap(heading_decompose(bq[:, robot.foot_bodies[k]])[0])
        stances = runs_of(on[:, k])
        assert len(stances) >= 3
        assert max(np.ptp(foot_yaw[a:b]) for a, b in stances) < np.deg2rad(0.5)
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    assert (out[:, JOINT_POS] >= lo - 1e-6).all() and (out[:, JOINT_POS] <= hi + 1e-6).all()
    assert foot_slide(out, FPS)["planted_speed_mps"] < foot_slide(feats, FPS)["planted_speed_mps"] + 0.01
    same, p0 = augment_features(feats, FPS, np.random.default_rng(2), _only(), robot)
    np.testing.assert_allclose(same, feats, atol=1e-5)  # off by default: nothing changes
    assert "turn_deg" not in p0
    # A standing clip (no single-support frame) gets no turn.
    stand = generate_clip("stand_idle", np.random.default_rng(0), LibraryConfig(min_duration=3.0, max_duration=3.0))
    _, ps = augment_features(stand.solved.features, FPS, np.random.default_rng(0), _only(turn_deg=180.0), robot)
    assert "turn_deg" not in ps
    # With every default draw on (the twist too), the turn changes none of the other parameters a copy draws.
    _, q_on = augment_features(feats, FPS, np.random.default_rng(5), AugmentConfig(twist_deg=25, turn_deg=90), robot)
    _, q_off = augment_features(feats, FPS, np.random.default_rng(5), AugmentConfig(twist_deg=25), robot)
    assert {k: v for k, v in q_on.items() if k != "turn_deg"} == q_off


def test_turn_pivot_turns_the_planted_foot_by_its_share(robot):
    """With --turn-pivot, a share p of each stance's turn pivots the planted foot about its ankle: over every stance
    the foot's heading moves by p times the pelvis's turn, and its position stays planted."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.motion import heading_decompose, runs_of
    from robotmdm.robot.plant_feet import foot_slide

    walk = generate_clip("walk_forward", np.random.default_rng(3), LibraryConfig(min_duration=6.0, max_duration=6.0))
    feats = walk.solved.features
    out, p = augment_features(feats, FPS, np.random.default_rng(2), _only(turn_deg=180.0, turn_pivot=1.0), robot)
    share = p["turn_pivot"]
    assert 0.0 < share <= 1.0 and abs(p["turn_deg"]) > 45.0, p
    s0, s1 = states_from_features(feats, FPS), states_from_features(out, FPS)
    on = sole_heights(robot, s0.root_pos, s0.root_quat, s0.joint_pos) <= 0.01
    psi = np.unwrap(heading_decompose(s1.root_quat)[0]) - np.unwrap(heading_decompose(s0.root_quat)[0])
    _, bq = forward_kinematics(robot, s1.root_pos, s1.root_quat, s1.joint_pos)
    pivots = 0
    for k in range(2):
        foot_yaw = np.unwrap(heading_decompose(bq[:, robot.foot_bodies[k]])[0])
        for a, b in runs_of(on[:, k]):
            turned = psi[b - 1] - psi[a]
            assert abs((foot_yaw[b - 1] - foot_yaw[a]) - share * turned) < np.deg2rad(0.5)
            pivots += abs(share * turned) > np.deg2rad(5.0)
    assert pivots >= 2
    assert foot_slide(out, FPS)["planted_speed_mps"] < foot_slide(feats, FPS)["planted_speed_mps"] + 0.01


def test_bend_keeps_the_root_within_bend_deg_of_upright(robot):
    """On a clip that leans already (a 42-deg bow), the bend is cut so that the root stays within ``bend_deg`` of
    upright (uncut: 119 deg, head down), and a clip that leans ``bend_deg`` already gets none."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.motion import root_tilt_deg

    bow = generate_clip("bow", np.random.default_rng(0), LibraryConfig(min_duration=6.0, max_duration=6.0))
    feats = bow.solved.features
    own = root_tilt_deg(feats).max()
    assert own > 35.0
    out, p = augment_features(feats, FPS, np.random.default_rng(0), _only(bend_deg=90.0), robot)
    assert 0.0 < p["bend_deg"] < 90.0, p
    assert root_tilt_deg(out).max() <= 90.0 + 0.5
    assert root_tilt_deg(out).max() > own + 10.0  # still bent, as far as the cap allows
    _, p = augment_features(feats, FPS, np.random.default_rng(0), _only(bend_deg=own - 5.0), robot)
    assert "bend_deg" not in p


def test_bends_in_a_row_return_upright_between_and_keep_the_com_over_the_feet(robot):
    """With ``bend_count`` 4 a 12-s stand bends 3-4 times (as many as drawn and as fit), each bend a separate
    excursion of the root's tilt, the first to the drawn peak, the robot's CoM over the feet throughout."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.mocap.feasibility import com_and_support, com_correction
    from robotmdm.robot.motion import root_tilt_deg

    cfg = LibraryConfig(min_duration=12.0, max_duration=12.0)
    stand = generate_clip("stand_idle", np.random.default_rng(1), cfg).solved.features
    counts = []
    for seed in range(4):
        out, p = augment_features(stand, FPS, np.random.default_rng(seed), _only(bend_deg=60.0, bend_count=4), robot)
        tilt = root_tilt_deg(out)
        above = tilt > 0.5 * 0.6 * p["bend_deg"]  # half the shallowest bend's depth
        excursions = int(above[0]) + int(np.sum(above[1:] & ~above[:-1]))
        assert excursions == p["bend_count"], (seed, p)
        assert abs(tilt.max() - p["bend_deg"]) < 3.0 and tilt[0] < 1.0 and tilt[-1] < 1.0
        s1 = states_from_features(out, FPS)
        com, support = com_and_support(robot, s1.root_pos, s1.root_quat, s1.joint_pos)
        assert np.linalg.norm(com_correction(com, support, 0.0), axis=1).max() < 0.005  # [m]
        counts.append(p["bend_count"])
    assert max(counts) >= 3 and min(counts) >= 2


def test_bend_pitches_the_torso_forward_over_the_planted_feet(robot):
    """The bend augmentation alone: a standing clip's root pitches forward by the drawn peak within its window, the
    hips by its negative (and the crouch's half), the feet stay where they were, the robot's CoM stays over them, the
    arms keep their angles, and its own stream leaves every other draw of a copy as it was; a walk (no window of
    double support long enough) gets no bend."""
    from robotmdm.robot.augment import augment_features
    from robotmdm.robot.library import LibraryConfig, generate_clip
    from robotmdm.robot.mocap.feasibility import com_and_support, com_correction
    from robotmdm.robot.motion import JOINT_POS
    from robotmdm.robot.plant_feet import foot_slide

    cfg = LibraryConfig(min_duration=6.0, max_duration=6.0)
    stand = generate_clip("stand_idle", np.random.default_rng(1), cfg).solved.features
    out, p = augment_features(stand, FPS, np.random.default_rng(4), _only(bend_deg=75.0), robot)
    assert 25.0 <= p["bend_deg"] <= 75.0 and 0.0 <= p["bend_crouch_rad"] <= 1.2
    s0, s1 = states_from_features(stand, FPS), states_from_features(out, FPS)
    tilt = lambda q: np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))  # noqa: E731
    assert abs(tilt(s1.root_quat).max() - tilt(s0.root_quat).max() - p["bend_deg"]) < 3.0
    assert tilt(s1.root_quat)[0] < 1.0 and tilt(s1.root_quat)[-1] < 1.0  # the window starts and ends upright
    names = list(robot.joint_names)
    deep = int(np.argmax(tilt(s1.root_quat)))
    for side in ("left", "right"):
        hp = names.index(f"{side}_hip_pitch")
        assert out[deep, JOINT_POS][hp] - stand[deep, JOINT_POS][hp] < -np.deg2rad(p["bend_deg"]) * 0.8
    arms = [i for i, n in enumerate(names) if not any(k in n for k in ("hip", "knee", "ankle"))]
    np.testing.assert_allclose(out[:, JOINT_POS][:, arms], stand[:, JOINT_POS][:, arms], atol=1e-5)
    assert foot_slide(out, FPS)["planted_speed_mps"] < foot_slide(stand, FPS)["planted_speed_mps"] + 0.01
    com, support = com_and_support(robot, s1.root_pos, s1.root_quat, s1.joint_pos)
    assert np.linalg.norm(com_correction(com, support, 0.0), axis=1).max() < 0.005  # [m]
    # A walk has no window of double support long enough: no bend, the copy as without it.
    walk = generate_clip("walk_forward", np.random.default_rng(3), cfg).solved.features
    w_on, q_w = augment_features(walk, FPS, np.random.default_rng(4), _only(bend_deg=75.0), robot)
    w_off, _ = augment_features(walk, FPS, np.random.default_rng(4), _only(), robot)
    assert "bend_deg" not in q_w
    np.testing.assert_allclose(w_on, w_off, atol=1e-6)
    # With every default draw on, the bend changes none of the other parameters a copy draws.
    _, q_on = augment_features(stand, FPS, np.random.default_rng(5), AugmentConfig(bend_deg=75.0), robot)
    _, q_off = augment_features(stand, FPS, np.random.default_rng(5), AugmentConfig(), robot)
    assert {k: v for k, v in q_on.items() if not k.startswith("bend_")} == q_off
