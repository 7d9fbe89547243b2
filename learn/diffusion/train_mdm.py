"""Training of the MDM denoiser on a motion dataset (RobotMDM Sec. 3, Eq. 6).

Per step: sample clips and one of their captions, crop to ``max_frames``, normalise, draw d ~ U{0..T-1}
and eps ~ N(0, I), noise M_d = sqrt(alpha_bar_d) M_0 + sqrt(1 - alpha_bar_d) eps, drop the caption with
probability ``cond_drop_prob`` (classifier-free guidance), and minimise

    L_MDM = || M_0 - p(M_d, d, c) ||^2                                    (Eq. 6)

averaged over valid frames only (padding is masked), plus an optional velocity-consistency term
``velocity_weight * L_vel``: the predicted joint velocities against the central differences of the
predicted joint positions, in units of the training set's joint-velocity std.

Captions are embedded by the frozen sentence encoder through a cache file (``text_cache``), so a
machine without the encoder trains from a shipped cache (``allow_encoder=False``). The distinct
training captions and their embeddings are written beside the checkpoint (``<out>.captions.npz``,
learn.diffusion.caption_index) for generate's report of prompts unlike anything trained on.

Fast path (``fast``, the default): the training set resident on the device, batches, noise and
caption drops drawn there from one device generator (learn.training.DeviceBatcher, length buckets),
bf16 autocast and fused AdamW on CUDA; bench/train_mdm_throughput.py measures it against the host
path. Warm starts (``init``) continue from an earlier run's slim export: the multi-run GPU recipe.

Long runs: wall-clock budget (``minutes``), tqdm, atomic checkpoints every ``checkpoint_minutes`` and
at the end (with a JSON card), exact resume (model, EMA, optimiser, step, both RNG states), seed.

Several GPUs (``torchrun --nproc-per-node N``, learn/distributed.py): every rank draws the same global
batch and its noise, steps and caption-drop mask from the seeded generator, keeps its shard of the rows,
and DDP averages the gradients of the shard losses weighted by :func:`shard_weight`, so the update equals
one process's with the same global batch. EMA, checkpoints and logs live on rank 0.
"""

from __future__ import annotations

import hashlib
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import check_shapes, is_slim, load_checkpoint, refuse_slim_resume, save_checkpoint
from robotmdm.learn.diffusion.caption_index import CaptionIndex
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.training import EMA, DeviceBatcher, MotionBatcher, TrainerConfig, WallClock
from robotmdm.robot.config_fields import added_later
from robotmdm.robot.console import progress
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import JOINT_POS, JOINT_VEL, pad_motions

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
    fast: bool = True
    """Fast path: training set resident on the device, batches drawn there in length buckets
    (learn.training.DeviceBatcher), bf16 autocast and fused AdamW on CUDA, losses read back every
    ``log_every`` steps. False: the host batcher (MotionBatcher), float32 and a CPU generator of
    earlier versions (kept for the throughput benchmark's baseline)."""
    length_buckets: int = 4
    """Length buckets of the fast path (1: every batch padded to the longest clip)."""
    compile: bool = False
    """torch.compile the denoiser (fast path, one process). Experimental: never measured to pay; on an H100 with
    torch 2.11 it failed (RuntimeError from a reshape), on the CPU it runs at about the eager speed (docs/RESULTS.md,
    MDM training throughput, session 36)."""
    log_every: int = 50
    """Steps between loss read-backs of the fast path (each one a device synchronisation)."""
    init: str | None = None
    """Warm start when ``out`` does not exist yet: an MDM checkpoint (a slim export is enough) of the
    same model shape whose EMA weights start both the weights and their EMA; its step count, EMA
    update count and wall time carry on, the optimiser starts fresh (see ``lr_warmup_steps``). The
    multi-run recipe: each GPU run starts from the previous run's slim export."""
    lr_warmup_steps: int = 0
    """Linear learning-rate warm-up over this many steps from the start of a fresh or warm-started run
    (a fresh Adam's first updates are full-size; 0: none)."""
    lr_decay: str = added_later("none")
    """Learning-rate decay of this run: 'none' (constant ``lr``), 'linear' or 'cosine' from ``lr`` at the run's first
    step to ``lr * lr_final_fraction`` at ``max_steps`` (which it needs). The run is counted from its warm start (or
    from step 0), so a run resumed after an interruption continues the same schedule; the warm-up multiplies it. The
    multi-run recipe's last run anneals what the constant-rate runs before it learnt (see :func:`lr_factor`)."""
    lr_final_fraction: float = added_later(0.0)
    """Learning rate at ``max_steps`` as a fraction of ``lr`` (0 <= f <= 1; ``lr_decay`` other than 'none')."""
    data_filter: str = added_later("all")
    """Which training clips Eq. 6 learns from. 'all': every clip (the paper's MDM). 'clean': only the clips without a
    defect label (the procedural library labels the infeasible variants it injects under the same captions as the
    feasible ones); unlabelled data keeps every clip. With ``init``: the recipe of issue 16 that continues a trained
    MDM on the feasible clips, with its own EMA and schedule, before (or instead of) a critic fine-tune."""
    model: MDMConfig = field(default_factory=MDMConfig)
    """Denoiser shape."""
    diffusion: SchedulerConfig = field(default_factory=SchedulerConfig)
    """Noise schedule (50 steps)."""


