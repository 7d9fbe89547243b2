"""PPO: hand-computed GAE, a point mass that must reach its target, exact resume, budget and cards."""

from __future__ import annotations

import copy
import dataclasses
import math

import pytest
import torch

from robotmdm.learn.checkpoint import load_checkpoint, read_card
from robotmdm.learn.rl.ppo import (
    PPO,
    ActorCritic,
    EmpiricalNormalizer,
    OnPolicyRunner,
    PolicyConfig,
    PPOConfig,
    RolloutStorage,
    RunnerConfig,
    VecEnv,
    compute_gae,
    latest_checkpoint,
    load_policy,
)
from robotmdm.learn.rl.ppo.graphed_step import GraphedStep


class PointMass:
    """Batched 1-D point mass: obs (target - x, v), action = acceleration in [-1, 1] (x 2 m/s^2).

    v <- v + 2 a dt,  x <- x + v dt (dt 0.1 s);  r = -|target - x|;  40-step episodes ending in a
    time-out; initial step counters are staggered so that resets are spread over time.
    """

    num_obs, num_actions, device, horizon, dt = 2, 1, torch.device("cpu"), 40, 0.1

    def __init__(self, num_envs: int = 256, seed: int = 0):
        self.num_envs = num_envs
        self.gen = torch.Generator().manual_seed(seed)
        self.x = torch.zeros(num_envs)
        self.v = torch.zeros(num_envs)
        self.goal = torch.zeros(num_envs)
        self.t = torch.zeros(num_envs, dtype=torch.long)

    def _reset(self, ids: torch.Tensor) -> None:
        n = int(ids.numel())
        self.x[ids] = torch.rand(n, generator=self.gen) * 2 - 1
        self.goal[ids] = torch.rand(n, generator=self.gen) * 2 - 1
        self.v[ids] = 0.0
        self.t[ids] = 0

    def obs(self) -> torch.Tensor:
        return torch.stack([self.goal - self.x, self.v], dim=-1)

    def reset(self) -> torch.Tensor:
        self._reset(torch.arange(self.num_envs))
        self.t = torch.randint(0, self.horizon, (self.num_envs,), generator=self.gen)
        return self.obs()

    def step(self, actions):
        a = actions[:, 0].clamp(-1.0, 1.0)
        self.v = self.v + 2.0 * a * self.dt
        self.x = self.x + self.v * self.dt
        self.t += 1
        dist = (self.goal - self.x).abs()
        rewards = -dist
        dones = self.t >= self.horizon
        infos = {"time_outs": dones.clone()}
        if bool(dones.any()):
            infos["episode"] = {"final_distance": float(dist[dones].mean())}
            self._reset(dones.nonzero().squeeze(-1))
        return self.obs(), rewards, dones, infos

    def state_dict(self):
        return {"x": self.x, "v": self.v, "goal": self.goal, "t": self.t, "gen": self.gen.get_state()}

    def load_state_dict(self, s):
        self.x, self.v, self.goal, self.t = s["x"].clone(), s["v"].clone(), s["goal"].clone(), s["t"].clone()
        self.gen.set_state(s["gen"])


def _config(tmp_path, **kw) -> RunnerConfig:
    base = dict(
        seed=1,
        num_steps_per_env=16,
        max_iterations=60,
        save_interval=1000,
        log_dir=str(tmp_path),
        progress=False,
        tensorboard=False,
        ppo=PPOConfig(gamma=0.95, entropy_coef=0.0, learning_rate=3e-3, num_mini_batches=4, num_learning_epochs=5),
        policy=PolicyConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), init_noise_std=0.5),
    )
    base.update(kw)
    return RunnerConfig(**base)


def final_distance(policy: ActorCritic, num_envs: int = 512, seed: int = 123) -> float:
    env = PointMass(num_envs, seed)
    env._reset(torch.arange(num_envs))
    obs, infos = env.obs(), {}
    for _ in range(env.horizon):  # every episode ends at the last step (time-out)
        obs, _, _, infos = env.step(policy.policy(obs))
    return infos["episode"]["final_distance"]


