"""Networks for PPO: MLP, Gaussian actor with state-independent log-std, critic, and an empirical
observation normaliser with mergeable running statistics."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Normal

from robotmdm.learn.normalization import RunningMeanVar
from robotmdm.robot.errors import InputError

_ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}


def activation(name: str) -> nn.Module:
    try:
        return _ACTIVATIONS[name]()
    except KeyError:
        raise InputError(f"activation: unknown {name!r}, expected one of {sorted(_ACTIVATIONS)}") from None


class MLP(nn.Sequential):
    """in -> [Linear, act] x len(hidden) -> Linear -> out. ``out_gain`` scales the last layer's init."""

    def __init__(self, n_in: int, n_out: int, hidden: tuple[int, ...], act: str = "elu", out_gain: float = 1.0):
        layers: list[nn.Module] = []
        d = n_in
        for h in hidden:
            layers += [nn.Linear(d, h), activation(act)]
            d = h
        last = nn.Linear(d, n_out)
        with torch.no_grad():
            last.weight.mul_(out_gain)
            last.bias.zero_()
        layers.append(last)
        super().__init__(*layers)


class EmpiricalNormalizer(RunningMeanVar):
    """y = (x - mean) / sqrt(var + eps), with mean/var estimated from all samples seen so far
    (:class:`robotmdm.learn.normalization.RunningMeanVar`: float64 buffers, mergeable estimates).

    The PPO observation normaliser: observations mix proprioception and the reference window, and
    the shipped policy was trained with exactly this rule. Motion-feature models (the critic) use
    :class:`robotmdm.learn.normalization.FeatureNormalizer` instead.
    """

    def __init__(self, shape: int | tuple[int, ...], eps: float = 1e-8, clip: float | None = None):
        super().__init__(shape)
        self.eps = eps
        self.clip = clip

    @property
    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + self.eps)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
        if self.clip is not None:
            y = y.clamp(-self.clip, self.clip)
        return y

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.std.to(y.dtype) + self.mean.to(y.dtype)


@dataclass
class PolicyConfig:
    """Actor-critic architecture."""

    actor_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the actor MLP."""
    critic_hidden: tuple[int, ...] = (512, 256, 128)
    """Hidden layer widths of the critic MLP."""
    activation: str = "elu"
    """Hidden activation: elu, relu, tanh or silu."""
    init_noise_std: float = 1.0
    """Initial action standard deviation (state-independent, learned as log-std)."""
    normalize_obs: bool = True
    """Normalise observations with running mean/std (updated during rollouts)."""
    motion_encoder_start: int = -1
    """First observation column of the reference window m_t. When >= 0, obs[:, start:] goes
    through a motion encoder (a VMP-like latent, trained with the policy) whose output replaces
    it at the input of the actor and of the value MLP; -1: plain MLPs on the whole observation."""
    motion_encoder_hidden: tuple[int, ...] = (256,)
    """Hidden layer widths of the motion encoder."""
    motion_latent_dim: int = 64
    """Size of the motion latent."""


class ActorCritic(nn.Module):
    """pi(a | s) = N(mu(s), diag(exp(log_std))^2) and V(s), sharing one observation normaliser.

    ``evaluate``/``value`` take *normalised* observations (what the storage holds);
    ``policy`` takes raw observations (deployment: normalise, then the mean action).
    """

    def __init__(self, num_obs: int, num_actions: int, config: PolicyConfig | None = None):
        super().__init__()
        cfg = config or PolicyConfig()
        self.config = cfg
        self.num_obs, self.num_actions = num_obs, num_actions
        self.obs_normalizer: nn.Module = EmpiricalNormalizer(num_obs) if cfg.normalize_obs else nn.Identity()
        start = int(cfg.motion_encoder_start)
        if not -1 <= start < num_obs:
            raise ValueError(f"motion_encoder_start {start} outside the {num_obs} observation columns")
        self.motion_encoder: nn.Module | None = None
        trunk_in = num_obs
        if start >= 0:
            self.motion_encoder = MLP(
                num_obs - start, cfg.motion_latent_dim, tuple(cfg.motion_encoder_hidden), cfg.activation
            )
            trunk_in = start + cfg.motion_latent_dim
        self.actor = MLP(trunk_in, num_actions, tuple(cfg.actor_hidden), cfg.activation, out_gain=0.01)
        self.critic = MLP(trunk_in, 1, tuple(cfg.critic_hidden), cfg.activation)
        self.log_std = nn.Parameter(torch.full((num_actions,), float(torch.log(torch.tensor(cfg.init_noise_std)))))

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return self.obs_normalizer(obs)

    def update_normalizer(self, obs: torch.Tensor) -> None:
        if isinstance(self.obs_normalizer, EmpiricalNormalizer):
            self.obs_normalizer.update(obs)

    def _trunk_input(self, nobs: torch.Tensor) -> torch.Tensor:
        """Normalised observation with the reference window replaced by its motion latent."""
        if self.motion_encoder is None:
            return nobs
        start = self.config.motion_encoder_start
        return torch.cat([nobs[..., :start], self.motion_encoder(nobs[..., start:])], dim=-1)

    def value(self, nobs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.critic(self._trunk_input(nobs)).squeeze(-1)

    def evaluate(self, nobs: torch.Tensor) -> tuple[Normal, torch.Tensor]:
        """``(pi(. | s), V(s))`` for normalised observations, shapes (batch, actions) and (batch,): the motion encoder
        runs once for both heads (one encoder pass, forward and backward, fewer per batch than one call per head; its
        gradient is the sum of both heads', as before)."""
        x = self._trunk_input(nobs)
        mu = self.actor(x)
        # validate_args=False: torch's argument checks (``if not valid.all()``) read a device value
        # back, a host synchronisation per construction and per log_prob (every step, every minibatch).
        return Normal(mu, self.log_std.exp().expand_as(mu), validate_args=False), self.critic(x).squeeze(-1)

    @torch.no_grad()
    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the mean) for raw observations: what the frozen controller runs."""
        return self.actor(self._trunk_input(self.normalize(obs)))
