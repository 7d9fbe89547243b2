"""Rollout storage for on-policy learning, and generalised advantage estimation (GAE)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016) over a (T, N) rollout.

    rewards, values, dones: (T, N); last_values: (N,), V(s_T) of the observation after the last
    step. ``dones[t]`` means the episode ended with transition t (s_{t+1} belongs to a new episode),
    so nothing flows back across it:

        delta_t = r_t + gamma V(s_{t+1}) (1 - done_t) - V(s_t)
        A_t     = delta_t + gamma lambda (1 - done_t) A_{t+1},     A_T = 0
        R_t     = A_t + V(s_t)                                  (the TD(lambda) return)

    Time-outs are handled by the caller (PPO adds gamma V(s_t) to the reward of a truncated
    transition before it gets here). Returns (advantages, returns), both (T, N), in rewards' dtype.
    """
    num_steps = rewards.shape[0]
    not_done = 1.0 - dones.to(rewards.dtype)
    values = values.to(rewards.dtype)
    next_values = torch.cat([values[1:], last_values.to(rewards.dtype).unsqueeze(0)], dim=0)
    deltas = rewards + gamma * next_values * not_done - values
    advantages = torch.zeros_like(rewards)
    a_next = torch.zeros_like(rewards[0])
    for t in reversed(range(num_steps)):  # A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}
        a_next = deltas[t] + gamma * lam * not_done[t] * a_next
        advantages[t] = a_next
    return advantages, advantages + values


@dataclass
class Batch:
    """One minibatch of flattened transitions."""

    observations: torch.Tensor
    actions: torch.Tensor
    values: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor
    log_probs: torch.Tensor
    mu: torch.Tensor
    sigma: torch.Tensor
    anchor_mu: torch.Tensor | None = None
    """The anchor policy's mean action (PPO.set_anchor), or None."""
    anchor_w: torch.Tensor | None = None
    """Weight of each sample in the anchor term (1: anchored, 0: free), or None."""


