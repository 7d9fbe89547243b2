"""Sim-to-sim engine: the numpy task on MuJoCo C reproduces the Warp task's observation, reward,
errors and RSI; the actuator envelope is eqs. (2a)-(2b); the policy tracks in both engines."""

import numpy as np
import pytest
import torch

from robotmdm.kernels.tracking import TrackingConfig


def _clips():
    from robotmdm.robot.library import generate_clip

    rng = np.random.default_rng(1)
    return [generate_clip(f, rng, defective=False).solved.features for f in ("walk_forward", "wave_one_hand", "spin")]


@pytest.mark.parametrize("rot_reward_wide", [0.0, 0.6])
def test_numpy_observe_matches_the_warp_kernel(robot, rot_reward_wide):
    from robotmdm.learn.rl.mujoco_engine import ReferenceTable, observe
    from robotmdm.learn.rl.tracking_env import make_tracking_env

    clips = _clips()
    task = TrackingConfig(auto_reset=False, max_episode_steps=1 << 30, rot_reward_wide=rot_reward_wide)
    env = make_tracking_env(clips, 30.0, task, 3, "cpu", False, 0)
    env.task.start_clips(np.arange(3))
    refs = ReferenceTable(clips, 30.0)
    g = torch.Generator().manual_seed(0)
    prev = np.zeros((3, 20))
    env.task.clear_errors()
    err_sum = np.zeros((3, 5))
    for _ in range(15):
        a = 0.3 * torch.randn(3, 20, generator=g)
        obs, reward, _, _ = env.step(a)
        st, tv = env.rollout.views, env.task.views
        q_wxyz = st["root_quat_xyzw"].numpy()[:, [3, 0, 1, 2]].astype(np.float64)
        out = observe(
            refs, task, robot, tv["clip"].numpy().astype(np.int64), tv["time"].numpy().astype(np.float64),
            st["root_pos"].numpy(), q_wxyz, st["root_lin_vel"].numpy(), st["root_ang_vel_body"].numpy(),
            st["joint_q"].numpy(), st["joint_qd"].numpy(), st["joint_tau"].numpy(), a.numpy(), prev,
            st["nonfoot_contact"].numpy(), st["nan_reset"].numpy(),
        )  # fmt: skip
        prev = a.numpy().astype(np.float64)
        np.testing.assert_allclose(out.obs, obs.numpy(), atol=2e-5)
        np.testing.assert_allclose(out.reward, reward.numpy(), atol=2e-5)
        np.testing.assert_allclose(out.reward_terms, tv["reward_terms"].numpy(), atol=2e-5)
        np.testing.assert_array_equal(out.cause, tv["termination_cause"].numpy())
        err_sum += out.errors
    np.testing.assert_allclose(err_sum, env.task.views["error_sum"].numpy(), rtol=1e-4, atol=1e-3)


def test_rsi_and_first_observation_match_warp(robot):
    from robotmdm.learn.rl.mujoco_engine import make_mujoco_tracking_env
    from robotmdm.learn.rl.tracking_env import make_tracking_env

    clips = _clips()
    task = TrackingConfig(auto_reset=False, max_episode_steps=1 << 30)
    ours = make_tracking_env(clips, 30.0, task, 3, "cpu", False, 0)
    mj = make_mujoco_tracking_env(clips, 30.0, task, 3, 0)
    ours.task.start_clips(np.arange(3))
    mj.task.start_clips(np.arange(3))
    np.testing.assert_allclose(mj.views["obs"].numpy(), ours.task.views["obs"].numpy(), atol=2e-5)
    np.testing.assert_allclose(mj.rollout.views["root_pos"].numpy(), ours.rollout.views["root_pos"].numpy(), atol=1e-6)
    # One policy step with zero actions: both engines hold the robot near the reference.
    o1, _, d1, _ = ours.step(torch.zeros(3, 20))
    o2, _, d2, _ = mj.step(torch.zeros(3, 20))
    assert not d1.any() and not d2.any()
    assert float((o1[:, 6:26] - o2[:, 6:26]).abs().max()) < 0.05  # joint angles after 20 ms [rad]