# ---------------------------------------------------------------------------------------------
# GAE
# ---------------------------------------------------------------------------------------------
def test_gae_hand_computed():
    """3 steps, 2 envs, gamma 0.5, lambda 0.5 (gamma lambda = 0.25); env 0 ends at t = 1."""
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0], [3.0, 1.0]])
    values = torch.tensor([[0.5, 1.0], [1.0, 1.0], [2.0, 0.0]])
    dones = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    last_values = torch.tensor([4.0, 2.0])
    adv, ret = compute_gae(rewards, values, dones, last_values, gamma=0.5, lam=0.5)
    # env 0:  delta_2 = 3 + 0.5*4 - 2 = 3;          A_2 = 3
    #         delta_1 = 2 + 0 (done) - 1 = 1;       A_1 = 1 + 0 (done) = 1
    #         delta_0 = 1 + 0.5*1 - 0.5 = 1;        A_0 = 1 + 0.25*1 = 1.25
    # env 1:  delta_2 = 1 + 0.5*2 - 0 = 2;          A_2 = 2
    #         delta_1 = 1 + 0.5*0 - 1 = 0;          A_1 = 0 + 0.25*2 = 0.5
    #         delta_0 = 0 + 0.5*1 - 1 = -0.5;       A_0 = -0.5 + 0.25*0.5 = -0.375
    expected_adv = torch.tensor([[1.25, -0.375], [1.0, 0.5], [3.0, 2.0]])
    torch.testing.assert_close(adv, expected_adv)
    torch.testing.assert_close(ret, expected_adv + values)  # R = A + V: [[1.75, 0.625], [2, 1.5], [5, 2]]


def test_gae_lambda_one_is_discounted_return():
    """lambda = 1, no dones: R_t = sum_k gamma^k r_{t+k} + gamma^(T-t) V(s_T)."""
    r = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    _, ret = compute_gae(r, torch.rand(4, 1), torch.zeros(4, 1), torch.tensor([10.0]), gamma=0.9, lam=1.0)
    g = 0.9
    expected = [
        1 + g * 2 + g**2 * 3 + g**3 * 4 + g**4 * 10,
        2 + g * 3 + g**2 * 4 + g**3 * 10,
        3 + g * 4 + g**2 * 10,
        4 + g * 10,
    ]
    torch.testing.assert_close(ret[:, 0], torch.tensor(expected))


def test_time_out_bootstrap():
    """A time-out adds gamma V(s_t) to the stored reward; a failure does not."""
    ac = ActorCritic(2, 1, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,), normalize_obs=False))
    alg = PPO(ac, PPOConfig(gamma=0.9), num_envs=2, num_steps=1)
    obs = torch.randn(2, 2)
    alg.act(obs)
    v = ac.value(obs).detach()
    alg.process_env_step(torch.ones(2), torch.ones(2), {"time_outs": torch.tensor([True, False])})
    torch.testing.assert_close(alg.storage.rewards[0], torch.tensor([1.0 + 0.9 * float(v[0]), 1.0]))


def test_normalizer_merge_matches_full_batch():
    x = torch.randn(1000, 3, dtype=torch.float64) * 3 + 1
    a, b, full = EmpiricalNormalizer(3), EmpiricalNormalizer(3), EmpiricalNormalizer(3)
    a.update(x[:300])
    a.update(x[300:310])
    b.update(x[310:])
    a.merge(b.mean, b.var, b.count)
    full.update(x)
    torch.testing.assert_close(a.mean, x.mean(0))
    torch.testing.assert_close(a.var, x.var(0, unbiased=False))
    torch.testing.assert_close(full.var, a.var)
    assert float(a.count) == 1000
    assert abs(float(a(x.float()).std(0).mean()) - 1.0) < 1e-3


def test_storage_minibatches_cover_rollout():
    st = RolloutStorage(num_envs=4, num_steps=3, num_obs=2, num_actions=1)
    for t in range(3):
        z = torch.zeros(4)
        st.add(torch.full((4, 2), float(t)), torch.zeros(4, 1), z, z, z, z, torch.zeros(4, 1), torch.ones(4, 1))
    batches = list(st.minibatches(num_mini_batches=3, num_epochs=2))
    assert len(batches) == 6 and all(b.observations.shape == (4, 2) for b in batches)
    assert sorted(torch.cat([b.observations[:, 0] for b in batches[:3]]).tolist()) == [0.0] * 4 + [1.0] * 4 + [2.0] * 4


