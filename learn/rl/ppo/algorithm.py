"""Proximal policy optimisation (Schulman et al. 2017), as rsl_rl structures it.

Per iteration the runner calls ``act(obs)`` and ``process_env_step(rewards, dones, infos)`` for
``num_steps`` steps, then ``compute_returns(last_obs)`` and ``update() -> dict``.

In a torch.distributed process group (learn/distributed.py, rsl_rl's multi-GPU scheme) every rank
holds its own rollout; the observation normaliser folds in the batch moments of all ranks, the
gradients are averaged over ranks per minibatch before the clip and the step, and the adaptive
schedule uses the KL averaged over ranks, so the parameters and the learning rate stay identical.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from robotmdm.learn import distributed as ddp
from robotmdm.learn.rl.ppo.graphed_step import GraphedStep
from robotmdm.learn.rl.ppo.networks import ActorCritic, EmpiricalNormalizer
from robotmdm.learn.rl.ppo.storage import RolloutStorage


@dataclass
class PPOConfig:
    """PPO hyper-parameters (defaults: rsl_rl's legged-robot settings)."""

    gamma: float = 0.99
    """Discount factor."""
    lam: float = 0.95
    """GAE lambda."""
    clip_param: float = 0.2
    """Ratio clip epsilon of the surrogate, also the value-clip range."""
    use_clipped_value_loss: bool = True
    """Clip the value update around the rollout's values (PPO2 style)."""
    value_loss_coef: float = 1.0
    """Weight of the value loss."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus."""
    num_learning_epochs: int = 5
    """Passes over each rollout."""
    num_mini_batches: int = 4
    """Minibatches per pass."""
    learning_rate: float = 1e-3
    """Initial Adam learning rate."""
    schedule: str = "adaptive"
    """'adaptive' (scale the learning rate to keep KL near desired_kl) or 'fixed'."""
    desired_kl: float = 0.01
    """Target KL(old || new) per minibatch for the adaptive schedule."""
    min_learning_rate: float = 1e-5
    """Lower bound of the adaptive learning rate."""
    max_learning_rate: float = 1e-2
    """Upper bound of the adaptive learning rate."""
    max_grad_norm: float = 1.0
    """Global gradient-norm clip."""
    normalize_advantages: bool = True
    """Standardise advantages over each rollout."""
    cuda_graph_update: bool = True
    """On CUDA (one process), replay each minibatch step of the update from a CUDA graph (learn/rl/ppo/
    graphed_step.py): the same maths without the host's per-kernel launch cost (3.9x faster updates at 4,096
    worlds on an H200, docs/RESULTS.md session 30). No effect on the CPU or in a process group."""
    cuda_graph_act: bool = True
    """On CUDA (one process), replay the rollout's ``act`` (normaliser update, actor and critic forward, sampling,
    log-probabilities, the anchor's mean) from a CUDA graph: each policy step's inference at one launch (collection
    1.27x faster at 4,096 worlds on an H100, fine-tunes 1.30x: docs/RESULTS.md, session 32). No effect on the CPU or
    in a process group."""
    cuda_graph_store: bool = False
    """With the graphed act: its graph also writes the step's observations, actions, values, log-probabilities,
    means, stds (and anchor fields) into the rollout storage, at the storage's device-side cursor, so that
    :meth:`process_env_step` is left the rewards and dones (about ten small eager launches fewer per policy step;
    bench/ppo_throughput.py's ``collection_graph_store`` row). Off until a card has measured it."""
    anchor_coef: float = 0.0
    """Weight c_a of the anchor term (a behaviour-regularised fine-tune, see :meth:`PPO.set_anchor`):
    L += c_a E_w[KL(pi_anchor(.|s) || pi(.|s))] over the samples the anchor's mask selects. 0: off."""


class PPO:
    """Clipped-surrogate PPO with value clipping, entropy bonus, adaptive LR and grad-norm clip."""

    def __init__(
        self,
        actor_critic: ActorCritic,
        config: PPOConfig,
        num_envs: int,
        num_steps: int,
        device: str | torch.device = "cpu",
    ):
        self.cfg = config
        self.device = torch.device(device)
        self.actor_critic = actor_critic.to(self.device)
        # The learning rate lives on the device and the adaptive rule of :meth:`update` runs there: reading each
        # minibatch's KL on the host to decide it stalled the queue once per minibatch (the optimiser step waited
        # for the host, the host for the GPU). A tensor LR needs Adam's fused implementation (CPU and CUDA).
        self._lr = torch.tensor(float(config.learning_rate), dtype=torch.float32, device=self.device)
        self.optimizer = torch.optim.Adam(self.actor_critic.parameters(), lr=self._lr, fused=True)
        self.storage = RolloutStorage(num_envs, num_steps, actor_critic.num_obs, actor_critic.num_actions, self.device)
        self._pending: dict[str, torch.Tensor] | None = None
        self._pending_stored = False  # the last act's graph wrote its outputs into the storage (cuda_graph_store)
        self.anchor: ActorCritic | None = None
        self._anchor_mask = None
        self._sums: torch.Tensor | None = None
        self._graph: GraphedStep | None = None
        self._act_graph: GraphedStep | None = None
        self._act_graph_stores = False  # the act graph writes into the storage (cuda_graph_store at its capture)
        self._act_out: dict[str, torch.Tensor] = {}

    def set_anchor(self, anchor: ActorCritic, mask_fn=None) -> None:
        """Keep the policy near ``anchor`` (a frozen copy of the warm start) where ``mask_fn()`` says.

        Fine-tuning on new motions forgets old ones (catastrophic forgetting): the anchor term
        c_a KL(pi_anchor || pi) on the states of the motions the warm start already tracks keeps its
        actions there, while the other states learn freely. ``anchor`` maps raw observations with its
        own frozen normaliser; ``mask_fn()`` -> (num_envs,) bool or float, called before every act
        (None: every sample). With Gaussians of state-independent std,

            KL(N(mu_a, s_a) || N(mu, s)) = sum_i log(s_i / s_a,i) + (s_a,i^2 + (mu_a,i - mu_i)^2) / (2 s_i^2) - 1/2.
        """
        if self.cfg.anchor_coef <= 0:
            raise ValueError("set_anchor needs PPOConfig.anchor_coef > 0")
        self._reset_graph()
        self.anchor = anchor.to(self.device).eval()
        for prm in self.anchor.parameters():
            prm.requires_grad_(False)
        self._anchor_mask = mask_fn
        self.storage.enable_anchor()

    # ------------------------------------------------------------------ rollout
    @torch.no_grad()
    def act(self, obs: torch.Tensor, update_normalizer: bool = True) -> torch.Tensor:
        """Sample a ~ pi(. | s) for raw observations (W, num_obs); remembers what the storage needs.

        With ``cuda_graph_act`` on CUDA the work is a replay of one CUDA graph, and the returned actions (and what
        :meth:`process_env_step` stores) are the graph's output tensors, overwritten by the next ``act``: copy them
        to keep them (the env and the storage do)."""
        graphed = self._graphed_act(obs) if update_normalizer else None
        self._pending_stored = graphed is not None and self._act_graph_stores
        if graphed is not None:
            if self._pending_stored:  # the graph writes the next row: there must be one
                self.storage.check_room()
            # The noise is drawn here, eagerly, straight into the graph's input (no sampler inside the capture).
            graphed(obs, graphed.inputs[1].normal_())
        else:
            self._act_step(obs, update_normalizer)
        self._pending = dict(self._act_out)
        return self._pending["actions"]

    def _act_step(self, obs: torch.Tensor, update_normalizer: bool = True, noise: torch.Tensor | None = None) -> None:
        """The work of :meth:`act` on the device, its outputs in ``self._act_out`` (no host reads). ``noise``
        (W, num_actions): standard-normal draws, a = mu + sigma * noise (the graphed act, which draws nothing
        itself: capturable); None: a ~ N(mu, sigma) drawn here (the eager act)."""
        ac = self.actor_critic
        if update_normalizer:
            if ddp.context().enabled and isinstance(ac.obs_normalizer, EmpiricalNormalizer):
                ac.obs_normalizer.merge(*ddp.all_reduce_moments(obs))  # the moments of all ranks' batches
            else:
                ac.update_normalizer(obs)
        nobs = ac.normalize(obs)
        dist, values = ac.evaluate(nobs)
        actions = dist.sample() if noise is None else dist.mean + dist.stddev * noise
        out = dict(
            obs=nobs,
            actions=actions,
            values=values,
            log_probs=dist.log_prob(actions).sum(-1),
            mu=dist.mean,
            sigma=dist.stddev,
        )
        if self.anchor is not None:
            w = self._anchor_mask() if self._anchor_mask is not None else None
            out["anchor_mu"] = self.anchor.policy(obs)
            ones = torch.ones(obs.shape[0], device=self.device)
            out["anchor_w"] = ones if w is None else w.to(self.device, torch.float32)
        self._act_out = out

    def _graphed_act(self, obs: torch.Tensor) -> GraphedStep | None:
        """The CUDA-graph runner of :meth:`_act_step` for observations shaped as ``obs``, made on first use; None
        where ``act`` runs eagerly (the CPU, ``cuda_graph_act`` off, a process group: its all-reduce is not
        captured)."""
        if not (self.cfg.cuda_graph_act and self.device.type == "cuda" and not ddp.context().enabled):
            return None
        store = bool(self.cfg.cuda_graph_store)
        if self._act_graph is None or self._act_graph.input.shape != obs.shape or self._act_graph_stores != store:
            noise = torch.empty(obs.shape[0], self.actor_critic.num_actions, device=self.device)

            def step(o: torch.Tensor, eps: torch.Tensor) -> None:
                self._act_step(o, True, eps)
                if store:  # the storage rows at its device-side cursor: written by every replay
                    out = self._act_out
                    self.storage.write_act(out["obs"], out["actions"], out["values"], out["log_probs"], out["mu"],
                                           out["sigma"], out.get("anchor_mu"), out.get("anchor_w"))  # fmt: skip

            self._act_graph = GraphedStep(step, torch.empty(obs.shape, device=self.device), noise)
            self._act_graph_stores = store
        return self._act_graph

    @torch.no_grad()
    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, infos: dict[str, Any]) -> None:
        """Store the transition of the last ``act``.

        Truncation bootstrap (as rsl_rl): a time-out is not a failure, so the return does not stop
        there. The observation after it already belongs to the next episode, so V(s_{t+1}) is not
        available; it is approximated by V(s_t):  r_t <- r_t + gamma V(s_t) [time_out_t].
        """
        if self._pending is None:
            raise RuntimeError("process_env_step() called without act()")
        p = self._pending
        rewards = rewards.to(self.device, torch.float32).clone()
        time_outs = infos.get("time_outs") if infos else None
        if time_outs is not None:
            rewards += self.cfg.gamma * p["values"] * time_outs.to(self.device, torch.float32)
        if self._pending_stored:  # the act graph wrote the policy's part of the step already
            self.storage.add_outcome(rewards, dones.to(self.device, torch.float32))
            self._pending = None
            return
        self.storage.add(
            p["obs"],
            p["actions"],
            rewards,
            dones.to(self.device, torch.float32),
            p["values"],
            p["log_probs"],
            p["mu"],
            p["sigma"],
            p.get("anchor_mu"),
            p.get("anchor_w"),
        )
        self._pending = None

    @torch.no_grad()
    def compute_returns(self, last_obs: torch.Tensor) -> None:
        """GAE with V(s_T) of the observation after the last step (no normaliser update)."""
        ac = self.actor_critic
        last_values = ac.value(ac.normalize(last_obs))
        self.storage.compute_returns(last_values, self.cfg.gamma, self.cfg.lam, self.cfg.normalize_advantages)

    # ------------------------------------------------------------------ update
    def update(self) -> dict[str, float]:
        """Minibatch epochs of the PPO loss; returns means over minibatches.

        L = L_surr + c_v L_value - c_e H, with ratio rho = pi(a|s) / pi_old(a|s) and advantage A:
            L_surr  = E[ max(-A rho, -A clip(rho, 1 - eps, 1 + eps)) ]
            L_value = E[ max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2) ]
        Adaptive LR: KL(old || new) of the diagonal Gaussians per minibatch,
            KL = sum_i log(s_i / s_old,i) + (s_old,i^2 + (mu_old,i - mu_i)^2) / (2 s_i^2) - 1/2,
        lr /= 1.5 if KL > 2 kl*, lr *= 1.5 if KL < kl* / 2.
        On CUDA with ``cuda_graph_update`` (one process) every minibatch step after the first few is a replay of
        one CUDA graph (learn/rl/ppo/graphed_step.py): the same kernels on the same numbers, launched at once.
        """
        cfg, ac = self.cfg, self.actor_critic
        # Loss sums stay on the device (float64, the same additions as host floats) and are read
        # once at the end: a read per minibatch would stall the queue behind every optimiser step.
        keys = self._stat_keys()
        if self._sums is None or self._sums.numel() != len(keys):
            self._sums = torch.zeros(len(keys), dtype=torch.float64, device=self.device)
        self._sums.zero_()
        graphed = self._graphed_step()
        n = 0
        for idx in self.storage.minibatch_indices(cfg.num_mini_batches, cfg.num_learning_epochs):
            if graphed is not None:
                graphed(idx)
            else:
                self._minibatch_step(idx)
            n += 1
        self.storage.clear()
        # One host read per update: the sums, the learning rate and the mean action std together.
        tail = torch.stack([self._lr.double(), ac.log_std.detach().exp().mean().double()])
        *sums, lr, std = torch.cat([self._sums, tail]).tolist()
        out = {k: v / max(n, 1) for k, v in zip(keys, sums)}
        out["learning_rate"], out["action_std"] = lr, std
        return out

    def _stat_keys(self) -> tuple[str, ...]:
        """Names of the per-minibatch statistics :meth:`_minibatch_step` adds into ``self._sums``, in order."""
        base = ("value_loss", "surrogate_loss", "entropy", "kl", "clip_fraction")
        return base + ("anchor_kl",) if self.anchor is not None else base

    def _minibatch_step(self, idx: torch.Tensor) -> None:
        """One optimiser step on the rollout samples ``idx`` (shape (B,)), all on the device and in place (the
        parameters, Adam's state, the LR tensor, ``self._sums``): what :meth:`update` runs or replays per
        minibatch."""
        cfg, ac = self.cfg, self.actor_critic
        b = self.storage.batch(idx)
        dist, values = ac.evaluate(b.observations)
        log_probs = dist.log_prob(b.actions).sum(-1)
        entropy = dist.entropy().sum(-1).mean()

        with torch.no_grad():
            mu, sigma = dist.mean, dist.stddev
            kl = (
                (torch.log(sigma / b.sigma) + (b.sigma.square() + (b.mu - mu).square()) / (2 * sigma.square()) - 0.5)
                .sum(-1)
                .mean()
            )
            kl = ddp.all_reduce_mean(kl.clone())  # the same KL, hence the same LR, on every rank
        if cfg.schedule == "adaptive" and cfg.desired_kl > 0:
            self._adapt_learning_rate(kl)

        ratio = torch.exp(log_probs - b.log_probs)
        surrogate = torch.max(
            -b.advantages * ratio, -b.advantages * ratio.clamp(1.0 - cfg.clip_param, 1.0 + cfg.clip_param)
        ).mean()
        if cfg.use_clipped_value_loss:
            v_clipped = b.values + (values - b.values).clamp(-cfg.clip_param, cfg.clip_param)
            value_loss = torch.max((values - b.returns).square(), (v_clipped - b.returns).square()).mean()
        else:
            value_loss = (values - b.returns).square().mean()
        loss = surrogate + cfg.value_loss_coef * value_loss - cfg.entropy_coef * entropy
        stats = [value_loss, surrogate, entropy, kl, ((ratio - 1.0).abs() > cfg.clip_param).float().mean()]
        if self.anchor is not None:
            anchor_kl = self._anchor_kl(dist.mean, dist.stddev, b.anchor_mu, b.anchor_w)
            loss = loss + cfg.anchor_coef * anchor_kl
            stats.append(anchor_kl)

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        ddp.all_reduce_grads(ac.parameters())  # mean over ranks (no-op for one process)
        nn.utils.clip_grad_norm_(ac.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        self._sums.add_(torch.stack([t.detach() for t in stats]).double())

    def _graphed_step(self) -> GraphedStep | None:
        """The CUDA-graph runner of :meth:`_minibatch_step`, made on first use; None where the update runs eagerly
        (the CPU, ``cuda_graph_update`` off, or a process group: its all-reduces are not captured)."""
        if not (self.cfg.cuda_graph_update and self.device.type == "cuda" and not ddp.context().enabled):
            return None
        size = self.storage.num_envs * self.storage.num_steps // self.cfg.num_mini_batches
        if self._graph is None or self._graph.input.numel() != size:
            for g in self.optimizer.param_groups:  # Adam refuses capture otherwise; the same maths
                g["capturable"] = True
            self._graph = GraphedStep(self._minibatch_step, torch.zeros(size, dtype=torch.long, device=self.device))
        return self._graph

    def _reset_graph(self) -> None:
        """What the captured steps baked in changed (the anchor term, the optimiser's state tensors): capture again."""
        if self._graph is not None:
            self._graph.reset()
            self.optimizer.zero_grad(set_to_none=True)  # drop the gradients living in the old graph's pool
        self._graph = None
        self._act_graph = None

    def _adapt_learning_rate(self, kl: torch.Tensor) -> None:
        """The adaptive rule of :meth:`update` on the device, in place on the optimiser's LR tensor (no host read):
        lr <- max(lr_min, lr / 1.5) if KL > 2 kl*, min(lr_max, 1.5 lr) if 0 < KL < kl* / 2, else lr."""
        cfg, lr = self.cfg, self._lr
        down = (lr / 1.5).clamp(min=cfg.min_learning_rate)
        up = (lr * 1.5).clamp(max=cfg.max_learning_rate)
        grow = (kl > 0.0) & (kl < 0.5 * cfg.desired_kl)
        lr.copy_(torch.where(kl > 2.0 * cfg.desired_kl, down, torch.where(grow, up, lr)))

    @property
    def learning_rate(self) -> float:
        """The current learning rate (a host read of the device tensor the optimiser uses)."""
        return float(self._lr)

    @learning_rate.setter
    def learning_rate(self, value: float) -> None:
        self._lr.fill_(float(value))

    def _bind_optimizer(self) -> None:
        """After ``optimizer.load_state_dict``: every group steps with the device LR tensor, fused, and its step
        counts on the parameters' device as fused Adam wants (checkpoints of the float-LR optimiser load too)."""
        for g in self.optimizer.param_groups:
            g["lr"], g["fused"], g["foreach"], g["capturable"] = self._lr, True, None, False
        for prm, st in self.optimizer.state.items():
            if "step" in st:
                st["step"] = torch.as_tensor(st["step"], dtype=torch.float32).to(prm.device)

    def _anchor_kl(self, mu, sigma, anchor_mu, weight) -> torch.Tensor:
        """Weighted mean over the minibatch of KL(pi_anchor || pi) (:meth:`set_anchor`); 0 when no
        sample is anchored."""
        s_a = self.anchor.log_std.exp().expand_as(anchor_mu)
        kl = (torch.log(sigma / s_a) + (s_a.square() + (anchor_mu - mu).square()) / (2 * sigma.square()) - 0.5).sum(-1)
        return (kl * weight).sum() / weight.sum().clamp(min=1.0)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        opt = self.optimizer.state_dict()
        for g in opt["param_groups"]:  # a float in the file, as before: the tensor is this process's device's
            g["lr"] = self.learning_rate
            g["capturable"] = False  # a CUDA-graph detail of this process (_graphed_step), not of the run
        return {"model": self.actor_critic.state_dict(), "optimizer": opt, "learning_rate": self.learning_rate}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor_critic.load_state_dict(state["model"])
        self._reset_graph()  # the optimiser's state tensors are replaced below: a captured step would miss them
        self.optimizer.load_state_dict(state["optimizer"])
        self.learning_rate = float(state["learning_rate"])
        self._bind_optimizer()
