"""Tracking task: RSI puts the robot on the reference, rewards peak there, clips switch, falls end."""

import numpy as np
import pytest
import torch
from conftest import warp_devices

from robotmdm.robot import motion as M


def _standing_clip(robot, n=60, joint_offset=0.0):
    st = M.MotionStates(
        np.tile(robot.default_root_pos, (n, 1)),
        np.tile(robot.default_root_quat, (n, 1)),
        np.tile(robot.default_joint_pos + joint_offset, (n, 1)),
        np.zeros((n, robot.joint_count)),
        30.0,
    )
    return M.features_from_states(st)


@pytest.fixture(scope="module", params=warp_devices())
def env(request, robot):
    from robotmdm.kernels.rollout import RolloutConfig
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig

    clips = [_standing_clip(robot), _standing_clip(robot, 30, 0.05)]
    cfg = TrackingEnvConfig(
        rollout=RolloutConfig(world_count=4, device=request.param, randomize=False),
        task=TrackingConfig(max_episode_steps=1000),
    )
    return TrackingEnv(clips, 30.0, cfg)


def test_rsi_matches_reference_and_reward_is_high(env, robot):
    obs = env.reset()
    assert obs.shape == (4, env.num_obs)
    q = obs[:, 6 : 6 + robot.joint_count]
    window0 = obs[:, env.window_slice][:, M.JOINT_POS]
    torch.testing.assert_close(q, window0)
    gravity = obs[:, :3]
    expected = torch.tensor([[0.0, 0.0, -1.0]], device=gravity.device).expand(4, 3)
    torch.testing.assert_close(gravity, expected, atol=1e-5, rtol=0)
    _, reward, dones, info = env.step(torch.zeros(4, robot.joint_count))
    assert not dones.any()
    assert float(reward.min()) > 0.85  # on the reference, every exp term is near its weight


def test_clip_switch_and_timeout_flags(env, robot):
    env.reset()
    clip_len_s = {0: 59 / 30.0, 1: 29 / 30.0}
    for _ in range(60):  # 1.2 s: every world passes the end of a clip at least once
        env.step(torch.zeros(4, robot.joint_count))
    t = env.task.views["time"].cpu().numpy()
    c = env.task.views["clip"].cpu().numpy()
    assert all(0.0 <= t[i] <= clip_len_s[int(c[i])] + 1e-4 for i in range(4))
    assert int(env.task.views["error_count"].min()) > 0


def test_fall_terminates(env, robot):
    env.reset()
    # Knock every world over: put the root on its side, 10 cm above the ground.
    st = env.rollout.state
    quat = np.tile(np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], np.float32), (4, 1))  # xyzw, 90 deg about x
    st.root_quat.assign(quat)
    st.root_pos.assign(np.tile(np.array([0.0, 0.0, 0.2], np.float32), (4, 1)))
    _, reward, dones, info = env.step(torch.zeros(4, robot.joint_count))
    assert dones.all() and not info["time_outs"].any()
    assert float(info["episode"]["fall_rate"]) == 1.0
    # On its side at 20 cm (reference ~0.5 m up, upright): the tilt and height terms fire, with no NaN reset.
    from robotmdm.kernels.tracking import TERMINATION_CAUSES

    bit = {name: 1 << k for k, name in enumerate(TERMINATION_CAUSES)}
    cause = env.task.views["termination_cause"].cpu().numpy()
    assert (cause & bit["rotation_error"]).all() and (cause & bit["height_error"]).all()
    assert not (cause & bit["nan_reset"]).any()


def test_no_termination_cause_on_the_reference(env, robot):
    env.reset()
    _, _, dones, _ = env.step(torch.zeros(4, robot.joint_count))
    assert not dones.any() and int(env.task.views["termination_cause"].abs().sum()) == 0


def test_table3_random_start_frames(robot):
    """evaluate_tracking(random_start=True) starts episodes inside the motion: on a clip that stands
    for 2 s and then moves its joints fast, 0.3-s episodes from the first frame only ever stand."""
    from pathlib import Path

    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking

    policy = Path(__file__).resolve().parents[1] / "checkpoints" / "policy.pt"
    if not policy.is_file():
        pytest.skip("needs the shipped checkpoints/policy.pt")
    clip = _standing_clip(robot, 120)
    t = np.arange(60) / 30.0
    q = robot.default_joint_pos + 0.3 * np.sin(2 * np.pi * 3.0 * t[:, None] + np.arange(robot.joint_count))
    clip[60:, M.JOINT_POS] = q
    clip[60:, M.JOINT_VEL] = np.gradient(q, 1 / 30.0, axis=0)
    rows = {}
    for start in (False, True):
        cfg = EvaluateTrackingConfig(episodes=16, episode_seconds=0.3, device="cpu", random_start=start, progress=False)
        rows[start] = evaluate_tracking(str(policy), [clip], 30.0, cfg)
        assert rows[start]["random_start"] is start and rows[start]["lower_dof_deg"]["ci95"] >= 0.0
    assert rows[True]["upper_dof_deg"]["mean"] > 2.0 * rows[False]["upper_dof_deg"]["mean"]


