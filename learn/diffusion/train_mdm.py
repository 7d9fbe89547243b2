"""Training of the MDM denoiser on a motion dataset (RobotMDM Sec. 3, Eq. 6).

Per step: sample clips and one of their captions, crop to ``max_frames``, normalise, draw d ~ U{0..T-1}
and eps ~ N(0, I), noise M_d = sqrt(alpha_bar_d) M_0 + sqrt(1 - alpha_bar_d) eps, drop the caption with
probability ``cond_drop_prob`` (classifier-free guidance), and minimise

    L_MDM = || M_0 - p(M_d, d, c) ||^2                                    (Eq. 6)

averaged over valid frames only (padding is masked), plus an optional velocity-consistency term
``velocity_weight * L_vel``: the predicted joint velocities against the central differences of the
predicted joint positions, in units of the training set's joint-velocity std.

Captions are embedded by the frozen sentence encoder through a cache file (``text_cache``), so a
machine without the encoder trains from a shipped cache (``allow_encoder=False``).

Long runs: wall-clock budget (``minutes``), tqdm, atomic checkpoints every ``checkpoint_minutes`` and
at the end (with a JSON card), exact resume (model, EMA, optimiser, step, both RNG states), seed.

Several GPUs (``torchrun --nproc-per-node N``, learn/distributed.py): every rank draws the same global
batch and its noise, steps and caption-drop mask from the seeded generator, keeps its shard of the rows,
and DDP averages the gradients of the shard losses weighted by :func:`shard_weight`, so the update equals
one process's with the same global batch. EMA, checkpoints and logs live on rank 0.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import check_shapes, load_checkpoint, refuse_slim_resume, save_checkpoint
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.training import EMA, MotionBatcher, TrainerConfig, WallClock
from robotmdm.robot.console import progress
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import JOINT_POS, JOINT_VEL

CHECKPOINT_KIND = "mdm"


@dataclass
class TrainMDMConfig(TrainerConfig):
    """``robotmdm train-mdm``: train the text-to-motion diffusion model (shared fields: TrainerConfig)."""

    out: str = "checkpoints/mdm.pt"
    """Checkpoint file (a JSON card is written beside it); resumed from when it exists."""
    text_cache: str | None = None
    """Caption embedding cache (.npz); default: '<out>.texts.npz'."""
    weight_decay: float = 0.0
    """AdamW weight decay."""
    grad_clip: float = 1.0
    """Gradient-norm clip (0: off)."""
    ema_decay: float = 0.9999
    """EMA decay of the weights used for generation."""
    velocity_weight: float = 0.0
    """Weight of the velocity-consistency term (0: plain Eq. 6)."""
    model: MDMConfig = field(default_factory=MDMConfig)
    """Denoiser shape."""
    diffusion: SchedulerConfig = field(default_factory=SchedulerConfig)
    """Noise schedule (50 steps)."""


@dataclass
class TrainClip:
    """One training motion: normalised later; ``captions`` non-empty."""

    features: np.ndarray
    captions: list[str]


@dataclass
class LossOutput:
    """Result of :func:`training_loss`; every tensor is part of the autograd graph."""

    loss: torch.Tensor
    """Total loss L_MDM + velocity_weight * L_vel (scalar)."""
    l_mdm: torch.Tensor
    """Eq. 6 averaged over the valid frames and columns of the batch (scalar)."""
    l_mdm_per_sample: torch.Tensor
    """Eq. 6 per motion, shape (B,)."""
    l_vel: torch.Tensor
    """Velocity-consistency term (scalar, 0 when its weight is 0)."""
    x0_pred: torch.Tensor
    """Predicted clean motion p(M_d, d, c), normalised, shape (B, n, 47)."""
    x_t: torch.Tensor
    """Noised input M_d, normalised, shape (B, n, 47)."""
    t: torch.Tensor
    """Diffusion steps d, shape (B,)."""


def training_loss(
    model: MDM,
    scheduler: DiffusionScheduler,
    x0: torch.Tensor,
    text_emb: torch.Tensor,
    mask: torch.Tensor,
    generator: torch.Generator | None = None,
    t: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    keep_cond: torch.Tensor | None = None,
    velocity_weight: float = 0.0,
) -> LossOutput:
    """L_MDM (Eq. 6) of one batch of normalised motions ``x0`` (B, n, 47) with mask (B, n).

    ``t``, ``noise`` and ``keep_cond`` are drawn from ``generator`` when not given (keep_cond with
    the model's ``cond_drop_prob``; pass all True for purely conditional fine-tuning).
    """
    B, dev = x0.shape[0], x0.device
    T = scheduler.num_train_timesteps
    gdev = generator.device if generator is not None else dev  # draw where the generator lives
    if t is None:
        t = torch.randint(0, T, (B,), generator=generator, device=gdev).to(dev)
    if noise is None:
        noise = torch.randn(x0.shape, generator=generator, device=gdev, dtype=x0.dtype).to(dev)
    if keep_cond is None:
        keep_cond = (torch.rand(B, generator=generator, device=gdev) >= model.config.cond_drop_prob).to(dev)
    m = mask.to(x0.dtype)[..., None]
    x_t = scheduler.add_noise(x0, noise, t) * m
    x0_pred = model(x_t, t, text_emb, mask, keep_cond)
    # Eq. 6 on valid frames: sum over frames and columns / (valid frames x columns).
    sq = ((x0 - x0_pred) ** 2 * m).sum(dim=(1, 2))
    count = (m.sum(dim=(1, 2)) * x0.shape[-1]).clamp(min=1.0)
    per_sample = sq / count
    l_mdm = sq.sum() / count.sum()
    l_vel = velocity_consistency(model, x0_pred, mask) if velocity_weight > 0 else x0.new_zeros(())
    return LossOutput(l_mdm + velocity_weight * l_vel, l_mdm, per_sample, l_vel, x0_pred, x_t, t)


def velocity_consistency(model: MDM, x0_pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """mean_t || (qd_t - (q_{t+1} - q_{t-1}) fps / 2) / std_qd ||^2 over frames with both neighbours valid."""
    x = model.normalizer.denormalize(x0_pred)
    q, qd = x[..., JOINT_POS], x[..., JOINT_VEL]
    fd = (q[:, 2:] - q[:, :-2]) * (model.config.fps / 2.0)
    std = model.normalizer.std[JOINT_VEL]
    res = ((qd[:, 1:-1] - fd) / std) ** 2
    valid = (mask[:, 2:] & mask[:, 1:-1] & mask[:, :-2]).to(res.dtype)[..., None]
    return (res * valid).sum() / (valid.sum() * res.shape[-1]).clamp(min=1.0)


@dataclass
class StepNoise:
    """The random numbers of one training step for the whole (global) batch."""

    t: torch.Tensor
    """Diffusion steps d, shape (B,)."""
    noise: torch.Tensor
    """eps, shape of the batch (B, n, 47)."""
    keep_cond: torch.Tensor | None
    """Caption kept (True) or dropped, shape (B,); None when not drawn."""


def draw_step_noise(
    g: torch.Generator, x0: torch.Tensor, num_timesteps: int, cond_drop_prob: float | None
) -> StepNoise:
    """t, eps and (unless ``cond_drop_prob`` is None) the caption mask, drawn from ``g`` in the order and
    on the device :func:`training_loss` draws them, so a caller that slices them draws the same numbers."""
    B, dev, gdev = x0.shape[0], x0.device, g.device
    t = torch.randint(0, num_timesteps, (B,), generator=g, device=gdev).to(dev)
    noise = torch.randn(x0.shape, generator=g, device=gdev, dtype=x0.dtype).to(dev)
    keep = None
    if cond_drop_prob is not None:
        keep = (torch.rand(B, generator=g, device=gdev) >= cond_drop_prob).to(dev)
    return StepNoise(t, noise, keep)


def loss_counts(mask: torch.Tensor, feature_dim: int) -> tuple[float, float]:
    """Denominators of Eq. 6 and of the velocity term for a batch mask (B, n): (valid frames x columns,
    frames with both neighbours valid x joints), as :func:`training_loss` and :func:`velocity_consistency`
    use them (clamped at 1)."""
    frames = float(mask.sum()) * feature_dim
    inner = (mask[:, 2:] & mask[:, 1:-1] & mask[:, :-2]).sum()
    width = JOINT_VEL.stop - JOINT_VEL.start
    return max(frames, 1.0), max(float(inner) * width, 1.0)


def shard_loss(out: LossOutput, mask: torch.Tensor, idx: torch.Tensor, world_size: int, velocity_weight: float):
    """This rank's share of the global-batch loss: its Eq. 6 and velocity terms reweighted by
    :func:`distributed.shard_weight` with the global denominators (``mask`` is the global mask)."""
    D = out.x0_pred.shape[-1]
    frames_all, vel_all = loss_counts(mask, D)
    frames, vel = loss_counts(mask[idx], D)
    share = out.l_mdm * ddp.shard_weight(frames, frames_all, world_size)
    if velocity_weight > 0:
        share = share + velocity_weight * out.l_vel * ddp.shard_weight(vel, vel_all, world_size)
    return share


def embed_captions(embedder: TextEmbedder, unique: list[str], ctx: ddp.DistContext) -> np.ndarray:
    """Caption embeddings; in a process group rank 0 goes first (it may run the encoder and write the
    cache), the others then read the cache."""
    if not ctx.enabled:
        return embedder.embed(unique, "caption")
    table = embedder.embed(unique, "caption") if ctx.is_main else None
    ddp.barrier()
    return table if table is not None else embedder.embed(unique, "caption")


def clips_from_dataset(dataset_dir: str | Path, split: str = "train") -> tuple[list[TrainClip], str]:
    """The clips of one split of a dataset folder and the dataset's data hash."""
    try:
        from robotmdm.robot.dataset import load_dataset
    except ImportError:
        raise InputError("robotmdm.robot.dataset is not available in this checkout") from None
    ds = load_dataset(dataset_dir)
    clips = [TrainClip(np.asarray(c.features, np.float32), list(c.captions)) for c in ds.split(split)]
    return clips, str(ds.data_hash)


def clips_hash(clips: list[TrainClip]) -> str:
    h = hashlib.sha256()
    for c in clips:
        h.update(np.ascontiguousarray(c.features, dtype=np.float32).tobytes())
        h.update("\x1f".join(c.captions).encode())
    return h.hexdigest()


def _validate(config: TrainMDMConfig) -> None:
    if config.batch_size < 1:
        raise InputError(f"batch_size must be >= 1, got {config.batch_size}")
    if config.minutes is None and config.max_steps is None:
        raise InputError("give a budget: minutes or max_steps")
    if config.minutes is not None and config.minutes < 0:
        raise InputError(f"minutes must be >= 0, got {config.minutes}")
    if config.lr <= 0:
        raise InputError(f"lr must be positive, got {config.lr}")
    config.diffusion.validate()


def load_mdm(
    path: str | Path, device: str | torch.device = "cpu", use_ema: bool = True
) -> tuple[MDM, DiffusionScheduler, dict[str, Any]]:
    """Load a trained denoiser (EMA weights by default), its scheduler and card; model in eval mode."""
    state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    model = MDM(MDMConfig.from_dict(state["model_config"]))
    weights = state["ema"]["model"] if use_ema else state["model"]
    check_shapes(path, model, weights)
    model.load_state_dict(weights)
    scheduler = DiffusionScheduler(SchedulerConfig(**state["diffusion_config"]))
    return model.to(device).eval(), scheduler, card


def train_mdm(
    config: TrainMDMConfig,
    clips: list[TrainClip] | None = None,
    embedder: TextEmbedder | None = None,
    data_hash: str | None = None,
) -> dict[str, Any]:
    """Train (or resume) MDM; returns {'path', 'steps', 'wall_time_s', 'losses' (this run), 'loss'}.

    ``clips`` overrides ``config.dataset`` (tests, other callers); ``embedder`` overrides the cache.
    """
    _validate(config)
    if clips is None:
        if not config.dataset:
            raise InputError("train-mdm: no dataset given")
        clips, data_hash = clips_from_dataset(config.dataset)
    clips = [c for c in clips if c.captions]
    if not clips:
        raise InputError(f"{config.dataset or 'clips'}: no training clips with captions")
    data_hash = data_hash or clips_hash(clips)
    out = Path(config.out)
    ctx, device = ddp.init_distributed(config.device)
    ddp.check_batch(config.batch_size, ctx)
    if embedder is None:
        cache = config.text_cache or str(out) + ".texts.npz"
        embedder = TextEmbedder(cache, allow_encoder=config.allow_encoder)

    # Captions -> one embedding table; each clip keeps the indices of its captions.
    unique = list(dict.fromkeys(c for clip in clips for c in clip.captions))
    row = {c: i for i, c in enumerate(unique)}
    text_table = torch.from_numpy(embed_captions(embedder, unique, ctx)).to(device)
    batcher = MotionBatcher(clips, [[row[c] for c in clip.captions] for clip in clips], config.model.max_frames)

    torch.manual_seed(config.seed)
    model = MDM(config.model)
    model.normalizer.fit([c.features for c in clips])
    model.to(device)
    scheduler = DiffusionScheduler(config.diffusion)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    ema = EMA(model, config.ema_decay)
    g = torch.Generator().manual_seed(config.seed)
    step, wall_prev = 0, 0.0

    if config.resume and out.is_file():
        state, card = load_checkpoint(out, CHECKPOINT_KIND, map_location=device)
        refuse_slim_resume(out, state)
        if state["model_config"] != config.model.to_dict() or state["diffusion_config"] != asdict(config.diffusion):
            raise InputError(f"{out}: model or diffusion config differs from the checkpoint (use --no-resume)")
        if state["data_hash"] != data_hash:
            raise InputError(f"{out}: was trained on other data (hash {state['data_hash'][:12]}); use --no-resume")
        check_shapes(out, model, state["model"])
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        step, wall_prev = int(state["step"]), float(state["wall_time_s"])
        g.set_state(state["rng"]["generator"])
        torch.set_rng_state(state["rng"]["torch"])
    net = ddp.wrap_ddp(model, ctx, device)  # the model itself for one process
    if ctx.enabled and not ctx.is_main:  # own dropout stream per rank (rank 0 keeps the checkpointed one)
        torch.manual_seed(config.seed + 7919 * ctx.rank + step)
    shard = torch.from_numpy(ddp.shard_indices(config.batch_size, ctx.rank, ctx.world_size)).to(device)

    def checkpoint(loss: float | None) -> None:
        if not ctx.is_main:
            return
        st = {
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "wall_time_s": clock.wall_time_s(),
            "rng": {"generator": g.get_state(), "torch": torch.get_rng_state()},
            "model_config": config.model.to_dict(),
            "diffusion_config": asdict(config.diffusion),
            "data_hash": data_hash,
        }
        card = {
            "config": asdict(config),
            "data_hash": data_hash,
            "steps": step,
            "wall_time_s": st["wall_time_s"],
            "device": str(device),
            "train_clips": len(clips),
            "metrics": {"loss": loss},
        }
        save_checkpoint(out, CHECKPOINT_KIND, st, card)

    clock = WallClock(config.minutes, config.checkpoint_minutes, ctx, wall_prev)
    losses: list[float] = []
    model.train()
    # tqdm on a terminal, a line every 10 s in a log (robot.console.progress).
    bar = progress(total=config.max_steps, initial=step, desc="train-mdm", unit="step", disable=not ctx.is_main)
    while (config.max_steps is None or step < config.max_steps) and not clock.out_of_time():
        x, mask, caps = batcher.sample(config.batch_size, g)
        x = model.normalizer.normalize(torch.from_numpy(x).to(device))
        mask_t = torch.from_numpy(mask).to(device)
        x = x * mask_t[..., None]
        text = text_table[torch.from_numpy(caps).to(device)]
        if ctx.enabled:  # the global batch's random numbers, then this rank's rows
            rn = draw_step_noise(g, x, scheduler.num_train_timesteps, model.config.cond_drop_prob)
            assert rn.keep_cond is not None
            out_loss = training_loss(
                net, scheduler, x[shard], text[shard], mask_t[shard], t=rn.t[shard], noise=rn.noise[shard],
                keep_cond=rn.keep_cond[shard], velocity_weight=config.velocity_weight,
            )  # fmt: skip
            loss = shard_loss(out_loss, mask_t, shard, ctx.world_size, config.velocity_weight)
        else:
            out_loss = training_loss(model, scheduler, x, text, mask_t, g, velocity_weight=config.velocity_weight)
            loss = out_loss.loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        if ctx.is_main:
            ema.update(model)
        step += 1
        if ctx.enabled:  # the global loss: the mean of the shares
            losses.append(float(ddp.all_reduce_mean(loss.detach().clone())))
        else:
            losses.append(float(loss.detach()))
        bar.update(1)
        bar.set_postfix(loss=f"{losses[-1]:.4f}", refresh=False)
        if clock.checkpoint_due():
            checkpoint(float(np.mean(losses[-100:])))
    bar.close()
    final_loss = float(np.mean(losses[-100:])) if losses else None
    checkpoint(final_loss)
    ddp.barrier()  # the checkpoint exists for every rank once this returns
    return {
        "path": out,
        "steps": step,
        "wall_time_s": clock.wall_time_s(),
        "losses": losses,
        "loss": final_loss,
    }