@dataclass
class TrainClip:
    """One training motion: normalised later; ``captions`` non-empty."""

    features: np.ndarray
    captions: list[str]
    defects: tuple[str, ...] = ()
    """Defects the dataset labels the clip with (the procedural library's injected ones, robot/library); empty for
    a clean clip and for data without labels (imported mocap)."""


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
    keep_cond: torch.Tensor
    """Caption kept (True) or dropped (False) for each motion, shape (B,)."""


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
    return LossOutput(l_mdm + velocity_weight * l_vel, l_mdm, per_sample, l_vel, x0_pred, x_t, t, keep_cond)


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
    clips = [
        TrainClip(np.asarray(c.features, np.float32), list(c.captions), tuple(c.meta.get("defects", ())))
        for c in ds.split(split)
    ]
    return clips, str(ds.data_hash)


TRAIN_DATA_FILTERS = ("all", "clean")
"""``train-mdm --data-filter`` choices (finetune has more: learn/diffusion/finetune.py DATA_FILTERS)."""
LR_DECAYS = ("none", "linear", "cosine")


def lr_factor(config: TrainMDMConfig, step: int, run_start: int) -> float:
    """Multiplier of ``config.lr`` for the update at ``step`` of a run that began at ``run_start``.

    Warm-up w = min(1, (k - k_0 + 1) / W) over W = ``lr_warmup_steps`` (1 when W = 0), times the decay with
    progress p = clip((k - k_0) / (K - k_0), 0, 1) to K = ``max_steps`` and final fraction f:
    linear 1 - (1 - f) p, cosine f + (1 - f) (1 + cos(pi p)) / 2, none 1.
    """
    w = min(1.0, (step - run_start + 1) / config.lr_warmup_steps) if config.lr_warmup_steps > 0 else 1.0
    if config.lr_decay == "none" or config.max_steps is None:
        return w
    span = max(1, config.max_steps - run_start)
    p = min(1.0, max(0.0, (step - run_start) / span))
    f = config.lr_final_fraction
    if config.lr_decay == "linear":
        return w * (1.0 - (1.0 - f) * p)
    return w * (f + (1.0 - f) * 0.5 * (1.0 + math.cos(math.pi * p)))


def clean_clips(clips: list[TrainClip]) -> list[TrainClip]:
    """The clips without a defect label, in dataset order (``--data-filter clean`` of train-mdm and finetune)."""
    return [c for c in clips if not c.defects]


def filtered_data_hash(data_hash: str, data_filter: dict[str, Any]) -> str:
    """The data hash of a filtered training set: a run resumes only on the same filter of the same data."""
    if data_filter.get("mode", "all") == "all":
        return data_hash
    return hashlib.sha256(f"{data_hash}|{data_filter}".encode()).hexdigest()


def clips_hash(clips: list[TrainClip]) -> str:
    h = hashlib.sha256()
    for c in clips:
        h.update(np.ascontiguousarray(c.features, dtype=np.float32).tobytes())
        h.update("\x1f".join(c.captions).encode())
    return h.hexdigest()