# -- the fast env step (issue 22): fused observation on reset, no host sync, same results -----------
def _moving_clip(robot, n=45, amplitude=0.3):
    clip = _standing_clip(robot, n)
    t = np.arange(n) / 30.0
    q = robot.default_joint_pos + amplitude * np.sin(2 * np.pi * t[:, None] + np.arange(robot.joint_count))
    clip[:, M.JOINT_POS] = q
    clip[:, M.JOINT_VEL] = np.gradient(q, 1 / 30.0, axis=0)
    return clip


def _short_episode_env(robot, device, worlds=6):
    from robotmdm.kernels.rollout import RolloutConfig
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig

    cfg = TrackingEnvConfig(
        rollout=RolloutConfig(world_count=worlds, device=device, randomize=True, seed=3),
        task=TrackingConfig(max_episode_steps=3, seed=3),  # time-outs every 3 steps, falls from random actions
    )
    return TrackingEnv([_moving_clip(robot), _standing_clip(robot, 40, 0.05)], 30.0, cfg)


@pytest.mark.parametrize("device", warp_devices())
def test_reset_observation_equals_a_full_observe_pass(robot, device):
    """The reset kernel writes the observation of the worlds it resets; the old step observed every
    world once more after the resets. Both must give the same rows, bit for bit."""
    env = _short_episode_env(robot, device)
    env.reset()
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for _ in range(8):
        env.step(torch.randn(env.num_envs, env.num_actions, generator=gen).to(env.device))
        resets += int(env.task.views["reset_mask"].sum())
        fused = env.task.views["obs"].clone()
        env.task._observe(compute_reward=0)  # the old second pass over every world
        torch.testing.assert_close(env.task.views["obs"], fused, rtol=0, atol=0)
    assert resets >= env.num_envs  # every world was reset at least once


def test_episode_log_means_without_host_sync(robot):
    """infos['episode'] (masked sums / count, NaN when no episode ended) equals the mean over the
    ended worlds by boolean indexing (the old, synchronising form), to float32 summation order."""
    env = _short_episode_env(robot, "cpu")
    env.reset()
    gen = torch.Generator().manual_seed(1)
    ret = torch.zeros(env.num_envs)
    length = torch.zeros(env.num_envs)
    ended_any = 0
    for _ in range(7):
        _, reward, dones, info = env.step(torch.randn(env.num_envs, env.num_actions, generator=gen))
        ret += reward
        length += 1
        ep = info["episode"]
        if dones.any():
            ended_any += 1
            torch.testing.assert_close(ep["return"], ret[dones].mean(), rtol=1e-6, atol=1e-6)
            torch.testing.assert_close(ep["length"], length[dones].mean(), rtol=0, atol=0)
        else:
            assert torch.isnan(ep["return"]) and torch.isnan(ep["fall_rate"])
        ret[dones] = 0.0
        length[dones] = 0.0
    assert ended_any >= 2


def test_tiny_ppo_on_the_tracking_env_is_reproducible(robot, tmp_path):
    """A fixed-seed tiny PPO run through the hooked env step and the device-side episode log gives
    the same parameters twice, and logs the episode terms."""
    from robotmdm.kernels.tracking import PROPRIO_DIM
    from robotmdm.learn.rl.ppo.algorithm import PPOConfig
    from robotmdm.learn.rl.ppo.networks import PolicyConfig
    from robotmdm.learn.rl.ppo.runner import OnPolicyRunner, RunnerConfig

    params = []
    for k in range(2):
        env = _short_episode_env(robot, "cpu", worlds=4)
        cfg = RunnerConfig(
            seed=0, num_steps_per_env=6, max_iterations=2, log_dir=str(tmp_path / str(k)), progress=False,
            tensorboard=False, save_interval=0, ppo=PPOConfig(num_mini_batches=2, num_learning_epochs=1),
            policy=PolicyConfig(actor_hidden=(32,), critic_hidden=(32,), motion_encoder_start=PROPRIO_DIM,
                                motion_encoder_hidden=(16,), motion_latent_dim=8),
        )  # fmt: skip
        runner = OnPolicyRunner(env, cfg)
        summary = runner.learn()
        assert np.isfinite(summary["metrics"]["episode/return"])
        params.append(torch.cat([p.detach().flatten() for p in runner.actor_critic.parameters()]))
    torch.testing.assert_close(params[0], params[1], rtol=0, atol=0)


