"""Gaussian diffusion for x0-predicting denoisers: a small scheduler object in the diffusers shape.

Notation (Ho et al. 2020, "DDPM"; Nichol & Dhariwal 2021, "Improved DDPM"; Song et al. 2021, "DDIM"):
training steps t = 0 .. T-1 (index t is the paper's step t + 1), beta_t the noise variance added at
step t, alpha_t = 1 - beta_t, alpha_bar_t = prod_{s <= t} alpha_s.

- Forward process, DDPM Eq. 4:  q(x_t | x_0) = N(sqrt(alpha_bar_t) x_0, (1 - alpha_bar_t) I).
- Cosine schedule, Improved DDPM Eq. 17:  alpha_bar(t) = f(t) / f(0),
  f(t) = cos^2(((t / T) + s) / (1 + s) * pi / 2), s = 0.008, beta_t = 1 - alpha_bar_t / alpha_bar_{t-1}
  clipped to 0.999 (their Sec. 3.2).
- Posterior, DDPM Eqs. 6-7:  q(x_{t-1} | x_t, x_0) = N(mu~_t, beta~_t I),
  mu~_t = sqrt(alpha_bar_{t-1}) beta_t / (1 - alpha_bar_t) x_0
          + sqrt(alpha_t) (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t) x_t,
  beta~_t = (1 - alpha_bar_{t-1}) / (1 - alpha_bar_t) beta_t.
- DDIM, Eq. 12:  x_{t-1} = sqrt(alpha_bar_{t-1}) x_0 + sqrt(1 - alpha_bar_{t-1} - sigma_t^2) eps + sigma_t z,
  sigma_t = eta sqrt((1 - alpha_bar_{t-1}) / (1 - alpha_bar_t)) sqrt(1 - alpha_bar_t / alpha_bar_{t-1}) (Eq. 16);
  eta = 1 gives the DDPM posterior, eta = 0 the deterministic sampler.

With fewer inference steps than training steps (``set_timesteps(n)``, n < T) both samplers stride
over an evenly spaced subset; "t - 1" then means the previous timestep of the subset, and the DDPM
posterior uses alpha_t := alpha_bar_t / alpha_bar_prev, beta_t := 1 - alpha_t of that stride.

The denoiser predicts x_0 (MDM, and RobotMDM's Eq. 6), so ``step`` takes ``model_output`` = x_0.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import torch

from robotmdm.robot.errors import InputError

SAMPLERS = ("ddpm", "ddim")


@dataclass
class SchedulerConfig:
    """Noise schedule and sampler of the motion diffusion model."""

    num_train_timesteps: int = 50
    """Diffusion steps T used in training (RobotMDM: 50; 1000 as in MDM is a config away)."""
    schedule: str = "cosine"
    """Noise schedule: 'cosine' (Nichol & Dhariwal) or 'linear' (Ho et al., rescaled to T)."""
    cosine_s: float = 0.008
    """Offset s of the cosine schedule (Improved DDPM Eq. 17)."""
    max_beta: float = 0.999
    """Upper clip of beta_t, which keeps the last step from being singular."""
    sampler: str = "ddpm"
    """Default sampler at generation: 'ddpm' (ancestral, posterior variance) or 'ddim'."""
    eta: float = 0.0
    """DDIM stochasticity (0: deterministic, 1: DDPM posterior variance)."""

    def validate(self) -> None:
        if self.num_train_timesteps < 1:
            raise InputError(f"num_train_timesteps must be >= 1, got {self.num_train_timesteps}")
        if self.schedule not in ("cosine", "linear"):
            raise InputError(f"schedule must be 'cosine' or 'linear', got {self.schedule!r}")
        if self.sampler not in SAMPLERS:
            raise InputError(f"sampler must be one of {SAMPLERS}, got {self.sampler!r}")
        if not 0.0 <= self.eta <= 1.0:
            raise InputError(f"eta must be in [0, 1], got {self.eta}")


def cosine_alpha_bar(num_steps: int, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """alpha_bar_t for t = 0 .. T-1 of the cosine schedule, float64 (Improved DDPM Eq. 17)."""
    f = lambda u: math.cos((u / num_steps + s) / (1.0 + s) * math.pi / 2.0) ** 2
    # beta_t = 1 - alpha_bar(t + 1) / alpha_bar(t), clipped (their Sec. 3.2); alpha_bar_t = prod (1 - beta).
    betas = torch.tensor([min(1.0 - f(i + 1) / f(i), max_beta) for i in range(num_steps)], dtype=torch.float64)
    return torch.cumprod(1.0 - betas, dim=0)


def linear_alpha_bar(num_steps: int) -> torch.Tensor:
    """Ho et al.'s linear betas 1e-4 .. 0.02 for T = 1000, rescaled to T steps (as in Improved DDPM)."""
    scale = 1000.0 / num_steps
    betas = torch.linspace(scale * 1e-4, scale * 0.02, num_steps, dtype=torch.float64).clamp(max=0.999)
    return torch.cumprod(1.0 - betas, dim=0)


