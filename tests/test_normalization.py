"""The shared normalisation rule for motion features (learn/normalization.py): per-group std floors,
constant columns read as 0, clipped inputs; the critic, MDM and the PPO observation normaliser on it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from robotmdm.learn.diffusion.mdm import Normalizer
from robotmdm.learn.normalization import INPUT_CLIP, FeatureNormalizer, feature_std_floor, standardize
from robotmdm.learn.rl.critic import CriticConfig, Trajectories, load_critic, realism_of_motions, train_critic
from robotmdm.robot.motion import FEATURE_DIM, JOINT_VEL, ROOT_HEIGHT, ROOT_ROT

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints"


def test_floors_and_rule_by_hand():
    f = feature_std_floor()
    assert f.shape == (FEATURE_DIM,) and f[ROOT_HEIGHT] == 1e-3 and f[ROOT_ROT].tolist() == [1e-3] * 3
    assert np.all(f[JOINT_VEL] == 1e-2) and np.all(f > 0)
    mean, std = torch.zeros(FEATURE_DIM), torch.ones(FEATURE_DIM)
    std[6] = 1e-17  # constant in training
    std[3] = 0.5
    x = torch.zeros(2, FEATURE_DIM)
    x[0, 6], x[0, 3], x[1, 0] = 123.0, 1.0, 100.0
    y = standardize(x, mean, std)
    assert y[0, 6] == 0.0 and y[0, 3] == pytest.approx(2.0) and y[1, 0] == INPUT_CLIP
    assert standardize(x, mean, std, clip=None)[1, 0] == 100.0


def test_feature_normalizer_statistics_and_legacy():
    n = FeatureNormalizer()
    x = torch.randn(1000, FEATURE_DIM, dtype=torch.float64) * 2.0 + 1.0
    x[:, 6] = 0.0
    n.update(x[:600])
    n.update(x[600:])
    torch.testing.assert_close(n.mean, x.mean(0))
    torch.testing.assert_close(n.var, x.var(0, unbiased=False))
    probe = torch.zeros(1, FEATURE_DIM)
    probe[0, 6] = 1e-3
    assert n(probe)[0, 6] == 0.0
    n.legacy = True
    assert n(probe)[0, 6] == pytest.approx(1e-3 / 1e-4, rel=1e-3)  # sqrt(0 + 1e-8)


def _constant_column_traj(seed: int, steps: int = 48, envs: int = 32) -> Trajectories:
    """Windows of random features with column 6 exactly 0 and column 0 constant 0.5; reward depends
    on the other columns."""
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(steps + 1, envs, 2, FEATURE_DIM, generator=g)
    w[..., 6] = 0.0
    w[..., 0] = 0.5
    r = torch.exp(-w[..., 7:27].abs().mean((-1, -2)))
    return Trajectories(
        windows=w[:steps].contiguous(), rewards=r[:steps], dones=torch.zeros(steps, envs, dtype=torch.bool),
        last_windows=w[steps].contiguous(),
    )  # fmt: skip


@pytest.mark.parametrize("members", [1, 4])
def test_constant_offset_in_a_constant_column_does_not_move_realism(tmp_path, members):
    """Issue #16 scope 1: an offset in any column constant in training changes Realism by < 0.05."""
    cfg = CriticConfig(
        future_frames=1, hidden=(32, 32), batch_size=512, num_epochs=2, max_iterations=2, members=members,
        log_dir=str(tmp_path), progress=False,
    )  # fmt: skip
    critic = load_critic(train_critic(cfg, _constant_column_traj(0)).checkpoint)
    motions = [np.random.default_rng(k).normal(size=(20, FEATURE_DIM)).astype(np.float32) for k in range(8)]
    for m in motions:
        m[:, 6], m[:, 0] = 0.0, 0.5
    base = realism_of_motions(critic, motions)
    for col in (0, 6):
        for offset in (1e-3, 0.1, 10.0):
            moved = [m.copy() for m in motions]
            for m in moved:
                m[:, col] += offset
            d = np.abs(realism_of_motions(critic, moved) - base).max()
            assert d < 0.05, (col, offset, d)
    # ... while the legacy rule read the same offset through untrained weights.
    legacy = load_critic(train_critic(cfg, _constant_column_traj(0)).checkpoint, legacy_normalization=True)
    moved = [m.copy() for m in motions]
    for m in moved:
        m[:, 6] += 0.1
    assert np.abs(realism_of_motions(legacy, moved) - realism_of_motions(legacy, motions)).max() > 0.05


@pytest.mark.skipif(not (SHIPPED / "critic.pt").exists(), reason="no shipped critic")
def test_shipped_critic_loads_under_the_rule():
    critic = load_critic(SHIPPED / "critic.pt")
    assert critic.num_members == 1
    rng = np.random.default_rng(0)
    std = critic.normalizer.std.numpy()
    motions = [(critic.normalizer.mean.numpy() + rng.normal(size=(40, FEATURE_DIM)) * std * 0.5).astype(np.float32)]
    base = realism_of_motions(critic, motions)[0]
    moved = motions[0].copy()
    moved[:, 6] += np.deg2rad(0.057)  # finding 1: moved Realism by -1.58 under the legacy rule
    assert abs(realism_of_motions(critic, [moved])[0] - base) < 0.05
    assert np.isfinite(base)


def test_mdm_normalizer_constant_column():
    n = Normalizer()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, FEATURE_DIM))
    x[:, 6] = 0.0
    n.fit([x[:200], x[200:]])
    assert n.std[6] == pytest.approx(1e-3) and n.std[7] == pytest.approx(x[:, 7].std(), rel=1e-5)
    probe = torch.zeros(1, FEATURE_DIM)
    probe[0, 6] = 0.3
    assert n.normalize(probe)[0, 6] == 0.0
    assert n.denormalize(torch.full((1, FEATURE_DIM), 4.0))[0, 6] == pytest.approx(float(n.mean[6]))
    t = torch.from_numpy(x[:5]).float()
    live = [c for c in range(FEATURE_DIM) if c != 6]
    torch.testing.assert_close(n.denormalize(n.normalize(t))[:, live], t[:, live], atol=1e-5, rtol=1e-5)


@pytest.mark.skipif(not (SHIPPED / "policy.pt").exists(), reason="no shipped policy")
def test_shipped_policy_normaliser_unchanged():
    """The PPO observation normaliser keeps (x - mean) / sqrt(var + 1e-8), unclipped."""
    from robotmdm.learn.rl.ppo.networks import EmpiricalNormalizer
    from robotmdm.learn.rl.ppo.runner import load_policy

    ac = load_policy(SHIPPED / "policy.pt", device="cpu")
    norm = ac.obs_normalizer
    assert isinstance(norm, EmpiricalNormalizer)
    x = torch.randn(3, ac.num_obs) * 100.0
    expected = (x.double() - norm.mean) / torch.sqrt(norm.var + 1e-8)
    torch.testing.assert_close(norm(x), expected.float())
