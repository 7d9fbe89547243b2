"""Diffusion scheduler: schedule, forward noising statistics, DDPM posterior and DDIM steps."""

from __future__ import annotations

import math

import pytest
import torch

from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.robot.errors import InputError


@pytest.mark.parametrize("schedule", ["cosine", "linear"])
@pytest.mark.parametrize("T", [50, 1000])
def test_alpha_bar_monotone_and_bounded(schedule, T):
    s = DiffusionScheduler(SchedulerConfig(num_train_timesteps=T, schedule=schedule))
    ab = s.alphas_cumprod
    assert ab.shape == (T,) and torch.all(ab[1:] < ab[:-1]) and 0 < ab[-1] < 0.05 and ab[0] > 0.98
    assert torch.all((s.betas > 0) & (s.betas <= 0.999))


def test_cosine_matches_closed_form():
    T, s_off = 50, 0.008
    s = DiffusionScheduler(SchedulerConfig(num_train_timesteps=T))
    f = lambda t: math.cos((t / T + s_off) / (1 + s_off) * math.pi / 2) ** 2
    for t in (0, 10, 25, 40):  # no beta clipping below the last steps
        assert float(s.alphas_cumprod[t]) == pytest.approx(f(t + 1) / f(0), rel=1e-9)


def test_add_noise_statistics():
    s = DiffusionScheduler()
    g = torch.Generator().manual_seed(0)
    x0 = torch.full((200_000, 1), 2.0, dtype=torch.float64)
    for t in (0, 20, 49):
        noise = torch.randn(x0.shape, generator=g, dtype=torch.float64)
        xt = s.add_noise(x0, noise, torch.full((x0.shape[0],), t))
        ab = float(s.alphas_cumprod[t])
        assert float(xt.mean()) == pytest.approx(2.0 * math.sqrt(ab), abs=0.01)
        assert float(xt.var()) == pytest.approx(1 - ab, rel=0.02, abs=1e-4)


def test_set_timesteps():
    s = DiffusionScheduler(SchedulerConfig(num_train_timesteps=1000))
    ts = s.set_timesteps(50)
    assert len(ts) == 50 and ts[0] == 999 and ts[-1] == 0 and torch.all(ts[1:] < ts[:-1])
    assert len(s.set_timesteps()) == 1000
    with pytest.raises(InputError):
        s.set_timesteps(0)


@pytest.mark.parametrize("n_steps", [50, 7])
def test_ddim_with_true_x0_recovers_x0_exactly(n_steps):
    s = DiffusionScheduler(SchedulerConfig(num_train_timesteps=50))
    s.set_timesteps(n_steps)
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 30, 47, generator=g, dtype=torch.float64)
    noise = torch.randn(x0.shape, generator=g, dtype=torch.float64)
    x = s.add_noise(x0, noise, torch.tensor(49))
    for t in s.timesteps.tolist():
        x = s.step(x0, t, x, generator=g, sampler="ddim", eta=0.0)
        # eta = 0 keeps x on the forward trajectory of the same noise.
        t_prev = s.previous_timestep(t)
        if t_prev >= 0:
            torch.testing.assert_close(x, s.add_noise(x0, noise, torch.tensor(t_prev)))
    torch.testing.assert_close(x, x0, rtol=0, atol=1e-12)


def test_ddpm_posterior_against_closed_form():
    s = DiffusionScheduler()
    s.set_timesteps()
    x0, xt = torch.tensor([1.5], dtype=torch.float64), torch.tensor([-0.5], dtype=torch.float64)
    t = 20
    ab_prev = float(s.alphas_cumprod[t - 1])
    beta = float(s.betas[t])
    mean, var = s.posterior_mean_variance(x0, xt, t)
    # Closed form via Bayes: q(x_{t-1}|x0) = N(sqrt(ab_prev) x0, 1 - ab_prev),
    # q(x_t|x_{t-1}) = N(sqrt(1 - beta) x_{t-1}, beta).
    prec = 1 / (1 - ab_prev) + (1 - beta) / beta
    mu = (math.sqrt(ab_prev) * 1.5 / (1 - ab_prev) + math.sqrt(1 - beta) * -0.5 / beta) / prec
    assert var == pytest.approx(1 / prec, rel=1e-10) and float(mean) == pytest.approx(mu, rel=1e-10)
    # The DDPM step samples that Gaussian.
    g = torch.Generator().manual_seed(1)
    n = 200_000
    out = s.step(x0.expand(n), t, xt.expand(n), generator=g, sampler="ddpm")
    assert float(out.mean()) == pytest.approx(mu, abs=0.005) and float(out.var()) == pytest.approx(1 / prec, rel=0.02)
    # DDIM with eta = 1 has the DDPM posterior variance and mean.
    out = s.step(x0.expand(n), t, xt.expand(n), generator=g, sampler="ddim", eta=1.0)
    assert float(out.mean()) == pytest.approx(mu, abs=0.005) and float(out.var()) == pytest.approx(1 / prec, rel=0.02)


def test_last_step_returns_x0_and_bad_config():
    s = DiffusionScheduler()
    s.set_timesteps(10)
    x0 = torch.ones(3)
    assert torch.equal(s.step(x0, 0, torch.zeros(3)), x0)
    with pytest.raises(InputError, match="not in the inference schedule"):
        s.step(x0, 3, x0)
    with pytest.raises(InputError):
        DiffusionScheduler(SchedulerConfig(sampler="euler"))