def _validate(config: TrainMDMConfig) -> None:
    config.validate()
    if config.length_buckets < 1 or config.log_every < 1:
        raise InputError("length_buckets and log_every must be >= 1")
    if config.lr_warmup_steps < 0:
        raise InputError(f"lr_warmup_steps must be >= 0, got {config.lr_warmup_steps}")
    if config.lr_decay not in LR_DECAYS:
        raise InputError(f"lr_decay must be one of {', '.join(LR_DECAYS)}, got {config.lr_decay!r}")
    if config.lr_decay != "none" and config.max_steps is None:
        raise InputError(f"lr_decay {config.lr_decay!r} decays to max_steps: give max_steps (--max-steps)")
    if not 0.0 <= config.lr_final_fraction <= 1.0:
        raise InputError(f"lr_final_fraction must be in [0, 1], got {config.lr_final_fraction}")
    if config.data_filter not in TRAIN_DATA_FILTERS:
        raise InputError(f"data_filter must be one of {', '.join(TRAIN_DATA_FILTERS)}, got {config.data_filter!r}")
    config.diffusion.validate()


def load_mdm(
    path: str | Path, device: str | torch.device = "cpu", use_ema: bool = True
) -> tuple[MDM, DiffusionScheduler, dict[str, Any]]:
    """Load a trained denoiser (EMA weights by default), its scheduler and card; model in eval mode.

    ``use_ema=False`` (the raw training weights) is refused with one InputError line for a slim export (the shipped
    checkpoints, blends, composites): it holds the EMA weights only."""
    state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    if not use_ema and is_slim(state):
        raise InputError(f"--no-ema: {path} is a slim export that holds only its EMA weights; drop --no-ema or give "
                         "the training run's full checkpoint")  # fmt: skip
    config = MDMConfig.from_dict(state["model_config"])
    weights = state["ema"]["model"] if use_ema else state["model"]
    if "refiner" in state:  # compose-models: a second denoiser for the clean end of the chain (SwitchedMDM)
        from robotmdm.learn.diffusion.blend import BASE_REFERENCE, referenced_base_weights
        from robotmdm.learn.diffusion.mdm import SwitchedMDM

        if BASE_REFERENCE in state:  # compose-models --base-by-reference: the base's weights are in its own file
            weights = referenced_base_weights(path, state, device)

        refiner = MDM(config)
        check_shapes(path, refiner, state["refiner"]["model"])
        refiner.load_state_dict(state["refiner"]["model"])
        columns = state["refiner"].get("columns", "all")  # composites made before the column split: 'all'
        model = SwitchedMDM(config, refiner, int(state["refiner"]["switch_step"]), columns)
        weights = {**weights, **{f"refiner.{k}": v for k, v in state["refiner"]["model"].items()}}
    else:
        model = MDM(config)
    check_shapes(path, model, weights)
    model.load_state_dict(weights)
    scheduler = DiffusionScheduler(SchedulerConfig(**state["diffusion_config"]))
    return model.to(device).eval(), scheduler, card


def caption_table(clips: list[TrainClip]) -> tuple[list[str], list[list[int]]]:
    """The distinct captions of ``clips`` (first-seen order) and, per clip, the rows of its captions."""
    unique = list(dict.fromkeys(c for clip in clips for c in clip.captions))
    row = {c: i for i, c in enumerate(unique)}
    return unique, [[row[c] for c in clip.captions] for clip in clips]


@torch.no_grad()
def held_out_loss(
    model: MDM, scheduler: DiffusionScheduler, clips: list[TrainClip], embedder: TextEmbedder, seed: int = 0,
    batch_size: int = 64,
) -> float:  # fmt: skip
    """Eq. 6 of ``model`` (eval mode, conditional) on held-out clips with fixed draws, comparable across
    runs and model shapes: clip i with its first caption, its first ``max_frames`` frames, diffusion step
    d_i = i mod T and noise from ``seed``; the mean over all valid frames and columns."""
    was_training = model.training
    model.eval()
    dev = next(model.parameters()).device
    emb = torch.from_numpy(embedder.embed([c.captions[0] for c in clips], "caption")).to(dev)
    g = torch.Generator().manual_seed(seed)
    T, n_max = scheduler.num_train_timesteps, model.config.max_frames
    sq, count = 0.0, 0.0
    for i in range(0, len(clips), batch_size):
        part = clips[i : i + batch_size]
        x, mask = pad_motions([c.features[:n_max] for c in part])
        x0 = model.normalizer.normalize(torch.from_numpy(x).to(dev))
        m = torch.from_numpy(mask).to(dev)
        x0 = x0 * m[..., None]
        t = torch.arange(i, i + len(part), device=dev) % T
        noise = torch.randn(x0.shape, generator=g).to(dev)
        x_t = scheduler.add_noise(x0, noise, t) * m[..., None]
        pred = model(x_t, t, emb[i : i + len(part)], m)
        sq += float((((x0 - pred) ** 2) * m[..., None]).sum())
        count += float(m.sum()) * x0.shape[-1]
    model.train(was_training)
    return sq / max(count, 1.0)


