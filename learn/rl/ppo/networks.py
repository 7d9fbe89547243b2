"""Networks for PPO: MLP, Gaussian actor with state-independent log-std, critic, and an empirical
observation normaliser with mergeable running statistics."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.distributions import Normal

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


class EmpiricalNormalizer(nn.Module):
    """y = (x - mean) / sqrt(var + eps), with mean/var estimated from all samples seen so far.

    Statistics are float64 buffers (so they travel in ``state_dict``). ``update`` folds in a batch
    with Chan et al.'s parallel formula; ``merge`` folds in another estimate (mean_b, var_b, n_b),
    e.g. one all-reduced from other GPUs:

        n = n_a + n_b,  d = mean_b - mean_a,
        mean = mean_a + d n_b / n,
        var  = (var_a n_a + var_b n_b + d^2 n_a n_b / n) / n        (population variances).
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, shape: int | tuple[int, ...], eps: float = 1e-8, clip: float | None = None):
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.eps = eps
        self.clip = clip
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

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

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold in a batch x (..., *shape): every leading index is one sample."""
        x = x.detach().to(torch.float64).reshape(-1, *self.mean.shape)
        n = x.shape[0]
        if n == 0:
            return
        self.merge(x.mean(0), x.var(0, unbiased=False), n)

    @torch.no_grad()
    def merge(self, mean_b: torch.Tensor, var_b: torch.Tensor, count_b: float | torch.Tensor) -> None:
        """Fold in another running estimate (population variance ``var_b`` over ``count_b`` samples)."""
        n_b = torch.as_tensor(count_b, dtype=torch.float64, device=self.count.device)
        if float(n_b) <= 0:
            return
        mean_b = mean_b.to(self.mean)
        var_b = var_b.to(self.var)
        n_a = self.count
        n = n_a + n_b
        d = mean_b - self.mean
        new_mean = self.mean + d * (n_b / n)
        new_var = (self.var * n_a + var_b * n_b + d.square() * (n_a * n_b / n)) / n
        self.mean.copy_(new_mean)
        self.var.copy_(new_var)
        self.count.copy_(n)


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

    ``distribution``/``value`` take *normalised* observations (what the storage holds);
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

    def distribution(self, nobs: torch.Tensor) -> Normal:
        mu = self.actor(self._trunk_input(nobs))
        return Normal(mu, self.log_std.exp().expand_as(mu))

    def value(self, nobs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.critic(self._trunk_input(nobs)).squeeze(-1)

    @torch.no_grad()
    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action (the mean) for raw observations: what the frozen controller runs."""
        return self.actor(self._trunk_input(self.normalize(obs)))