class DiffusionScheduler:
    """Forward noising and reverse steps for an x0-predicting model (the diffusers scheduler shape).

    Usage::

        sched = DiffusionScheduler(SchedulerConfig())
        x_t = sched.add_noise(x0, noise, t)                 # training
        sched.set_timesteps(50)
        x = torch.randn(shape, generator=g)
        for t in sched.timesteps:                           # sampling
            x = sched.step(model(x, t), int(t), x, generator=g)
    """

    def __init__(self, config: SchedulerConfig | None = None):
        self.config = config or SchedulerConfig()
        self.config.validate()
        T = self.config.num_train_timesteps
        if self.config.schedule == "cosine":
            ab = cosine_alpha_bar(T, self.config.cosine_s, self.config.max_beta)
        else:
            ab = linear_alpha_bar(T)
        self.alphas_cumprod = ab
        """alpha_bar_t, float64, shape (T,)."""
        self.betas = 1.0 - ab / torch.cat([ab.new_ones(1), ab[:-1]])
        """beta_t, float64, shape (T,)."""
        self.timesteps = torch.arange(T - 1, -1, -1)
        """Inference timesteps, descending (set by ``set_timesteps``)."""

    @property
    def num_train_timesteps(self) -> int:
        return self.config.num_train_timesteps

    def set_timesteps(self, num_inference_steps: int | None = None) -> torch.Tensor:
        """Choose the descending inference timesteps: all T, or n evenly spaced ones ending at t = 0."""
        T = self.num_train_timesteps
        n = T if num_inference_steps is None else int(num_inference_steps)
        if not 1 <= n <= T:
            raise InputError(f"inference steps must be in [1, {T}], got {num_inference_steps}")
        # Evenly spaced over [0, T-1], always containing T-1 (pure noise) and 0 (the last step to x_0).
        ts = torch.linspace(T - 1, 0, n).round().long() if n > 1 else torch.tensor([T - 1])
        self.timesteps = torch.unique_consecutive(ts)
        return self.timesteps

    def previous_timestep(self, t: int) -> int:
        """The timestep after t in ``timesteps`` (-1 after the last, where alpha_bar_{-1} = 1)."""
        ts = self.timesteps.tolist()
        if t not in ts:
            raise InputError(f"timestep {t} is not in the inference schedule (call set_timesteps)")
        i = ts.index(t)
        return ts[i + 1] if i + 1 < len(ts) else -1

    def _alpha_bar(self, t: int) -> float:
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Sample q(x_t | x_0) (DDPM Eq. 4): x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps.

        ``t``: integer tensor of shape (batch,) (or a scalar); broadcast over the remaining axes.
        """
        t = torch.as_tensor(t, device=x0.device).long()
        ab = self.alphas_cumprod.to(x0.device)[t].to(x0.dtype)
        ab = ab.reshape(ab.shape + (1,) * (x0.dim() - ab.dim()))
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def posterior_mean_variance(self, x0: torch.Tensor, x_t: torch.Tensor, t: int) -> tuple[torch.Tensor, float]:
        """Mean mu~_t and variance beta~_t of q(x_{prev} | x_t, x_0) (DDPM Eqs. 6-7) over the current stride."""
        t_prev = self.previous_timestep(t)
        ab_t, ab_prev = self._alpha_bar(t), self._alpha_bar(t_prev)
        alpha_t = ab_t / ab_prev
        beta_t = 1.0 - alpha_t
        coef_x0 = math.sqrt(ab_prev) * beta_t / (1.0 - ab_t)
        coef_xt = math.sqrt(alpha_t) * (1.0 - ab_prev) / (1.0 - ab_t)
        var = (1.0 - ab_prev) / (1.0 - ab_t) * beta_t
        return coef_x0 * x0 + coef_xt * x_t, var

    def step(
        self,
        model_output: torch.Tensor,
        t: int,
        sample: torch.Tensor,
        generator: torch.Generator | None = None,
        sampler: str | None = None,
        eta: float | None = None,
    ) -> torch.Tensor:
        """One reverse step x_t -> x_{prev} given the model's x_0 prediction. Returns prev_sample."""
        sampler = sampler or self.config.sampler
        eta = self.config.eta if eta is None else eta
        if sampler not in SAMPLERS:
            raise InputError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        t = int(t)
        t_prev = self.previous_timestep(t)
        # 1. alpha_bar of this and of the previous timestep of the inference schedule.
        ab_t, ab_prev = self._alpha_bar(t), self._alpha_bar(t_prev)
        # 2. The model predicts x_0 directly (no clipping: motion features are not bounded).
        x0 = model_output
        if t_prev < 0:
            # Last step: alpha_bar_{-1} = 1, both samplers return the predicted x_0 (variance 0).
            return x0
        noise = torch.randn(sample.shape, generator=generator, dtype=sample.dtype, device=sample.device)
        if sampler == "ddpm":
            # 3a. Ancestral sampling from the posterior q(x_{t-1} | x_t, x_0) (DDPM Eqs. 6-7).
            mean, var = self.posterior_mean_variance(x0, sample, t)
            return mean + math.sqrt(var) * noise
        # 3b. DDIM (Song et al. Eq. 12): the implied noise eps = (x_t - sqrt(alpha_bar_t) x_0) / sqrt(1 - alpha_bar_t),
        eps = (sample - math.sqrt(ab_t) * x0) / math.sqrt(1.0 - ab_t)
        # 4. sigma_t (Eq. 16), then the step to x_{t-1}.
        sigma = eta * math.sqrt((1.0 - ab_prev) / (1.0 - ab_t)) * math.sqrt(1.0 - ab_t / ab_prev)
        direction = math.sqrt(max(1.0 - ab_prev - sigma**2, 0.0)) * eps
        return math.sqrt(ab_prev) * x0 + direction + sigma * noise

    def to_dict(self) -> dict:
        return asdict(self.config)


