"""The batched-environment protocol that :class:`~robotmdm.learn.rl.ppo.runner.OnPolicyRunner` drives.

All tensors live on ``env.device`` and have a leading environment dimension ``num_envs``.
Environments reset themselves: when ``dones[i]`` is set, ``obs[i]`` returned by the same ``step``
is already the first observation of the next episode.

``infos`` (a dict) may hold:

- ``"time_outs"``: bool tensor (num_envs,), True where the episode ended by truncation (time
  limit, end of the motion library) rather than by failure; PPO then bootstraps the value of the
  cut-off future (see ``PPO.process_env_step``). Missing means "no time-outs".
- ``"episode"``: dict term name -> float or tensor, per-term reward sums (or any scalar) of the
  episodes that ended this step; the runner logs their means as ``episode/<term>``.
- ``"log"``: dict name -> float or tensor, any other per-step scalar to log (mean over steps).

For exact resume (``2 x k iterations == 2k iterations``), an environment with internal state
(positions, episode counters, its own random generator) also implements ``state_dict()`` and
``load_state_dict(state)``; the runner stores them in its checkpoints. An environment without
them resumes from a fresh ``reset()``.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch


@runtime_checkable
class VecEnv(Protocol):
    """A batch of ``num_envs`` environments stepped together."""

    num_envs: int
    """Number of parallel environments."""
    num_obs: int
    """Observation size (flat)."""
    num_actions: int
    """Action size (flat)."""
    device: torch.device | str
    """Where the tensors live."""

    def reset(self) -> torch.Tensor:
        """Reset every environment; returns observations (num_envs, num_obs)."""
        ...

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, dict[str, Any]]:
        """Apply actions (num_envs, num_actions); returns (obs, rewards (num_envs,), dones (num_envs,), infos)."""
        ...


@runtime_checkable
class StatefulVecEnv(VecEnv, Protocol):
    """A :class:`VecEnv` whose state can be checkpointed (needed for bit-exact resume)."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