class RolloutStorage:
    """Fixed-size (num_steps, num_envs) buffers for one rollout of the current policy.

    Observations are stored as the policy saw them (already normalised). A step is written either at once
    (:meth:`add`) or in two parts: what the policy produced (:meth:`write_act`, at the device-side :attr:`cursor`, so
    that a CUDA graph can replay it), then what the environment returned (:meth:`add_outcome`, which advances both
    counters).
    """

    def __init__(self, num_envs: int, num_steps: int, num_obs: int, num_actions: int, device="cpu"):
        self.num_envs, self.num_steps, self.device = num_envs, num_steps, torch.device(device)
        z = lambda *s: torch.zeros(num_steps, num_envs, *s, device=self.device)  # noqa: E731
        self.observations = z(num_obs)
        self.actions = z(num_actions)
        self.mu = z(num_actions)
        self.sigma = z(num_actions)
        self.rewards = z()
        self.dones = z()
        self.values = z()
        self.log_probs = z()
        self.advantages = z()
        self.returns = z()
        self.anchor_mu: torch.Tensor | None = None
        self.anchor_w: torch.Tensor | None = None
        self.step = 0
        self.cursor = torch.zeros(1, dtype=torch.long, device=self.device)
        """The next step's index on the device (== :attr:`step`): where :meth:`write_act` writes without a host
        value, so that a captured step writes each replay to the next row."""

    def enable_anchor(self) -> None:
        """Also keep the anchor policy's mean action and the anchor weight of every sample."""
        n_act = self.actions.shape[-1]
        self.anchor_mu = torch.zeros(self.num_steps, self.num_envs, n_act, device=self.device)
        self.anchor_w = torch.zeros(self.num_steps, self.num_envs, device=self.device)

    def add(self, obs, actions, rewards, dones, values, log_probs, mu, sigma, anchor_mu=None, anchor_w=None) -> None:
        """Store one whole step: (num_envs, ...) tensors of the policy's step and the environment's outcome."""
        self.check_room()
        t = self.step
        self.observations[t].copy_(obs)
        self.actions[t].copy_(actions)
        self.values[t].copy_(values)
        self.log_probs[t].copy_(log_probs)
        self.mu[t].copy_(mu)
        self.sigma[t].copy_(sigma)
        if self.anchor_mu is not None:
            if anchor_mu is None or anchor_w is None:
                raise RuntimeError("RolloutStorage: anchor enabled, add() needs anchor_mu and anchor_w")
            self.anchor_mu[t].copy_(anchor_mu)
            self.anchor_w[t].copy_(anchor_w)
        self.add_outcome(rewards, dones)

    def write_act(self, obs, actions, values, log_probs, mu, sigma, anchor_mu=None, anchor_w=None) -> None:
        """The policy's part of the next step, written at :attr:`cursor` (no host value read: capturable); the step
        counts once :meth:`add_outcome` stores its rewards and dones. The caller checks for room first
        (:meth:`check_room`, on the host, before a replay)."""
        at = self.cursor
        fields = [(self.observations, obs), (self.actions, actions), (self.values, values),
                  (self.log_probs, log_probs), (self.mu, mu), (self.sigma, sigma)]  # fmt: skip
        if self.anchor_mu is not None:
            if anchor_mu is None or anchor_w is None:
                raise RuntimeError("RolloutStorage: anchor enabled, write_act() needs anchor_mu and anchor_w")
            fields += [(self.anchor_mu, anchor_mu), (self.anchor_w, anchor_w)]
        for buf, x in fields:
            buf.index_copy_(0, at, x.unsqueeze(0))

    def add_outcome(self, rewards, dones) -> None:
        """The environment's part of the step (num_envs,) at :attr:`step`, after its policy part; advances the step."""
        self.check_room()
        t = self.step
        self.rewards[t].copy_(rewards)
        self.dones[t].copy_(dones)
        self.step += 1
        self.cursor.fill_(self.step)

    def has_room(self) -> bool:
        return self.step < self.num_steps

    def check_room(self) -> None:
        """RuntimeError when every step of the rollout is stored."""
        if not self.has_room():
            raise RuntimeError("RolloutStorage is full: call clear() after update()")

    def clear(self) -> None:
        self.step = 0
        self.cursor.zero_()

    def compute_returns(self, last_values: torch.Tensor, gamma: float, lam: float, normalize: bool = True) -> None:
        """GAE over the whole rollout (see :func:`compute_gae`); optionally standardise advantages."""
        adv, ret = compute_gae(self.rewards, self.values, self.dones, last_values, gamma, lam)
        self.returns.copy_(ret)
        if normalize:  # A <- (A - mean A) / (std A + 1e-8), over the whole rollout
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        self.advantages.copy_(adv)

    def minibatch_indices(self, num_mini_batches: int, num_epochs: int) -> Iterator[torch.Tensor]:
        """``num_epochs`` passes over a fresh random permutation of the num_steps * num_envs flat samples, in
        ``num_mini_batches`` chunks: index tensors of shape (n // num_mini_batches,), for :meth:`batch`."""
        n = self.num_envs * self.num_steps
        size = n // num_mini_batches
        for _ in range(num_epochs):
            perm = torch.randperm(n, device=self.device)
            for i in range(num_mini_batches):
                yield perm[i * size : (i + 1) * size]

    def batch(self, idx: torch.Tensor) -> Batch:
        """The flat samples ``idx`` (shape (B,)) of every buffer: a gather into new tensors, so the same call on a
        fixed index tensor can be captured in a CUDA graph (the buffers never move)."""
        fields = (
            self.observations,
            self.actions,
            self.values,
            self.advantages,
            self.returns,
            self.log_probs,
            self.mu,
            self.sigma,
        )
        if self.anchor_mu is not None:
            fields += (self.anchor_mu, self.anchor_w)
        return Batch(*(f.flatten(0, 1).index_select(0, idx) for f in fields))

    def minibatches(self, num_mini_batches: int, num_epochs: int) -> Iterator[Batch]:
        """The batches of :meth:`minibatch_indices`."""
        for idx in self.minibatch_indices(num_mini_batches, num_epochs):
            yield self.batch(idx)
