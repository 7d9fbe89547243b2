"""The tracking environment as a :class:`~robotmdm.learn.rl.ppo.env_api.VecEnv` for PPO.

A thin torch face over :class:`robotmdm.kernels.rollout.Rollout` (the domain-randomised Warp
simulator) and :class:`robotmdm.kernels.tracking.TrackingTask` (observation, reward, termination
and reference-state initialisation, all Warp kernels). Observations, rewards and done flags are
zero-copy torch views of Warp arrays; the only host synchronisation is the one torch itself needs
when the caller reads a value.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from robotmdm.kernels.rollout import Rollout, RolloutConfig
from robotmdm.kernels.tracking import ERROR_TERMS, PROPRIO_DIM, REWARD_TERMS, TrackingConfig, TrackingTask


@dataclass
class TrackingEnvConfig:
    """Configuration of the tracking environment."""

    rollout: RolloutConfig = field(default_factory=lambda: RolloutConfig(self_collision=False))
    """Simulator: worlds, dt, decimation, randomisation, device, seed. Self-collision detection is off by
    default: the tracking task (observation, reward, terminations, RSI) reads none of its statistics, and
    at 16384 worlds on an H100 it was the largest stage of the env step (3.5 of 10.3 ms per policy step,
    docs/RESULTS.md). Turn it on (``RolloutConfig(self_collision=True)``) to read
    ``env.rollout.self_collision_*`` while tracking; the dynamics do not depend on it."""
    task: TrackingConfig = field(default_factory=TrackingConfig)
    """Tracking task: reference window, action scale, episode length, terminations."""


class TrackingEnv:
    """W worlds tracking reference clips. See the module docstring.

    ``obs[:, :PROPRIO_DIM]`` is proprioception, ``obs[:, PROPRIO_DIM:]`` the reference window m_t
    (K x 47), which is also what the critic v(m_t) of Alg. 1 sees.
    """

    def __init__(self, clips: list[np.ndarray], fps: float, config: TrackingEnvConfig | None = None):
        self.config = cfg = config or TrackingEnvConfig()
        self.rollout = Rollout(cfg.rollout)
        self.task = TrackingTask(self.rollout, clips, fps, cfg.task)
        self.num_envs = self.rollout.world_count
        self.num_obs = cfg.task.obs_dim
        self.num_actions = self.rollout.robot.joint_count
        v = self.task.views
        self.device = v["obs"].device
        self._obs, self._reward = v["obs"], v["reward"]
        self._terminated, self._time_out = v["terminated"], v["time_out"]
        self._action, self._terms = v["action"], v["reward_terms"]
        self._episode_return = torch.zeros(self.num_envs, device=self.device)
        self._episode_terms = torch.zeros(self.num_envs, len(REWARD_TERMS), device=self.device)
        self._episode_length = torch.zeros(self.num_envs, device=self.device)

    @property
    def window_slice(self) -> slice:
        """Columns of the observation holding the reference window m_t."""
        return slice(PROPRIO_DIM, self.num_obs)

    def reset(self) -> torch.Tensor:
        self.task.reset()
        self._episode_return.zero_()
        self._episode_terms.zero_()
        self._episode_length.zero_()
        return self._obs.clone()

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """One policy step. No host synchronisation: ``infos["episode"]`` always holds the means
        over the worlds whose episode ended this step, as 0-d device tensors that are NaN when none
        ended (the runner skips those steps)."""
        self._action.copy_(actions.detach())  # from any device (a host tensor to a CUDA env too)
        self._action.clamp_(-10.0, 10.0)
        self.task.step()
        reward = self._reward.clone()
        dones = (self._terminated | self._time_out).bool()
        time_outs = self._time_out.bool()
        self._episode_return += reward
        self._episode_terms += self._terms
        self._episode_length += 1
        # Means over the ended worlds as masked sums / count (0 / 0 = NaN when none ended).
        ended = dones.to(reward.dtype)
        n = ended.sum()
        episode = {
            "return": (self._episode_return * ended).sum() / n,
            "length": (self._episode_length * ended).sum() / n,
        }
        term_means = (self._episode_terms * ended[:, None]).sum(0) / n
        for k, name in enumerate(REWARD_TERMS):
            episode[f"reward_{name}"] = term_means[k]
        episode["fall_rate"] = (self._terminated.to(reward.dtype) * ended).sum() / n
        keep = 1.0 - ended
        self._episode_return.mul_(keep)
        self._episode_terms.mul_(keep[:, None])
        self._episode_length.mul_(keep)
        return self._obs.clone(), reward, dones, {"time_outs": time_outs, "log": {}, "episode": episode}

    def tracking_errors(self) -> dict[str, float]:
        """Mean Table-3 tracking errors over every world and step since the last clear."""
        s = self.task.views["error_sum"].sum(0)
        n = max(int(self.task.views["error_count"].sum()), 1)
        return {name: float(s[k]) / n for k, name in enumerate(ERROR_TERMS)}


def make_tracking_env(
    motions: list[np.ndarray], fps: float, task: TrackingConfig, world_count: int, device, randomize: bool, seed: int
) -> TrackingEnv:
    """A :class:`TrackingEnv` of ``world_count`` worlds over ``motions`` (each (n_i, 47) features at
    ``fps`` [Hz]); ``seed`` seeds the simulator's random streams, ``task`` is used as given. Self-collision
    detection is off (:attr:`TrackingEnvConfig.rollout`: nothing in the task reads it)."""
    rollout = RolloutConfig(
        world_count=world_count, device=device, randomize=randomize, seed=seed, self_collision=False
    )
    return TrackingEnv(list(motions), fps, TrackingEnvConfig(rollout=rollout, task=task))