@pytest.mark.parametrize("anchor", [False, True])
def test_storage_written_in_two_parts_is_the_one_part_storage(anchor):
    """write_act at the device-side cursor then add_outcome (the graphed act with cuda_graph_store) fills every
    buffer as add does, over a whole rollout and after a clear; a full storage refuses more."""
    g = torch.Generator().manual_seed(0)
    one, two = (RolloutStorage(num_envs=5, num_steps=4, num_obs=3, num_actions=2) for _ in range(2))
    if anchor:
        one.enable_anchor(), two.enable_anchor()
    names = ["observations", "actions", "values", "log_probs", "mu", "sigma", "rewards", "dones"]
    names += ["anchor_mu", "anchor_w"] if anchor else []
    for rollout in range(2):
        for _ in range(4):
            obs, act, mu, sigma = (torch.randn(5, k, generator=g) for k in (3, 2, 2, 2))
            values, log_probs, rewards, dones, w = (torch.randn(5, generator=g) for _ in range(5))
            extra = (torch.randn(5, 2, generator=g), w) if anchor else (None, None)
            one.add(obs, act, rewards, dones, values, log_probs, mu, sigma, *extra)
            assert int(two.cursor) == two.step
            two.write_act(obs, act, values, log_probs, mu, sigma, *extra)
            two.add_outcome(rewards, dones)
        assert one.step == two.step == 4 and not two.has_room() and int(two.cursor) == 4
        for name in names:
            assert torch.equal(getattr(one, name), getattr(two, name)), (rollout, name)
        with pytest.raises(RuntimeError, match="full"):
            two.add_outcome(rewards, dones)
        one.clear(), two.clear()
        assert two.step == 0 and int(two.cursor) == 0 and two.has_room()


# ---------------------------------------------------------------------------------------------
# learning, resume, budget, checkpoints
# ---------------------------------------------------------------------------------------------
def test_point_mass_env_is_a_vec_env():
    assert isinstance(PointMass(4), VecEnv)


def test_ppo_solves_point_mass(tmp_path):
    env = PointMass(256, seed=0)
    runner = OnPolicyRunner(env, _config(tmp_path, max_iterations=25))
    before = final_distance(runner.actor_critic)
    summary = runner.learn()
    after = final_distance(runner.actor_critic)
    # Untrained: ~0.67 (mean |U(-1,1) - U(-1,1)|); a trained policy stops on the target.
    assert before > 0.4
    assert after < 0.05, (before, after, summary["metrics"])
    assert summary["metrics"]["mean_return"] > -8.0  # 40 steps of -|d|; untrained about -30
    assert summary["stopped_by"] == "max_iterations" and summary["iterations"] == 25
    rows = (tmp_path / "progress.csv").read_text().splitlines()
    assert len(rows) == 26 and "episode/final_distance" in rows[0]
    # The frozen policy loads from the final checkpoint and acts identically.
    frozen = load_policy(summary["checkpoint"])
    obs = torch.randn(5, 2)
    torch.testing.assert_close(frozen.policy(obs), runner.actor_critic.policy(obs), rtol=0, atol=0)