class MDMTrainer:
    """Model, optimiser, EMA, batcher and random streams of one train-mdm run; :meth:`step` is one
    update of Eq. 6. Built by :func:`train_mdm`; the throughput benchmark drives it directly.

    ``text_table``: (captions, 384) embeddings on any device; ``caption_index[i]``: clip i's rows.
    """

    def __init__(
        self, config: TrainMDMConfig, clips: list[TrainClip], text_table: torch.Tensor,
        caption_index: list[list[int]], ctx: ddp.DistContext | None = None, device: torch.device | str = "cpu",
        init_weights: dict[str, torch.Tensor] | None = None,
    ):  # fmt: skip
        self.config, self.ctx = config, ctx or ddp.DistContext()
        self.device = dev = torch.device(device)
        self.cuda = dev.type == "cuda"
        self.fast = config.fast
        self.text_table = text_table.to(dev)
        torch.manual_seed(config.seed)
        self.model = model = MDM(config.model)
        model.normalizer.fit([c.features for c in clips])
        if init_weights is not None:  # warm start: an earlier run's weights and normaliser (before the data is)
            model.load_state_dict({k: v.float() for k, v in init_weights.items()})
        model.to(dev)
        self.scheduler = DiffusionScheduler(config.diffusion)
        self.scheduler.alphas_cumprod = self.scheduler.alphas_cumprod.to(dev)  # no per-step host copy
        fused = {"fused": True} if self.fast and self.cuda else {}
        self.opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, **fused)
        self.ema = EMA(model, config.ema_decay)
        self.step_count = 0
        self.warmup_start = 0
        """Step at which this run's learning-rate warm-up began."""
        if self.fast:
            # One generator on the device draws batches, steps, noise and caption drops: nothing per step
            # goes through the host (the CPU is the device on the CPU, so CPU runs stay reproducible).
            self.g = torch.Generator(device=dev).manual_seed(config.seed)
            self.batcher: DeviceBatcher | MotionBatcher = DeviceBatcher(
                clips, caption_index, config.model.max_frames, dev, num_buckets=config.length_buckets,
                transform=model.normalizer.normalize,
            )  # fmt: skip
        else:
            self.g = torch.Generator().manual_seed(config.seed)
            self.batcher = MotionBatcher(clips, caption_index, config.model.max_frames)
        self.net = ddp.wrap_ddp(model, self.ctx, dev)  # the model itself for one process
        self.forward_net = self.net
        if config.compile and self.fast and not self.ctx.enabled:
            self.forward_net = torch.compile(model)
        self.shard = torch.from_numpy(ddp.shard_indices(config.batch_size, self.ctx.rank, self.ctx.world_size)).to(dev)
        self.autocast = torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.fast and self.cuda)

    def rng_state(self) -> dict:
        st = {"generator": self.g.get_state(), "torch": torch.get_rng_state()}
        if self.cuda:
            st["cuda"] = torch.cuda.get_rng_state(self.device)
        return st

    def set_rng_state(self, st: dict) -> None:
        # RNG states are CPU byte tensors whatever map_location moved them to.
        self.g.set_state(st["generator"].cpu())
        torch.set_rng_state(st["torch"].cpu())
        if self.cuda and "cuda" in st:
            torch.cuda.set_rng_state(st["cuda"].cpu(), self.device)

    def batch(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(x0 normalised and zero-padded (B, n, 47), mask (B, n), text embeddings (B, 384)) on the device."""
        c, dev = self.config, self.device
        if self.fast:
            assert isinstance(self.batcher, DeviceBatcher)
            k = self.batcher.bucket_of(c.seed, self.step_count)
            x, mask, caps = self.batcher.sample(c.batch_size, self.g, k)
            return x, mask, self.text_table[caps]
        x, mask, caps = self.batcher.sample(c.batch_size, self.g)
        x = self.model.normalizer.normalize(torch.from_numpy(x).to(dev))
        mask_t = torch.from_numpy(mask).to(dev)
        return x * mask_t[..., None], mask_t, self.text_table[torch.from_numpy(caps).to(dev)]

    def step(self) -> torch.Tensor:
        """One optimiser step on a fresh batch; returns the (global-batch) loss as a 0-d device tensor."""
        c, ctx, model = self.config, self.ctx, self.model
        x, mask, text = self.batch()
        with self.autocast:
            if ctx.enabled:  # the global batch's random numbers, then this rank's rows
                rn = draw_step_noise(self.g, x, self.scheduler.num_train_timesteps, model.config.cond_drop_prob)
                assert rn.keep_cond is not None
                sh = self.shard
                out = training_loss(
                    self.net, self.scheduler, x[sh], text[sh], mask[sh], t=rn.t[sh], noise=rn.noise[sh],
                    keep_cond=rn.keep_cond[sh], velocity_weight=c.velocity_weight,
                )  # fmt: skip
                loss = shard_loss(out, mask, sh, ctx.world_size, c.velocity_weight)
            else:
                out = training_loss(
                    self.forward_net, self.scheduler, x, text, mask, self.g, velocity_weight=c.velocity_weight
                )
                loss = out.loss
        if c.lr_warmup_steps > 0 or c.lr_decay != "none":  # lr_k = lr * warm-up * decay (lr_factor)
            lr_k = c.lr * lr_factor(c, self.step_count, self.warmup_start)
            for group in self.opt.param_groups:
                group["lr"] = lr_k
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        if c.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), c.grad_clip)
        self.opt.step()
        if ctx.is_main:
            self.ema.update(model)
        self.step_count += 1
        loss = loss.detach()
        return ddp.all_reduce_mean(loss.clone()) if ctx.enabled else loss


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
    val_clips: list[TrainClip] = []
    if clips is None:
        if not config.dataset:
            raise InputError("train-mdm: no dataset given")
        clips, data_hash = clips_from_dataset(config.dataset)
        val_clips = [c for c in clips_from_dataset(config.dataset, "val")[0] if c.captions]
    clips = [c for c in clips if c.captions]
    if not clips:
        raise InputError(f"{config.dataset or 'clips'}: no training clips with captions")
    data_hash = data_hash or clips_hash(clips)
    data_filter: dict[str, Any] = {"mode": config.data_filter, "of": len(clips)}
    if config.data_filter == "clean":
        clips = clean_clips(clips)
        if not clips:
            raise InputError(f"{config.dataset or 'clips'}: --data-filter clean keeps no clip (every one is defective)")
    data_filter["kept"] = len(clips)
    data_hash = filtered_data_hash(data_hash, data_filter)
    out = Path(config.out)
    ctx, device = ddp.init_distributed(config.device)
    if config.data_filter == "clean" and data_filter["kept"] == data_filter["of"] and ctx.is_main:
        print(f"train-mdm: --data-filter clean: no clip carries a defect label; all {data_filter['of']} kept",
              file=sys.stderr)  # fmt: skip
    ddp.check_batch(config.batch_size, ctx)
    if embedder is None:
        cache = config.text_cache or str(out) + ".texts.npz"
        embedder = TextEmbedder(cache, allow_encoder=config.allow_encoder)

    # Captions -> one embedding table; each clip keeps the indices of its captions.
    unique, caption_index = caption_table(clips)
    text_table = torch.from_numpy(embed_captions(embedder, unique, ctx))
    resuming = config.resume and out.is_file()
    init_state = None
    if config.init and not resuming:
        init_state, init_card = load_checkpoint(config.init, CHECKPOINT_KIND, map_location="cpu")
        if init_state["model_config"] != config.model.to_dict():
            raise InputError(f"--init {config.init}: its model shape differs from this run's (use the same --preset)")
        if init_state["diffusion_config"] != asdict(config.diffusion):
            raise InputError(f"--init {config.init}: its diffusion config differs from this run's")
    init_weights = init_state["ema"]["model"] if init_state is not None else None
    tr = MDMTrainer(config, clips, text_table, caption_index, ctx, device, init_weights=init_weights)
    model, ema, opt = tr.model, tr.ema, tr.opt
    wall_prev = 0.0
    lineage: list[dict] = []  # earlier runs this one continues (warm starts)
    if init_state is not None:
        tr.step_count = tr.warmup_start = int(init_state.get("step", 0))
        ema.num_updates = int(init_state["ema"].get("num_updates", tr.step_count))
        wall_prev = float(init_state.get("wall_time_s", 0.0))
        lineage = list(init_card.get("lineage", [])) + [
            {"init": str(config.init), "steps": tr.step_count, "data_hash": init_state.get("data_hash"),
             "sha256": init_card.get("sha256")}
        ]  # fmt: skip
        # Fresh streams for this run, distinct from the earlier runs' (a function of (seed, step)).
        tr.g.manual_seed(config.seed + 1_000_003 * tr.step_count)
        torch.manual_seed(config.seed + 1_000_003 * tr.step_count)

    if resuming:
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
        tr.step_count, wall_prev = int(state["step"]), float(state["wall_time_s"])
        tr.warmup_start = int(state.get("warmup_start", 0))
        lineage = list(card.get("lineage", []))
        tr.set_rng_state(state["rng"])
    if ctx.enabled and not ctx.is_main:  # own dropout stream per rank (rank 0 keeps the checkpointed one)
        torch.manual_seed(config.seed + 7919 * ctx.rank + tr.step_count)

    def checkpoint(loss: float | None) -> None:
        if not ctx.is_main:
            return
        st = {
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": opt.state_dict(),
            "step": tr.step_count,
            "wall_time_s": clock.wall_time_s(),
            "rng": tr.rng_state(),
            "model_config": config.model.to_dict(),
            "diffusion_config": asdict(config.diffusion),
            "data_hash": data_hash,
            "warmup_start": tr.warmup_start,
        }
        card = {
            "config": asdict(config),
            "data_hash": data_hash,
            "steps": tr.step_count,
            "wall_time_s": st["wall_time_s"],
            "device": str(device),
            "train_clips": len(clips),
            "data_filter": data_filter,
            "metrics": {"loss": loss} | extra_metrics,
            "lineage": lineage,
        }
        save_checkpoint(out, CHECKPOINT_KIND, st, card)

    extra_metrics: dict[str, float] = {}
    clock = WallClock(config.minutes, config.checkpoint_minutes, ctx, wall_prev)
    losses: list[float] = []
    pending: list[torch.Tensor] = []  # device losses not yet read back (fast path)

    def flush() -> None:
        if pending:
            losses.extend(torch.stack(pending).float().cpu().tolist())
            pending.clear()
            bar.set_postfix(loss=f"{losses[-1]:.4f}", refresh=False)

    model.train()
    # tqdm on a terminal, a line every 10 s in a log (robot.console.progress).
    bar = progress(
        total=config.max_steps, initial=tr.step_count, desc="train-mdm", unit="step", disable=not ctx.is_main
    )
    every = config.log_every if config.fast else 1
    while (config.max_steps is None or tr.step_count < config.max_steps) and not clock.out_of_time():
        pending.append(tr.step())
        if len(pending) >= every:
            flush()
        bar.update(1)
        if clock.checkpoint_due():
            flush()
            checkpoint(float(np.mean(losses[-100:])))
    flush()
    bar.close()
    final_loss = float(np.mean(losses[-100:])) if losses else None
    if config.lr_decay != "none":
        extra_metrics["final_lr"] = config.lr * lr_factor(config, max(tr.step_count - 1, 0), tr.warmup_start)
        if config.max_steps is not None and tr.step_count < config.max_steps and ctx.is_main:
            msg = f"the {config.lr_decay} decay stopped at lr {extra_metrics['final_lr']:.3g}"
            print(f"train-mdm: time budget ended at step {tr.step_count} of {config.max_steps}: {msg}", file=sys.stderr)
    if val_clips and ctx.is_main:
        try:
            extra_metrics["val_loss"] = held_out_loss(ema.model, tr.scheduler, val_clips, embedder, seed=0)
        except InputError as err:  # e.g. the val captions are not in the cache of a machine without the encoder
            print(f"train-mdm: no held-out loss ({err})", file=sys.stderr)
    checkpoint(final_loss)
    if ctx.is_main:  # the training captions, for generate's nearest-caption report
        CaptionIndex(unique, text_table.numpy()).save(str(out) + ".captions.npz")
    ddp.barrier()  # the checkpoint exists for every rank once this returns
    return {
        "path": out,
        "steps": tr.step_count,
        "wall_time_s": clock.wall_time_s(),
        "losses": losses,
        "loss": final_loss,
    } | extra_metrics
