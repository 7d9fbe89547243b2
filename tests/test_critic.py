"""The motion critic (Alg. 1): validation helpers against scipy / brute force, windows and Realism,
a synthetic problem where the reward is a known function of the window, checkpoints and resume."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr

from robotmdm.learn.checkpoint import read_card
from robotmdm.learn.rl.critic import (
    CriticConfig,
    MotionCritic,
    Trajectories,
    adversarial_windows,
    critic_spearman,
    critic_targets,
    discounted_returns,
    load_critic,
    motion_windows,
    rankdata,
    ranking_auc,
    realism,
    realism_of_motions,
    realism_per_motion,
    record_trajectories,
    spearman,
    train_critic,
    window_values,
)
from robotmdm.robot.errors import InputError


def synthetic(num_envs: int, steps: int, future_frames: int, seed: int, p_done: float = 0.005) -> Trajectories:
    """Motions whose per-episode amplitude s ~ U(0.2, 2) scales an AR(1) process (rho 0.9);
    r_t = exp(-mean |m_t|) over the window m_t; episodes end at random (probability p_done a step)."""
    g = torch.Generator().manual_seed(seed)
    w = future_frames + 1
    n_frames = steps + 1 + future_frames
    x = torch.zeros(n_frames, num_envs, 47)
    scale = torch.zeros(n_frames, num_envs)
    x_t = torch.randn(num_envs, 47, generator=g)
    s = torch.rand(num_envs, generator=g) * 1.8 + 0.2
    dones = torch.rand(n_frames, num_envs, generator=g) < p_done
    for t in range(n_frames):
        x[t], scale[t] = x_t, s
        x_t = 0.9 * x_t + (1 - 0.9**2) ** 0.5 * torch.randn(num_envs, 47, generator=g)
        s = torch.where(dones[t], torch.rand(num_envs, generator=g) * 1.8 + 0.2, s)
    frames = x * scale[..., None]
    windows = frames.unfold(0, w, 1).permute(0, 1, 3, 2)  # (steps + 1, N, W, 47)
    rewards = torch.exp(-windows.abs().mean((-1, -2)))
    return Trajectories(
        windows=windows[:steps].contiguous(),
        rewards=rewards[:steps],
        dones=dones[:steps],
        last_windows=windows[steps].contiguous(),
    )


# ---------------------------------------------------------------------------------------------
# helpers against references
# ---------------------------------------------------------------------------------------------
def test_rankdata_and_spearman_match_scipy():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 5, 50).astype(float)  # many ties
    b = a * 0.5 + rng.normal(size=50)
    np.testing.assert_allclose(rankdata([3, 1, 3, 2]), [3.5, 1, 3.5, 2])
    assert spearman(a, b) == pytest.approx(spearmanr(a, b).statistic, abs=1e-12)
    c, d = rng.normal(size=200), rng.normal(size=200)
    assert spearman(c, d) == pytest.approx(spearmanr(c, d).statistic, abs=1e-12)
    assert spearman([1, 2, 3], [10, 20, 30]) == pytest.approx(1.0)
    assert spearman([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert np.isnan(spearman([1, 1, 1], [1, 2, 3]))


def test_ranking_auc_matches_brute_force():
    rng = np.random.default_rng(1)
    scores = np.round(rng.normal(size=40), 1)  # ties
    defective = rng.random(40) < 0.4
    clean, bad = scores[~defective], scores[defective]
    brute = np.mean([1.0 if c > d else 0.5 if c == d else 0.0 for c, d in itertools.product(clean, bad)])
    assert ranking_auc(scores, defective) == pytest.approx(brute, abs=1e-12)
    assert ranking_auc([5, 6, 1, 2], [False, False, True, True]) == 1.0
    assert ranking_auc([1, 2, 5, 6], [False, False, True, True]) == 0.0
    with pytest.raises(InputError):
        ranking_auc([1, 2], [False, False])


def test_discounted_returns_hand_computed():
    r = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    d = torch.tensor([[0.0], [1.0], [0.0], [0.0]])
    g = discounted_returns(r, d, 0.5)
    torch.testing.assert_close(g[:, 0], torch.tensor([1 + 0.5 * 2, 2.0, 3 + 0.5 * 4, 4.0]))


def test_targets_are_truncated_gae():
    """target_t = v_t + sum_k (gamma lambda)^k delta_{t+k}, checked by the explicit sum."""
    critic = MotionCritic(future_frames=1, hidden=(8,))
    traj = synthetic(num_envs=3, steps=6, future_frames=1, seed=3, p_done=0.2)
    gamma, lam = 0.9, 0.95
    with torch.no_grad():
        v = critic(traj.windows)
        v_next = torch.cat([v[1:], critic(traj.last_windows)[None]])
    nd = 1.0 - traj.dones.float()
    delta = traj.rewards + gamma * v_next * nd - v
    expected = torch.zeros_like(v)
    for t in range(6):
        acc, coef = torch.zeros(3), torch.ones(3)
        for k in range(t, 6):
            acc = acc + coef * delta[k]
            coef = coef * gamma * lam * nd[k]
        expected[t] = v[t] + acc
    torch.testing.assert_close(critic_targets(critic, traj, gamma, lam), expected)


# ---------------------------------------------------------------------------------------------
# windows, Realism, differentiability
# ---------------------------------------------------------------------------------------------
def test_windows_mask_and_realism():
    critic = MotionCritic(future_frames=2, hidden=(16,))
    feats = torch.randn(2, 6, 47)
    mask = torch.tensor([[True] * 6, [True] * 4 + [False] * 2])
    w, valid = motion_windows(feats, 3, mask)
    assert w.shape == (2, 4, 3, 47) and valid.tolist() == [[True] * 4, [True, True, False, False]]
    torch.testing.assert_close(w[1, 1], feats[1, 1:4])
    v, _ = window_values(critic, feats, mask)
    with torch.no_grad():
        direct = critic(torch.stack([feats[1, 0:3], feats[1, 1:4]]))
    per = realism_per_motion(critic, feats, mask)
    torch.testing.assert_close(per[1], direct.mean())
    assert realism(critic, feats[1, :4].numpy()) == pytest.approx(float(direct.mean()), abs=1e-6)
    assert realism(critic, feats, mask) == pytest.approx(float(per.detach().mean()), abs=1e-6)
    # Padding frames do not change the value.
    padded = feats.clone()
    padded[1, 4:] = 1e3
    torch.testing.assert_close(realism_per_motion(critic, padded, mask), per)
    with pytest.raises(InputError, match="shorter than the critic's window"):
        realism(critic, feats[0, :2])
    # A list of motions of different lengths, in padded batches of 2: each one's own Realism.
    motions = [feats[0].numpy(), feats[1, :4].numpy(), feats[0, :2].numpy(), feats[1].numpy()]
    each = realism_of_motions(critic, motions, batch=2)
    assert each.shape == (4,) and np.isnan(each[2])  # too short for a window
    assert each[0] == pytest.approx(realism(critic, motions[0]), abs=1e-6)
    assert each[1] == pytest.approx(float(direct.mean()), abs=1e-6)


def test_value_sum_is_differentiable_for_finetuning():
    critic = MotionCritic(future_frames=2, hidden=(16,)).requires_grad_(False)
    pred = torch.randn(3, 10, 47, requires_grad=True)
    mask = torch.ones(3, 10, dtype=torch.bool)
    mask[2, 7:] = False
    v, valid = window_values(critic, pred, mask)
    loss = -0.001 * v.sum(-1).mean()  # the  - beta sum_t v(m_t)  term of the fine-tuning loss
    loss.backward()
    assert pred.grad is not None and pred.grad[:, :, :].abs().sum() > 0
    assert pred.grad[2, 7:].abs().sum() == 0  # no gradient into padding


# ---------------------------------------------------------------------------------------------
# training
# ---------------------------------------------------------------------------------------------
def test_critic_learns_synthetic_returns(tmp_path):
    train = synthetic(num_envs=128, steps=96, future_frames=3, seed=0)
    held_out = synthetic(num_envs=64, steps=128, future_frames=3, seed=1)
    # Ceiling: Spearman(r_t / (1 - gamma), G_t) = 0.89 here (random episode ends are unpredictable).
    cfg = CriticConfig(
        future_frames=3,
        hidden=(256, 256, 256),
        batch_size=2048,
        num_epochs=4,
        max_iterations=8,
        log_dir=str(tmp_path),
        progress=False,
        dataset_hash="sha256:synthetic",
    )
    t0 = time.monotonic()
    result = train_critic(cfg, train)
    elapsed = time.monotonic() - t0
    rho = critic_spearman(result.critic, held_out, gamma=cfg.gamma)
    print(f"critic synthetic: Spearman {rho:.3f}, {elapsed:.1f} s, metrics {result.metrics}")
    assert rho >= 0.8, result.metrics
    card = read_card(result.checkpoint)
    assert card["kind"] == "motion_critic" and card["dataset_hash"] == "sha256:synthetic"
    assert card["stopped_by"] == "max_iterations" and card["iterations"] == 8
    # The frozen critic loads with its normalisation and gives the same values.
    frozen = load_critic(result.checkpoint)
    assert not any(p.requires_grad for p in frozen.parameters())
    torch.testing.assert_close(frozen.normalizer.mean, result.critic.normalizer.mean)
    with torch.no_grad():
        torch.testing.assert_close(frozen(held_out.windows[:4]), result.critic(held_out.windows[:4]))


def _small(tmp_path, **kw) -> CriticConfig:
    base = dict(future_frames=1, hidden=(32, 32), batch_size=64, num_epochs=2, log_dir=str(tmp_path), progress=False)
    base.update(kw)
    return CriticConfig(**base)


def test_critic_exact_resume_with_fresh_rollouts(tmp_path):
    """3 + 3 iterations == 6 iterations bit for bit, with a callable drawing fresh data each time."""

    def source():
        counter = iter(range(10_000))
        return lambda: synthetic(8, 16, 1, seed=next(counter))

    # The callable's own position is the caller's business: the resumed run starts its source at 3.
    one = train_critic(_small(tmp_path / "one", max_iterations=6), source())
    first = train_critic(_small(tmp_path / "two", max_iterations=3), source())
    src = source()
    for _ in range(3):
        src()
    torch.manual_seed(1234)
    second = train_critic(_small(tmp_path / "two", max_iterations=6), src, resume=tmp_path / "two")
    assert second.iterations == 6 and first.iterations == 3
    for k, v in one.critic.state_dict().items():
        assert torch.equal(v, second.critic.state_dict()[k]), k


def test_critic_budget_and_bad_input(tmp_path):
    data = synthetic(8, 16, 1, seed=0)
    res = train_critic(_small(tmp_path, max_iterations=10**6, minutes=0.3 / 60), data)
    assert res.stopped_by == "budget" and res.iterations >= 1
    assert read_card(res.checkpoint)["stopped_by"] == "budget"
    with pytest.raises(InputError, match="windows must be"):
        train_critic(_small(tmp_path / "bad", future_frames=2), data)
    with pytest.raises(InputError, match="architecture"):
        train_critic(_small(tmp_path / "x", hidden=(16,)), data, resume=res.checkpoint)


def test_record_trajectories_from_a_vec_env():
    """A fake environment whose reference window is a frame counter; dones every 3 steps are time-outs."""

    class Env:
        num_envs, num_obs, num_actions, device = 2, 1, 1, "cpu"

        def __init__(self):
            self.t = torch.zeros(2)

        def reset(self):
            self.t = torch.tensor([0.0, 1.0])
            return self.t[:, None]

        def step(self, actions):
            self.t = self.t + 1
            dones = self.t % 3 == 0
            return self.t[:, None], actions[:, 0] + 1.0, dones, {"time_outs": dones.clone()}

    env = Env()
    window = lambda: env.t[:, None, None].expand(2, 2, 47).clone()  # noqa: E731
    traj, obs = record_trajectories(env, lambda o: o * 0.0, window, num_steps=4)
    traj.validate(2)
    assert traj.windows[:, 0, 0, 0].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert traj.last_windows[0, 0, 0] == 4.0 and obs[0, 0] == 4.0
    assert traj.dones[:, 0].tolist() == [False, False, True, False] == traj.time_outs[:, 0].tolist()
    assert torch.all(traj.rewards == 1.0)


def test_critic_warm_start_keeps_weights_and_normaliser(tmp_path):
    base = train_critic(_small(tmp_path / "base", max_iterations=2), synthetic(8, 16, 1, seed=0))
    shifted = synthetic(8, 16, 1, seed=5)
    shifted.windows += 3.0  # other inputs: a fresh normaliser would move, a warm-started one must not
    same = train_critic(_small(tmp_path / "w0", max_iterations=0, init=str(base.checkpoint)), shifted)
    for k, v in base.critic.state_dict().items():
        assert torch.equal(v, same.critic.state_dict()[k]), k
    warm = train_critic(_small(tmp_path / "w2", max_iterations=2, init=str(base.checkpoint)), shifted)
    torch.testing.assert_close(warm.critic.normalizer.mean, base.critic.normalizer.mean)
    assert any(not torch.equal(a, b) for a, b in zip(warm.critic.mlp.parameters(), base.critic.mlp.parameters()))
    with pytest.raises(InputError, match="architecture"):
        train_critic(_small(tmp_path / "bad", hidden=(16,), init=str(base.checkpoint)), shifted)


@pytest.mark.cuda
def test_critic_resume_and_spearman_on_cuda(tmp_path):
    """A CUDA critic resumes (RNG state loaded onto the device) and validates (returns on the device)."""
    data = synthetic(8, 64, 1, seed=0)
    first = train_critic(_small(tmp_path, max_iterations=1), data, device="cuda:0")
    second = train_critic(_small(tmp_path, max_iterations=2), data, resume=first.checkpoint, device="cuda:0")
    assert second.iterations == 2
    cuda_data = Trajectories(
        **{f: getattr(data, f).to("cuda:0") for f in ("windows", "rewards", "dones", "last_windows")}
    )
    assert -1.0 <= critic_spearman(second.critic, cuda_data) <= 1.0


# ---------------------------------------------------------------------------------------------
# ensemble, pessimism, minibatches, fall penalty (issue #16 scope 2)
# ---------------------------------------------------------------------------------------------
def test_ensemble_pessimism_by_hand():
    critic = MotionCritic(future_frames=1, hidden=(8,), members=4, kappa=1.5)
    w = torch.randn(5, 2, 47)
    with torch.no_grad():
        x = critic.normalizer(w).flatten(-2)
        each = torch.stack([m(x).squeeze(-1) for m in (critic.mlp, *critic.extra_members)], -1)
        torch.testing.assert_close(critic.member_values(w), each)
        torch.testing.assert_close(critic(w), each.mean(-1))
        torch.testing.assert_close(critic.pessimistic(w), each.mean(-1) - 1.5 * each.std(-1, unbiased=False))
        assert torch.all(critic.pessimistic(w) <= critic(w))
        assert not torch.allclose(each[:, 0], each[:, 1])  # members start from different weights
    feats = torch.randn(2, 6, 47, requires_grad=True)
    v, valid = critic.objective(feats, None)
    assert v.shape == (2, 5) and valid.all()
    (-v.sum()).backward()
    assert feats.grad.abs().sum() > 0
    single = MotionCritic(future_frames=1, hidden=(8,))
    with torch.no_grad():
        torch.testing.assert_close(single.pessimistic(w), single(w))  # one member: no pessimism


def test_ensemble_trains_disagrees_off_data_and_round_trips(tmp_path):
    train = synthetic(num_envs=64, steps=48, future_frames=1, seed=0)
    cfg = _small(tmp_path, members=4, kappa=1.0, num_minibatches=4, input_noise=0.1, max_iterations=3,
                 batch_size=4096)  # fmt: skip
    res = train_critic(cfg, train)
    n = 64 * 48
    assert res.metrics["updates"] == 3 * cfg.num_epochs * 4  # 4 minibatches of n / 4 per epoch
    assert n // 4 <= cfg.batch_size
    critic = load_critic(res.checkpoint)
    assert critic.num_members == 4 and critic.kappa == 1.0
    with torch.no_grad():
        on = critic.member_values(train.windows[:8]).std(-1).mean()
        off = critic.member_values(train.windows[:8] * 6.0 + 4.0).std(-1).mean()
        torch.testing.assert_close(critic(train.windows[:4]), res.critic(train.windows[:4]))
    assert off > on  # the members agree where they were fitted, less away from it


def test_single_critic_checkpoint_without_ensemble_fields_loads(tmp_path):
    """A card/arch written before the ensemble (no members / kappa) loads as one member."""
    from robotmdm.learn.checkpoint import load_checkpoint, save_checkpoint

    res = train_critic(_small(tmp_path, max_iterations=1), synthetic(8, 16, 1, seed=0))
    state, card = load_checkpoint(res.checkpoint, "motion_critic")
    state["arch"] = {k: state["arch"][k] for k in ("future_frames", "hidden", "activation")}
    old = save_checkpoint(tmp_path / "old.pt", "motion_critic", state, card)
    critic = load_critic(old)
    assert critic.num_members == 1
    again = train_critic(_small(tmp_path / "w", max_iterations=1, init=str(old)), synthetic(8, 16, 1, seed=1))
    assert again.iterations == 1


def test_fall_penalty_lowers_targets_only_at_failures():
    critic = MotionCritic(future_frames=1, hidden=(8,))
    traj = synthetic(num_envs=3, steps=6, future_frames=1, seed=3, p_done=0.3)
    traj.time_outs = torch.zeros_like(traj.dones)
    traj.time_outs[:, 0] = traj.dones[:, 0]  # env 0's episode ends are time-outs, not falls
    base = critic_targets(critic, traj, 0.9, 0.95)
    pen = critic_targets(critic, traj, 0.9, 0.95, fall_penalty=2.0)
    torch.testing.assert_close(pen[:, 0], base[:, 0])
    fell = traj.dones[:, 1:] & ~traj.time_outs[:, 1:]
    assert fell.any()
    assert torch.all(pen[:, 1:] <= base[:, 1:] + 1e-6)
    # at a failure step the target drops by exactly the penalty (nothing flows back across it)
    torch.testing.assert_close((base - pen)[:, 1:][fell], torch.full((int(fell.sum()),), 2.0))


def test_adversarial_windows_stay_in_the_box_and_raise_the_value():
    torch.manual_seed(0)
    critic = MotionCritic(future_frames=1, hidden=(16, 16), members=3, kappa=1.0)
    x = torch.randn(32, 2, 47)
    bound = torch.rand(47) * 0.2 + 0.01
    with torch.no_grad():
        v0 = critic.pessimistic(x)
    fgsm = adversarial_windows(critic, x, bound, steps=1)
    xg = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(critic.pessimistic(xg).sum(), xg)
    torch.testing.assert_close(fgsm, x + bound * g.sign())  # one step: Goodfellow et al.'s FGSM exactly
    pgd = adversarial_windows(critic, x, bound, steps=6)
    for xa in (fgsm, pgd):
        assert not xa.requires_grad
        assert torch.all((xa - x).abs() <= bound + 1e-6)
        with torch.no_grad():
            assert torch.all(critic.pessimistic(xa) >= v0 - 1e-5) and (critic.pessimistic(xa) > v0).float().mean() > 0.9
    assert all(p.grad is None for p in critic.parameters())  # the search leaves the weights alone
    with torch.no_grad():
        assert critic.pessimistic(pgd).mean() >= critic.pessimistic(fgsm).mean() - 1e-4


def test_adversarial_training_makes_the_critic_harder_to_nudge(tmp_path):
    """The reward depends on columns 0-3 only; the other 43 carry no signal. Same data, seed and updates:
    fitting each minibatch also at its worst input within 0.3 std (CriticConfig.adversarial_eps) lowers
    what a 0.1-std PGD nudge of the irrelevant columns gains on held-out windows (where the true gain is 0),
    and the critic ranks returns at least as well."""

    def data(n, seed):
        t = synthetic(num_envs=n, steps=48, future_frames=1, seed=seed)
        t.rewards = torch.exp(-t.windows[..., :4].abs().mean((-1, -2)))
        return t

    train, held = data(64, 0), data(48, 1)
    gains, rhos = {}, {}
    for eps in (0.0, 0.3):
        cfg = _small(tmp_path / f"eps{eps}", hidden=(64, 64), batch_size=1024, num_epochs=4, learning_rate=1e-3,
                     max_iterations=12, seed=0, adversarial_eps=eps)  # fmt: skip
        critic = train_critic(cfg, train).critic
        x = held.windows.reshape(-1, 2, 47)[::5]
        bound = 0.1 * critic.normalizer.std.clone()
        bound[:4] = 0.0  # nudge only the columns the reward ignores
        xa = adversarial_windows(critic, x, bound, steps=10)
        with torch.no_grad():
            gains[eps] = float((critic(xa) - critic(x)).mean())
        rhos[eps] = critic_spearman(critic, held, gamma=cfg.gamma)
    print(f"nudge gain plain {gains[0.0]:.3f} adversarial {gains[0.3]:.3f}; Spearman {rhos}")
    assert gains[0.0] > 0.2 and gains[0.3] < 0.75 * gains[0.0]
    assert rhos[0.3] >= rhos[0.0] - 0.05 and rhos[0.3] > 0.6