def test_exact_resume(tmp_path):
    """k iterations + save + load + k iterations == 2k iterations, bit for bit."""
    k = 3
    small = dict(num_steps_per_env=8)
    one = OnPolicyRunner(PointMass(64, seed=5), _config(tmp_path / "one", max_iterations=2 * k, **small))
    one.learn()

    first = OnPolicyRunner(PointMass(64, seed=5), _config(tmp_path / "two", max_iterations=k, **small))
    ckpt = first.learn()["checkpoint"]
    torch.manual_seed(999)  # disturb every RNG: the checkpoint must restore them
    second = OnPolicyRunner(PointMass(64, seed=77), _config(tmp_path / "two", max_iterations=2 * k, **small))
    card = second.load(ckpt)
    assert card["iterations"] == k and second.iteration == k
    second.learn()

    assert second.iteration == one.iteration == 2 * k
    a, b = one.alg.state_dict(), second.alg.state_dict()
    for name, t in a["model"].items():
        assert torch.equal(t, b["model"][name]), name
    assert a["learning_rate"] == b["learning_rate"]
    assert torch.equal(one.obs, second.obs)
    rows = (tmp_path / "two" / "progress.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * k  # the resumed run appends to the same log


def test_budget_stops_and_checkpoints(tmp_path):
    cfg = _config(tmp_path, max_iterations=10_000, minutes=0.5 / 60.0)
    t0 = __import__("time").monotonic()
    summary = OnPolicyRunner(PointMass(32), cfg).learn()
    assert __import__("time").monotonic() - t0 < 20.0
    assert summary["stopped_by"] == "budget" and 1 <= summary["iterations"] < 10_000
    path = latest_checkpoint(tmp_path)
    assert path is not None and str(path) == summary["checkpoint"]
    card = read_card(path)
    assert card["stopped_by"] == "budget" and card["iterations"] == summary["iterations"]
    assert card["config"]["minutes"] == pytest.approx(0.5 / 60.0)
    assert card["steps"] == summary["iterations"] * 32 * cfg.num_steps_per_env
    assert math.isfinite(card["wall_time_s"]) and "kl" in card["metrics"]
    state, _ = load_checkpoint(path, "ppo_policy")
    assert state["iteration"] == summary["iterations"]


def test_card_has_config_and_dataset_hash(tmp_path):
    cfg = _config(tmp_path, max_iterations=2, save_interval=1, dataset_hash="sha256:abc")
    OnPolicyRunner(PointMass(16), cfg).learn()
    assert sorted(p.name for p in tmp_path.glob("model_*.pt")) == ["model_000001.pt", "model_000002.pt"]
    card = read_card(tmp_path / "model_000002.pt")
    assert card["dataset_hash"] == "sha256:abc" and card["kind"] == "ppo_policy"
    assert card["config"]["ppo"] == dataclasses.asdict(cfg.ppo)
    assert card["config"]["policy"]["actor_hidden"] == [32, 32]


def test_resume_rejects_wrong_env(tmp_path):
    from robotmdm.robot.errors import InputError

    path = OnPolicyRunner(PointMass(16), _config(tmp_path, max_iterations=1)).learn()["checkpoint"]
    with pytest.raises(InputError, match="environments"):
        OnPolicyRunner(PointMass(8), _config(tmp_path, max_iterations=1)).load(path)


# ---------------------------------------------------------------------------------------------
# Anchor term (a behaviour-regularised fine-tune that does not forget what the warm start could do)
# ---------------------------------------------------------------------------------------------
class ShiftedPointMass(PointMass):
    """The point mass of a new task: the target is 0.5 m beyond the goal the observation names."""

    def step(self, actions):
        a = actions[:, 0].clamp(-1.0, 1.0)
        reward = -(self.goal + 0.5 - (self.x + (self.v + 2.0 * a * self.dt) * self.dt)).abs()  # x after the step
        obs, _, dones, infos = super().step(actions)
        return obs, reward, dones, infos


def _anchored(tmp_path, base_ckpt, coef: float, mask_fn=None, iterations: int = 15):
    """``iterations`` more PPO iterations from the warm start (whose counter continues) on the new task."""
    ppo = PPOConfig(gamma=0.95, entropy_coef=0.0, learning_rate=3e-3, anchor_coef=coef)
    cfg = _config(tmp_path, ppo=ppo, max_iterations=read_card(base_ckpt)["iterations"] + iterations)
    runner = OnPolicyRunner(ShiftedPointMass(256, seed=5), cfg)
    runner.warm_start(base_ckpt)
    if coef > 0:
        runner.alg.set_anchor(load_policy(base_ckpt), mask_fn)
    runner.learn()
    return runner


def test_anchor_kl_is_the_gaussian_kl(tmp_path):
    ac = ActorCritic(2, 3, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,), init_noise_std=0.7))
    anchor = ActorCritic(2, 3, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,), init_noise_std=0.4))
    alg = PPO(ac, PPOConfig(anchor_coef=1.0), num_envs=4, num_steps=2)
    alg.set_anchor(anchor)
    mu, mu_a = torch.randn(6, 3), torch.randn(6, 3)
    w = torch.tensor([1.0, 0.0, 1.0, 1.0, 0.0, 1.0])
    sigma = torch.full((6, 3), 0.7)
    ref = torch.distributions.kl_divergence(
        torch.distributions.Normal(mu_a, torch.full((6, 3), 0.4)), torch.distributions.Normal(mu, sigma)
    ).sum(-1)
    torch.testing.assert_close(alg._anchor_kl(mu, sigma, mu_a, w), (ref * w).sum() / w.sum())
    assert float(alg._anchor_kl(mu, sigma, mu_a, torch.zeros(6))) == 0.0  # nothing anchored: no term
    with pytest.raises(ValueError, match="anchor_coef"):
        PPO(ac, PPOConfig(), num_envs=4, num_steps=2).set_anchor(anchor)