@pytest.mark.parametrize("device", warp_devices())
def test_graph_step_equals_uncaptured_step(robot, device):
    """The env step (physics + the task's hook) is one captured graph (a CUDA graph on GPU, a Warp
    CPU graph on the CPU); inside Rollout.profiling() the same launches run uncaptured. Same seeds,
    same actions: same results, bit for bit."""
    envs = [_short_episode_env(robot, device, worlds=32) for _ in range(2)]
    obs = [e.reset() for e in envs]
    torch.testing.assert_close(obs[0], obs[1], rtol=0, atol=0)
    gen = torch.Generator().manual_seed(2)
    for _ in range(12):
        a = torch.randn(32, envs[0].num_actions, generator=gen).to(envs[0].device)
        o0, r0, d0, _ = envs[0].step(a)
        with envs[1].rollout.profiling():
            o1, r1, d1, _ = envs[1].step(a)
        torch.testing.assert_close(o0, o1, rtol=0, atol=0)
        torch.testing.assert_close(r0, r1, rtol=0, atol=0)
        assert torch.equal(d0, d1)
    assert envs[0].rollout._graph is not None  # the first env really ran the captured graph


@pytest.mark.parametrize("device", warp_devices())
def test_self_collision_detection_off_by_default_changes_nothing(robot, device):
    """The tracking env builds its rollout without self-collision detection (the task reads none of it):
    with detection on, the same seeds and actions give the same observations, rewards and done flags bit
    for bit (through falls, time-outs and resets), and only the detecting env fills the statistics."""
    import dataclasses

    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig, make_tracking_env

    assert TrackingEnvConfig().rollout.self_collision is False
    made = make_tracking_env([_standing_clip(robot)], 30.0, TrackingConfig(), 2, device, False, 0)
    assert made.rollout.config.self_collision is False
    base = _short_episode_env(robot, device, worlds=16).config
    off, on = (TrackingEnv([_moving_clip(robot), _standing_clip(robot, 40, 0.05)], 30.0, dataclasses.replace(
        base, rollout=dataclasses.replace(base.rollout, self_collision=flag))) for flag in (False, True))  # fmt: skip
    torch.testing.assert_close(off.reset(), on.reset(), rtol=0, atol=0)
    gen = torch.Generator().manual_seed(5)
    dones = 0
    for _ in range(15):
        a = 2.0 * torch.randn(16, off.num_actions, generator=gen).to(off.device)
        o0, r0, d0, _ = off.step(a)
        o1, r1, d1, _ = on.step(a)
        torch.testing.assert_close(o0, o1, rtol=0, atol=0)
        torch.testing.assert_close(r0, r1, rtol=0, atol=0)
        assert torch.equal(d0, d1)
        dones += int(d0.sum())
    assert dones > 16  # time-outs every 3 steps at least: the resets were exercised
    # Only the detecting env computed the smallest pair distance (reset to 1e9 and lowered by every pose).
    assert np.all(on.rollout.self_collision_min_dist.numpy() < 1.0)
    assert np.all(off.rollout.self_collision_min_dist.numpy() == 0.0)


def test_wide_rotation_reward_still_pays_forty_degrees_off(robot):
    """TrackingConfig.rot_reward_wide = w: the root-rotation term is 0.15 [(1 - w) exp(-theta^2 / 0.3^2) + w
    exp(-theta^2 / 0.8^2)]. The robot pitched 40 deg off an upright reference: the narrow kernel alone pays next to
    nothing, the wide one almost half its weight, w = 0.5 their mean, and theta read back from the narrow term gives
    the wide one. A share outside [0, 1] is refused."""
    from robotmdm.kernels.rollout import RolloutConfig
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig
    from robotmdm.robot.errors import InputError

    clips = [_standing_clip(robot)]
    half = np.radians(40.0) / 2.0
    tilted = np.tile(np.array([0.0, np.sin(half), 0.0, np.cos(half)], np.float32), (2, 1))  # xyzw, 40 deg about y
    terms = {}
    for w in (0.0, 0.5, 1.0):
        cfg = TrackingEnvConfig(
            rollout=RolloutConfig(world_count=2, device="cpu", randomize=False),
            task=TrackingConfig(max_episode_steps=1000, rot_reward_wide=w, rsi_random_heading=False),
        )
        env = TrackingEnv(clips, 30.0, cfg)
        env.reset()
        env.rollout.state.root_quat.assign(tilted)
        env.step(torch.zeros(2, robot.joint_count))
        terms[w] = env.task.views["reward_terms"].cpu().numpy()[:, 3].astype(np.float64)
    theta_sq = -0.09 * np.log(terms[0.0] / 0.15)
    assert (terms[0.0] < 0.005).all() and (terms[1.0] > 0.04).all()
    np.testing.assert_allclose(terms[1.0], 0.15 * np.exp(-theta_sq / 0.64), rtol=1e-4)
    np.testing.assert_allclose(terms[0.5], 0.5 * (terms[0.0] + terms[1.0]), rtol=1e-5)
    with pytest.raises(InputError, match="rot_reward_wide"):
        TrackingEnv(clips, 30.0, TrackingEnvConfig(
            rollout=RolloutConfig(world_count=2, device="cpu", randomize=False),
            task=TrackingConfig(rot_reward_wide=1.5)))  # fmt: skip