# Guidance in a limited interval (Kynkaanniemi et al. 2024): the reverse schedule of the guidance scale, and the
# reverse loop itself, shared by every sampler (learn/diffusion/generate.py, editing.py, physdiff.py).
def check_guidance_interval(
    interval: Sequence[float] | None, name: str = "guidance_interval"
) -> tuple[float, float] | None:
    """``interval`` as a (lo, hi) pair of floats with 0 <= lo < hi <= 1 (noise fractions), or None (every step)."""
    if interval is None:
        return None
    vals = tuple(float(v) for v in interval)
    if len(vals) != 2 or not all(math.isfinite(v) for v in vals) or not 0.0 <= vals[0] < vals[1] <= 1.0:
        raise InputError(f"{name}: expected LO HI with 0 <= LO < HI <= 1 (noise fractions), got {interval}")
    return vals[0], vals[1]


def guidance_at(t: int, num_train_timesteps: int, guidance: float, interval: tuple[float, float] | None) -> float:
    """The guidance scale of reverse step t (0 .. T-1): ``guidance`` where the step's noise fraction
    u = (t + 1) / T lies in the interval (lo, hi], else 1 (the conditional prediction); every step when None."""
    if interval is None:
        return guidance
    u = (t + 1) / num_train_timesteps
    return guidance if interval[0] < u <= interval[1] else 1.0


def reverse_loop(
    scheduler: DiffusionScheduler,
    x0_fn: Callable[[torch.Tensor, int], torch.Tensor],
    shape: tuple[int, ...],
    device: torch.device | str,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    x_T: torch.Tensor | None = None,
    progress=None,
) -> torch.Tensor:
    """The reverse process with any x_0 predictor, the one loop every sampler runs: x_T ~ N(0, I) (drawn on the
    generator's device, or the given ``x_T`` of ``shape``), then x_prev = step(x0_fn(x_t, t), t, x_t) over the
    schedule of ``steps``. Returns the last step's output (normalised, ``shape``); ``progress``: a tqdm bar advanced
    once per step."""
    device = torch.device(device)
    gdev = generator.device if generator is not None else device
    scheduler.set_timesteps(steps)
    if x_T is None:
        x = torch.randn(shape, generator=generator, device=gdev).to(device)
    elif tuple(x_T.shape) == tuple(shape):
        x = x_T.to(device)
    else:
        raise InputError(f"x_T: expected initial noise of shape {tuple(shape)}, got {tuple(x_T.shape)}")
    for t in scheduler.timesteps.tolist():
        x0 = x0_fn(x, t)
        if gdev != device:  # the step's noise comes from the generator's device
            x = scheduler.step(x0.to(gdev), t, x.to(gdev), generator=generator, sampler=sampler).to(device)
        else:
            x = scheduler.step(x0, t, x, generator=generator, sampler=sampler)
        if progress is not None:
            progress.update(1)
    return x