def test_anchor_keeps_the_old_task_and_a_zero_mask_changes_nothing(tmp_path):
    base = OnPolicyRunner(PointMass(256, seed=0), _config(tmp_path / "base", max_iterations=25))
    base.learn()
    ckpt = str(base.last_checkpoint)
    assert final_distance(base.actor_critic) < 0.05
    free = _anchored(tmp_path / "free", ckpt, 0.0, iterations=50)
    anchored = _anchored(tmp_path / "anchored", ckpt, 1.0, iterations=50)
    # The new task pulls the policy towards a goal 0.5 m off the old one (measured 0.17 after 50 iterations with the
    # device-side adaptive LR and fused Adam, 0.35 with the host-side rule and foreach Adam: the LR path, hence how far
    # the policy gets before the LR sinks, is chaotic in the rounding); the anchor holds it on the old one (0.004).
    assert final_distance(free.actor_critic) > 0.1, final_distance(free.actor_critic)
    assert final_distance(anchored.actor_critic) < 0.05, final_distance(anchored.actor_critic)
    assert "anchor_kl" in anchored.last_metrics and "anchor_kl" not in free.last_metrics
    # A mask that anchors no world leaves the fine-tune exactly as without the term.
    free3 = _anchored(tmp_path / "free3", ckpt, 0.0, iterations=3)
    masked = _anchored(tmp_path / "masked", ckpt, 1.0, mask_fn=lambda: torch.zeros(256, dtype=torch.bool), iterations=3)
    for a, b in zip(masked.actor_critic.parameters(), free3.actor_critic.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_adaptive_lr_on_the_device_follows_the_host_rule(tmp_path):
    """The adaptive LR rule runs on the device without a host read: over a sequence of KL values it gives the
    learning rates of the host-side rule (kl* 0.01; clamped at lr_min and lr_max), and a checkpoint of it (or of
    the float-LR optimiser before) loads into a PPO whose optimiser steps with the restored rate."""
    ac = ActorCritic(2, 3, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,)))
    cfg = PPOConfig(learning_rate=1e-3, desired_kl=0.01, min_learning_rate=1e-5, max_learning_rate=1e-2)
    alg = PPO(ac, cfg, num_envs=4, num_steps=2)
    lr = cfg.learning_rate
    kls = [0.05, 0.05, 0.001, 0.0, 0.01, 0.002] + [0.001] * 12 + [0.5] * 20
    for kl in kls:
        alg._adapt_learning_rate(torch.tensor(kl))
        if kl > 2.0 * cfg.desired_kl:
            lr = max(cfg.min_learning_rate, lr / 1.5)
        elif 0.0 < kl < 0.5 * cfg.desired_kl:
            lr = min(cfg.max_learning_rate, lr * 1.5)
        assert alg.learning_rate == pytest.approx(lr, rel=1e-6)
        assert alg.optimizer.param_groups[0]["lr"] is alg._lr  # the optimiser reads the same tensor
    assert alg.learning_rate == pytest.approx(cfg.min_learning_rate, rel=1e-6)
    alg.learning_rate = 3e-4
    state = alg.state_dict()
    assert isinstance(state["optimizer"]["param_groups"][0]["lr"], float)  # a float in the file
    # A float-LR, foreach Adam's state (the optimiser before) with a step taken: it loads, and the next step runs.
    old = torch.optim.Adam(ac.parameters(), lr=2e-4)
    for prm in ac.parameters():
        prm.grad = torch.ones_like(prm)
    old.step()
    for legacy in (state, dict(state, optimizer=old.state_dict(), learning_rate=2e-4)):
        new = PPO(ActorCritic(2, 3, PolicyConfig(actor_hidden=(8,), critic_hidden=(8,))), cfg, num_envs=4, num_steps=2)
        new.load_state_dict(legacy)
        assert new.learning_rate == pytest.approx(legacy["learning_rate"], rel=1e-6)
        before = [p.detach().clone() for p in new.actor_critic.parameters()]
        for prm in new.actor_critic.parameters():
            prm.grad = torch.ones_like(prm)
        new.optimizer.step()
        moved = max(float((p.detach() - b).abs().max()) for p, b in zip(new.actor_critic.parameters(), before))
        assert 0.0 < moved < 10 * legacy["learning_rate"]


