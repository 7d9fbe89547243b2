"""PhysDiff baseline (Yuan et al. 2023, "PhysDiff: Physics-Guided Human Motion Diffusion Model"), as
RobotMDM's Table 2 runs it: MDM sampling with one physics projection step.

Sampling is :func:`learn.diffusion.generate.sample_motions` (classifier-free guidance, DDPM or DDIM), except at
the projection timesteps d in ``project_at``:

1. x0^ = guided x_0 prediction at d (normalised), de-normalised to robot features M^;
2. projection: M~ = P(M^), the motion the tracking policy actually performs when it tracks M^ in
   simulation on the nominal robot (no pushes, no domain randomisation), at the same frame rate;
3. x0^ <- normalise(M~), and the reverse step x_d -> x_{prev} continues from the projected x_0.

P is a plain callable: a list of B motions (n_i, 47), each cropped to its own length, -> the list of
the B projected motions (n_i, 47); :func:`policy_projection` builds it from a tracking policy with
:func:`learn.rl.track.simulate_tracking`. Any other callable (a test stand-in) works the same way.
Motions of different lengths share one padded batch (key-padding mask, as
:func:`learn.diffusion.generate.sample_motions`); padded frames keep the denoiser's x_0 at a projection.

Default projection step: d = 1, the second-to-last of the 50 steps. PhysDiff found late projections
the most effective; one step before the end lets the last denoising step smooth the simulated motion
(step 0 would return the simulation output itself).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch

from robotmdm.learn.diffusion.generate import check_lengths, frame_mask
from robotmdm.learn.diffusion.mdm import MDM
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, check_guidance_interval, guidance_at, reverse_loop
from robotmdm.robot.errors import InputError

Projection = Callable[[list[np.ndarray]], list[np.ndarray]]
"""B float32 robot motions (n_i, 47) -> the B physically projected motions (n_i, 47), in order."""

DEFAULT_PROJECT_AT = (1,)
"""Diffusion timesteps d at which the x_0 prediction is projected (one step, as Table 2's PhysDiff row)."""


def policy_projection(policy, fps: float, config=None) -> Projection:
    """Projection by simulated tracking: ``policy`` a ``ppo_policy`` checkpoint path or a loaded ActorCritic.

    ``config``: a :class:`learn.rl.track.TrackConfig` (default: nominal robot, no randomisation or pushes).
    Loads the policy once; each call simulates every motion of the list in its own world.
    """
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

    cfg = config or TrackConfig(randomize=False)
    if cfg.randomize:
        raise InputError("PhysDiff projection: tracking must run without randomisation (config.randomize=False)")
    if not isinstance(policy, torch.nn.Module):
        from robotmdm.learn.rl.ppo.runner import load_policy

        policy = load_policy(policy, device=cfg.device or ("cuda" if torch.cuda.is_available() else "cpu"))

    def project(motions: list[np.ndarray]) -> list[np.ndarray]:
        motions = [np.asarray(m, np.float32) for m in motions]
        results = simulate_tracking(policy, motions, fps, cfg)
        return [np.asarray(r.features, np.float32)[: len(m)] for r, m in zip(results, motions)]

    return project


def _project_padded(project: Projection, features: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Project each motion of ``features`` (B, n, 47) cropped to its ``lengths[b]`` frames; padded back
    to (B, n, 47) with zeros on frames f >= lengths[b]."""
    sim = project([f[:n] for f, n in zip(features, lengths)])
    if len(sim) != len(lengths):
        raise InputError(f"PhysDiff: projection returned {len(sim)} motions, expected {len(lengths)}")
    out = np.zeros_like(features)
    for b, (s, n) in enumerate(zip(sim, lengths)):
        s, want = np.asarray(s, np.float32), (int(n), features.shape[2])
        if s.shape != want:
            raise InputError(f"PhysDiff: projection returned shape {s.shape} for motion {b}, expected {want}")
        out[b, :n] = s
    return out


@torch.no_grad()
def sample_physdiff(
    model: MDM,
    scheduler: DiffusionScheduler,
    text_emb: torch.Tensor,
    n_frames: int,
    project: Projection,
    project_at: Sequence[int] = DEFAULT_PROJECT_AT,
    guidance: float = 2.5,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    lengths: Sequence[int] | np.ndarray | None = None,
    guidance_interval: tuple[float, float] | None = None,
) -> torch.Tensor:
    """Sample B motions with physics projections at the timesteps ``project_at``; de-normalised (B, n, 47).

    ``text_emb``: (B, 384); ``lengths``: (B,) ints in [1, n_frames] (None: all ``n_frames``), padded
    frames f >= lengths[b] of the result are zero. ``guidance_interval``: (lo, hi) noise fractions where ``guidance``
    applies (scheduler.guidance_at; None: every step). Without projections (``project_at`` empty) the result
    equals :func:`learn.diffusion.generate.sample_motions` for the same generator state, lengths and interval.
    """
    interval = check_guidance_interval(guidance_interval)
    dev = text_emb.device
    B = text_emb.shape[0]
    lens = check_lengths(lengths, B, n_frames)
    mask = frame_mask(lens, n_frames, dev)
    scheduler.set_timesteps(steps)
    schedule = scheduler.timesteps.tolist()
    missing = sorted(set(int(d) for d in project_at) - set(schedule))
    if missing:
        raise InputError(f"PhysDiff: projection timesteps {missing} are not in the sampling schedule {schedule[:5]}...")
    project_at = set(int(d) for d in project_at)
    n_train = scheduler.config.num_train_timesteps

    def x0_fn(x: torch.Tensor, t: int) -> torch.Tensor:
        tt = torch.full((B,), t, dtype=torch.long, device=dev)
        x0 = model.guided_x0(x, tt, text_emb, mask, guidance_at(t, n_train, guidance, interval))
        if t in project_at:
            # Steps 1-3 of the module docstring: de-normalise, simulate each motion over its valid frames,
            # re-normalise there; padded frames keep the denoiser's x_0.
            sim = _project_padded(project, model.normalizer.denormalize(x0).float().cpu().numpy(), lens)
            x0 = torch.where(mask[..., None], model.normalizer.normalize(torch.from_numpy(sim).to(dev, x0.dtype)), x0)
        return x0

    x = reverse_loop(scheduler, x0_fn, (B, n_frames, model.config.feature_dim), dev, generator, steps, sampler)
    return torch.where(mask[..., None], model.normalizer.denormalize(x), 0.0)