def test_envelope_limit_by_hand():
    from robotmdm.learn.rl.mujoco_engine import envelope_limit

    peak, speed = np.array([10.0, 10.0, 10.0, 10.0]), np.array([20.0, 20.0, 20.0, 0.0])
    tau = np.array([5.0, -5.0, 5.0, 5.0])
    qd = np.array([5.0, 5.0, 30.0, 5.0])
    # motoring at 5 of 20 rad/s: 10 (1 - 0.25) = 7.5; braking: the peak; past the no-load speed: 0;
    # max_speed 0: envelope off.
    np.testing.assert_allclose(envelope_limit(tau, qd, peak, speed), [7.5, 10.0, 0.0, 10.0])


@pytest.mark.parametrize("envelope", [True, False])
def test_servo_force_obeys_the_envelope(robot, envelope):
    from robotmdm.learn.rl.mujoco_engine import MujocoEngineConfig, MujocoTrackingEnv

    cfg = MujocoEngineConfig(world_count=1, decimation=1, torque_speed_envelope=envelope)
    env = MujocoTrackingEnv(_clips()[:1], 30.0, TrackingConfig(auto_reset=False), cfg)
    env.task.start_clips([0])
    env.data[0].qvel[6:] = 15.0  # every joint turning at +15 rad/s
    env.step(torch.full((1, 20), 8.0))  # targets 2 rad ahead: every servo motors (tau qd > 0)
    peak, speed = robot.actuator_torque_limit, robot.actuator_max_speed
    # Eq. (2b) at 15 rad/s: legs 33.5 (1 - 15 / 21); arms and neck past their 4.8 rad/s: 0.
    expected = peak * np.maximum(0.0, 1.0 - 15.0 / speed) if envelope else peak
    np.testing.assert_allclose(env.joint_tau[0], expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("engine", ["warp", "mujoco"])
def test_policy_tracks_a_walk_in_both_engines(engine):
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

    walk = _clips()[:1]
    res = simulate_tracking(shipped("policy.pt"), walk, 30.0, TrackConfig(device="cpu", engine=engine, seconds=2.0))
    assert not res[0].fell
    assert res[0].errors["lower_dof_deg"] < 6.0 and res[0].errors["root_lin_vel_mps"] < 0.3
    assert res[0].features.shape == (61, 47)


def test_mujoco_engine_refuses_randomisation():
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.errors import InputError

    with pytest.raises(InputError, match="--randomize"):
        simulate_tracking("unused.pt", _clips()[:1], 30.0, TrackConfig(engine="mujoco", randomize=True))


def test_clamped_servo_step_matches_our_integrator(robot):
    """Saturated servos: MuJoCo's implicitfast drops kv from the implicit solve where the force is
    clamped, as our integrator does (kd_eff = 0, kernels/actuators.py): one step agrees."""
    import mujoco

    from robotmdm.kernels import parity
    from robotmdm.kernels.integrator import step
    from robotmdm.kernels.sim_model import build_model

    W = 3
    qpos, qvel = parity.random_states(robot, W, np.random.default_rng(3))
    qvel *= 0.25
    target = qpos[:, 7:] + 1.5  # far: every servo clamps at its force range
    model = build_model(robot, W, "cpu")
    model.actuator_max_speed.zero_()  # the envelope off: MuJoCo's constant force range
    s_in, s_out, control = model.state(), model.state(), model.control()
    parity.load_state(s_in, qpos, qvel)
    control.joint_target.assign(target.astype(np.float32))
    step(model, s_in, s_out, control, robot.timestep)
    mj = robot.mujoco_model()
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    d = mujoco.MjData(mj)
    for w in range(W):
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[w], qvel[w], target[w]
        mujoco.mj_step(mj, d)
        np.testing.assert_allclose(np.abs(d.actuator_force), robot.actuator_torque_limit, rtol=1e-9)
        assert np.abs(s_out.joint_qd.numpy()[w] - d.qvel[6:]).max() < 1e-4