def test_evaluate_shares_the_motion_encoder_and_matches_separate_heads():
    """``evaluate`` runs the motion encoder once for both heads: the mean, the std, V(s) and every parameter's
    gradient of a loss on both are those of the actor and the critic each run on their own trunk input."""
    torch.manual_seed(0)
    cfg = PolicyConfig(actor_hidden=(16,), critic_hidden=(16,), motion_encoder_start=3, motion_latent_dim=4)
    ac = ActorCritic(11, 2, cfg)
    nobs = torch.randn(32, 11)
    dist, values = ac.evaluate(nobs)
    assert dist.mean.shape == (32, 2) and values.shape == (32,)
    loss = dist.log_prob(torch.zeros(32, 2)).sum() + values.square().sum()
    shared = torch.autograd.grad(loss, list(ac.parameters()))
    mu = ac.actor(ac._trunk_input(nobs))
    ref_values = ac.critic(ac._trunk_input(nobs)).squeeze(-1)
    torch.testing.assert_close(dist.mean, mu)
    torch.testing.assert_close(dist.stddev, ac.log_std.exp().expand_as(mu))
    torch.testing.assert_close(values, ac.value(nobs))
    ref = torch.distributions.Normal(mu, ac.log_std.exp().expand_as(mu))
    ref_loss = ref.log_prob(torch.zeros(32, 2)).sum() + ref_values.square().sum()
    for g, r in zip(shared, torch.autograd.grad(ref_loss, list(ac.parameters()))):
        torch.testing.assert_close(g, r)
    assert float(shared[list(dict(ac.named_parameters())).index("motion_encoder.0.weight")].abs().sum()) > 0


def _small_ppo(device: str, anchor: bool, **flags) -> PPO:
    """A fresh PPO of 64 worlds with a motion encoder (seeded: two calls give the same networks), PPOConfig ``flags``;
    its anchor, if any, covers the even worlds."""
    torch.manual_seed(0)
    pcfg = PolicyConfig(actor_hidden=(64, 32), critic_hidden=(64, 32), motion_encoder_start=4, motion_latent_dim=8)
    cfg = PPOConfig(anchor_coef=0.5 if anchor else 0.0, **flags)
    alg = PPO(ActorCritic(20, 3, pcfg), cfg, num_envs=64, num_steps=8, device=device)
    if anchor:
        alg.set_anchor(ActorCritic(20, 3, pcfg), lambda: torch.arange(64, device=device) % 2 == 0)
    return alg


def _filled_ppo(device: str, graph: bool, anchor: bool) -> PPO:
    """A PPO whose storage holds one synthetic rollout (seeded: two calls give the same)."""
    alg = _small_ppo(device, anchor, cuda_graph_update=graph)
    g = torch.Generator().manual_seed(1)
    for _ in range(8):
        alg.act(torch.randn(64, 20, generator=g).to(device))
        dones = (torch.rand(64, generator=g) < 0.1).float()
        alg.process_env_step(torch.randn(64, generator=g).to(device), dones.to(device), {})
    alg.compute_returns(torch.randn(64, 20, generator=g).to(device))
    return alg


@pytest.mark.cuda
@pytest.mark.parametrize("anchor", [False, True])
def test_cuda_graph_update_matches_the_eager_update(anchor):
    """The update replayed from a CUDA graph (PPOConfig.cuda_graph_update) takes the steps of the eager update:
    the same parameters, learning rate and statistics after two updates (the second all replays), and after a
    checkpoint is loaded into it (the graph is captured again)."""
    if not torch.cuda.is_available():
        pytest.skip("torch has no CUDA")
    runs = {}
    for graph in (False, True):
        alg = _filled_ppo("cuda", graph, anchor)
        stats = []
        for k in range(2):
            torch.manual_seed(10 + k)  # the minibatch permutations
            stats.append(alg.update())  # the second update runs on the same rollout buffers again
        runs[graph] = (alg, stats)
    (eager, s_eager), (graphed, s_graph) = runs[False], runs[True]
    assert graphed._graph is not None and graphed._graph.replays == 2 * 20 - 3  # 3 warm-up steps, then replays
    for a, b in zip(graphed.actor_critic.parameters(), eager.actor_critic.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    for se, sg in zip(s_eager, s_graph):
        assert se.keys() == sg.keys() and ("anchor_kl" in se) == anchor
        for key in se:
            assert sg[key] == pytest.approx(se[key], rel=1e-4, abs=1e-6), key
    # A checkpoint loaded into the graphed PPO replaces Adam's state tensors: the next update captures anew.
    graphed.load_state_dict(copy.deepcopy(eager.state_dict()))  # Adam's loader keeps the tensors it is given
    assert graphed._graph is None
    torch.manual_seed(12)
    after_graph = graphed.update()
    torch.manual_seed(12)
    after_eager = eager.update()
    assert after_graph["kl"] == pytest.approx(after_eager["kl"], rel=1e-4, abs=1e-7)
    for a, b in zip(graphed.actor_critic.parameters(), eager.actor_critic.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_graphed_step_needs_cuda():
    with pytest.raises(ValueError, match="CUDA"):
        GraphedStep(lambda idx: None, torch.zeros(8, dtype=torch.long))


def test_act_step_with_given_noise_is_the_reparameterised_sample():
    """The graphed act's arithmetic, checked on the CPU: with standard-normal ``noise`` the step draws nothing and
    acts a = mu + sigma * noise, whose stored log-probability is that of N(mu, sigma) at a."""
    alg = _small_ppo("cpu", False)
    obs, noise = torch.randn(16, 20, generator=torch.Generator().manual_seed(2)), torch.randn(16, 3)
    state = torch.get_rng_state()
    alg._act_step(obs, True, noise)
    assert torch.equal(torch.get_rng_state(), state)  # no draw from the global generator
    out = alg._act_out
    torch.testing.assert_close(out["actions"], out["mu"] + out["sigma"] * noise)
    lp = torch.distributions.Normal(out["mu"], out["sigma"]).log_prob(out["actions"]).sum(-1)
    torch.testing.assert_close(out["log_probs"], lp)


def test_graphed_step_checks_its_inputs():
    with pytest.raises(ValueError, match="at least one input"):
        GraphedStep(lambda: None)


def test_cuda_graph_act_is_the_eager_act_on_the_cpu():
    """On the CPU ``cuda_graph_act`` changes nothing: the same samples, statistics and stored fields."""
    runs = {}
    for graph in (False, True):
        alg, g = _small_ppo("cpu", True, cuda_graph_act=graph), torch.Generator().manual_seed(1)
        torch.manual_seed(5)
        outs = []
        for _ in range(3):
            alg.act(torch.randn(64, 20, generator=g))
            outs.append({k: v.clone() for k, v in alg._pending.items()})
        assert alg._act_graph is None
        runs[graph] = (outs, alg.actor_critic.obs_normalizer.mean.clone())
    for a, b in zip(runs[False][0], runs[True][0]):
        assert a.keys() == b.keys() and {"anchor_mu", "anchor_w", "log_probs"} <= a.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k
    assert torch.equal(runs[False][1], runs[True][1])


@pytest.mark.cuda
@pytest.mark.parametrize("anchor", [False, True])
def test_cuda_graph_store_fills_the_storage_as_the_eager_step(anchor):
    """The act graph that also writes the storage (PPOConfig.cuda_graph_store): after a rollout with the same
    observations, rewards and dones, its storage holds what the eager act and process_env_step store, to the
    graph's rounding (actions and log-probabilities: of its own noise, so compared with the stored means, stds and
    each other), over two rollouts (the cursor restarts at the clear)."""
    if not torch.cuda.is_available():
        pytest.skip("torch has no CUDA")
    algs = {graph: _small_ppo("cuda", anchor, cuda_graph_act=graph, cuda_graph_store=graph) for graph in (False, True)}
    g = torch.Generator().manual_seed(4)
    for _rollout in range(2):
        for _ in range(8):
            obs = torch.randn(64, 20, generator=g).cuda()
            rewards, dones = torch.randn(64, generator=g).cuda(), (torch.rand(64, generator=g) < 0.1).float().cuda()
            infos = {"time_outs": (torch.rand(64, generator=g) < 0.05).float().cuda()}
            for alg in algs.values():
                alg.act(obs)
                alg.process_env_step(rewards, dones, infos)
        eager, graphed = algs[False].storage, algs[True].storage
        assert graphed.step == eager.step == 8 and int(graphed.cursor) == 8
        names = ["observations", "values", "mu", "sigma", "rewards", "dones"] + (
            ["anchor_mu", "anchor_w"] if anchor else []
        )
        for name in names:
            torch.testing.assert_close(getattr(graphed, name), getattr(eager, name), rtol=1e-5, atol=1e-5)
        lp = torch.distributions.Normal(graphed.mu, graphed.sigma).log_prob(graphed.actions).sum(-1)
        torch.testing.assert_close(graphed.log_probs, lp, rtol=1e-5, atol=1e-5)
        assert not torch.equal(graphed.actions[-1], graphed.actions[-2])  # each replay's own row
        for alg in algs.values():
            alg.storage.clear()
    assert algs[True]._act_graph.replays == 16 - 3


@pytest.mark.cuda
@pytest.mark.parametrize("anchor", [False, True])
def test_cuda_graph_act_matches_the_eager_act(anchor):
    """The rollout's act replayed from a CUDA graph (PPOConfig.cuda_graph_act): the same normaliser statistics,
    normalised observations, values, means, stds and anchor fields as the eager act on the same observations;
    actions are draws of the graph's own Gaussian (their log-probabilities agree with them) and fresh at every
    replay."""
    if not torch.cuda.is_available():
        pytest.skip("torch has no CUDA")
    algs = {graph: _small_ppo("cuda", anchor, cuda_graph_act=graph) for graph in (False, True)}
    g = torch.Generator().manual_seed(3)
    z = []
    for _ in range(8):
        obs = torch.randn(64, 20, generator=g).cuda()
        outs = {}
        for graph, alg in algs.items():
            alg.act(obs)
            outs[graph] = {k: v.clone() for k, v in alg._pending.items()}
        eager, graphed = outs[False], outs[True]
        assert eager.keys() == graphed.keys() and ("anchor_mu" in eager) == anchor
        for k in eager.keys() - {"actions", "log_probs"}:
            torch.testing.assert_close(graphed[k], eager[k], rtol=1e-5, atol=1e-6)
        lp = torch.distributions.Normal(graphed["mu"], graphed["sigma"]).log_prob(graphed["actions"]).sum(-1)
        torch.testing.assert_close(graphed["log_probs"], lp, rtol=1e-5, atol=1e-5)
        z.append((graphed["actions"] - graphed["mu"]) / graphed["sigma"])
    assert algs[True]._act_graph is not None and algs[True]._act_graph.replays == 8 - 3  # 3 warm-ups
    norms = [algs[graph].actor_critic.obs_normalizer for graph in (True, False)]
    for name in ("mean", "var", "count"):
        torch.testing.assert_close(getattr(norms[0], name), getattr(norms[1], name))
    replayed = torch.stack(z[3:])  # (5, 64, 3) standard-normal noise of the replays
    assert all(not torch.equal(replayed[i], replayed[i + 1]) for i in range(4))  # new noise per replay
    assert abs(float(replayed.mean())) < 0.15 and 0.85 < float(replayed.std()) < 1.15
