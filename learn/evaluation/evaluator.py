"""Text/motion evaluator in robot space, for R-precision, FID, MultiModal distance, Diversity and
MultiModality (learn/evaluation/metrics.py), after Guo et al. 2022's co-embedding evaluator.

- Text head: MLP on the frozen 384-d sentence embedding (Linear-LeakyReLU-Linear-LeakyReLU-Linear).
- Motion encoder: the normalised (n, 47) frames, two strided 1-D convolutions (kernel 4, stride 2,
  each halving the length), a bidirectional GRU over the valid (packed) steps, and a linear layer on
  its two final hidden states.
- Loss: Guo et al.'s contrastive margin loss on Euclidean distances,
      L = mean_i d(t_i, m_i)^2 + mean_{i != j, c_i != c_j} max(0, margin - d(t_i, m_j))^2,
  with every in-batch mismatched pair as a negative (pairs that share a caption are excluded).

Several GPUs (``torchrun``, learn/distributed.py): each rank embeds its rows of the same global batch;
the embeddings of all ranks are gathered (detached) and each rank evaluates the global loss with its own
rows live, so its gradient is its rows' part of dL/dtheta; scaled by W and averaged by DDP, the parts sum
to the gradient of the global-batch loss.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import check_shapes, load_checkpoint, refuse_slim_resume, save_checkpoint
from robotmdm.learn.diffusion.mdm import Normalizer
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, TextEmbedder
from robotmdm.learn.diffusion.train_mdm import TrainClip, clips_from_dataset, clips_hash, embed_captions
from robotmdm.learn.evaluation import metrics
from robotmdm.learn.training import MotionBatcher, TrainerConfig, WallClock
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, pad_motions

CHECKPOINT_KIND = "evaluator"


@dataclass
class EvaluatorConfig:
    """Shape of the evaluator."""

    feature_dim: int = FEATURE_DIM
    """Motion columns per frame."""
    text_dim: int = EMBED_DIM
    """Width of the frozen sentence embedding."""
    hidden: int = 256
    """Hidden width of the text MLP, the convolutions and the GRU."""
    embed_dim: int = 256
    """Width of the shared text/motion embedding."""
    max_frames: int = 300
    """Longest motion [frames]; longer ones are randomly cropped in training."""
    margin: float = 10.0
    """Margin of the contrastive loss (Guo et al.: 10)."""

    @classmethod
    def from_dict(cls, d: dict) -> EvaluatorConfig:
        unknown = sorted(set(d) - {f.name for f in fields(cls)})
        if unknown:
            raise InputError(f"evaluator config: unknown fields {unknown}")
        return cls(**d)


class Evaluator(nn.Module):
    """Co-embedding of texts and motions (see the module docstring)."""

    def __init__(self, config: EvaluatorConfig | None = None):
        super().__init__()
        self.config = c = config or EvaluatorConfig()
        act = nn.LeakyReLU(0.2)
        self.normalizer = Normalizer(c.feature_dim)
        self.text_head = nn.Sequential(
            nn.Linear(c.text_dim, c.hidden), act, nn.Linear(c.hidden, c.hidden), act, nn.Linear(c.hidden, c.embed_dim)
        )
        self.conv1 = nn.Conv1d(c.feature_dim, c.hidden, 4, 2, 1)
        self.conv2 = nn.Conv1d(c.hidden, c.hidden, 4, 2, 1)
        self.act = act
        self.gru = nn.GRU(c.hidden, c.hidden, batch_first=True, bidirectional=True)
        self.motion_out = nn.Linear(2 * c.hidden, c.embed_dim)

    def encode_text(self, text_emb: torch.Tensor) -> torch.Tensor:
        """(B, 384) sentence embeddings -> (B, embed_dim)."""
        return self.text_head(text_emb)

    def encode_motion(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """(B, n, 47) raw features with (B, n) mask (valid frames first, n >= 4) -> (B, embed_dim)."""
        n_valid = mask.sum(1)
        x = self.normalizer.normalize(x) * mask[..., None]
        h = self.act(self.conv1(x.transpose(1, 2)))  # (B, hidden, n // 2)
        # Zero the outputs past each motion's end, so padding never reaches the valid steps.
        steps = torch.arange(h.shape[-1], device=h.device)
        h = h * (steps[None, :] < (n_valid // 2)[:, None])[:, None]
        h = self.act(self.conv2(h)).transpose(1, 2)  # (B, n // 4, hidden)
        lengths = (n_valid // 4).clamp(min=1, max=h.shape[1]).cpu()
        packed = nn.utils.rnn.pack_padded_sequence(h, lengths, batch_first=True, enforce_sorted=False)
        _, h_n = self.gru(packed)  # (2, B, hidden): final states of both directions
        return self.motion_out(torch.cat([h_n[0], h_n[1]], dim=-1))

    @torch.no_grad()
    def embed_texts(self, text_emb: np.ndarray) -> np.ndarray:
        p = next(self.parameters())
        return self.encode_text(torch.as_tensor(text_emb, dtype=p.dtype, device=p.device)).cpu().numpy()

    @torch.no_grad()
    def embed_motions(self, motions: list[np.ndarray], batch_size: int = 256) -> np.ndarray:
        """Embed (n_i, 47) motions (cropped to max_frames), (len, embed_dim) float32."""
        p = next(self.parameters())
        out = []
        for s in range(0, len(motions), batch_size):
            chunk = [m[: self.config.max_frames] for m in motions[s : s + batch_size]]
            if min(m.shape[0] for m in chunk) < 4:
                raise InputError("evaluator: motions need at least 4 frames")
            x, mask = pad_motions(chunk)
            out.append(self.encode_motion(torch.from_numpy(x).to(p.device), torch.from_numpy(mask).to(p.device)))
        return torch.cat(out).cpu().numpy().astype(np.float32)


def contrastive_margin_loss(
    text_z: torch.Tensor, motion_z: torch.Tensor, caption_ids: torch.Tensor, margin: float
) -> torch.Tensor:
    """Guo et al.'s margin loss over all in-batch pairs (negatives: different captions)."""
    d = torch.cdist(text_z, motion_z)  # d[i, j] = |t_i - m_j|
    pos = torch.diagonal(d) ** 2
    neg_mask = caption_ids[:, None] != caption_ids[None, :]
    neg = torch.clamp(margin - d, min=0.0) ** 2
    neg_term = (neg * neg_mask).sum() / neg_mask.sum().clamp(min=1)
    return pos.mean() + neg_term


class _PairEncoder(nn.Module):
    """Both encoders behind one ``forward``, the call DDP synchronises."""

    def __init__(self, evaluator: Evaluator):
        super().__init__()
        self.evaluator = evaluator

    def forward(self, text_emb: torch.Tensor, x: torch.Tensor, mask: torch.Tensor):
        return self.evaluator.encode_text(text_emb), self.evaluator.encode_motion(x, mask)


def _global_loss(
    tz: torch.Tensor, mz: torch.Tensor, caps: torch.Tensor, margin: float, ctx: ddp.DistContext
) -> torch.Tensor:
    """The margin loss of the global batch from this rank's live embeddings and the others' detached ones,
    scaled by W (DDP averages the ranks' gradients). ``caps``: the global batch's caption ids."""
    B, W = caps.shape[0], ctx.world_size
    rows = [ddp.shard_indices(B, r, W) for r in range(W)]
    tz_all = ddp.all_gather_rows(tz, [len(r) for r in rows])
    mz_all = ddp.all_gather_rows(mz, [len(r) for r in rows])
    tz_all[ctx.rank], mz_all[ctx.rank] = tz, mz
    order = torch.from_numpy(np.concatenate(rows)).to(caps.device)
    loss = contrastive_margin_loss(torch.cat(tz_all), torch.cat(mz_all), caps[order], margin)
    return loss * W


@dataclass
class TrainEvaluatorConfig(TrainerConfig):
    """``robotmdm train-evaluator``: train the text/motion evaluator on the dataset (shared fields: TrainerConfig)."""

    out: str = "checkpoints/evaluator.pt"
    """Checkpoint file (a JSON card beside it); resumed from when it exists."""
    text_cache: str | None = None
    """Caption embedding cache (.npz); default: '<out>.texts.npz'."""
    model: EvaluatorConfig = field(default_factory=EvaluatorConfig)
    """Evaluator shape and margin."""


def load_evaluator(path: str | Path, device: str | torch.device = "cpu") -> tuple[Evaluator, dict[str, Any]]:
    state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    model = Evaluator(EvaluatorConfig.from_dict(state["model_config"]))
    check_shapes(path, model, state["model"])
    model.load_state_dict(state["model"])
    return model.to(device).eval(), card


def train_evaluator(
    config: TrainEvaluatorConfig,
    clips: list[TrainClip] | None = None,
    embedder: TextEmbedder | None = None,
    data_hash: str | None = None,
) -> dict[str, Any]:
    """Train (or resume) the evaluator; returns {'path', 'steps', 'losses' (this run), 'loss'}."""
    config.validate(min_batch=2)  # the contrastive loss takes its negatives from the batch
    if clips is None:
        if not config.dataset:
            raise InputError("train-evaluator: no dataset given")
        clips, data_hash = clips_from_dataset(config.dataset)
    clips = [c for c in clips if c.captions and c.features.shape[0] >= 4]
    if not clips:
        raise InputError(f"{config.dataset or 'clips'}: no training clips with captions")
    data_hash = data_hash or clips_hash(clips)
    out = Path(config.out)
    ctx, device = ddp.init_distributed(config.device)
    ddp.check_batch(config.batch_size, ctx)
    embedder = embedder or TextEmbedder(
        config.text_cache or str(out) + ".texts.npz", allow_encoder=config.allow_encoder
    )
    unique = list(dict.fromkeys(c for clip in clips for c in clip.captions))
    row = {c: i for i, c in enumerate(unique)}
    text_table = torch.from_numpy(embed_captions(embedder, unique, ctx)).to(device)
    batcher = MotionBatcher(clips, [[row[c] for c in clip.captions] for clip in clips], config.model.max_frames)

    torch.manual_seed(config.seed)
    model = Evaluator(config.model)
    model.normalizer.fit([c.features for c in clips])
    model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr)
    g = torch.Generator().manual_seed(config.seed)
    step, wall_prev = 0, 0.0
    if config.resume and out.is_file():
        state, _ = load_checkpoint(out, CHECKPOINT_KIND, map_location=device)
        refuse_slim_resume(out, state)
        if state["model_config"] != asdict(config.model) or state["data_hash"] != data_hash:
            raise InputError(f"{out}: config or data differ from the checkpoint (use --no-resume)")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step, wall_prev = int(state["step"]), float(state["wall_time_s"])
        g.set_state(state["rng"]["generator"])
        torch.set_rng_state(state["rng"]["torch"])
    net = ddp.wrap_ddp(_PairEncoder(model), ctx, device) if ctx.enabled else None
    shard = torch.from_numpy(ddp.shard_indices(config.batch_size, ctx.rank, ctx.world_size)).to(device)

    clock = WallClock(config.minutes, config.checkpoint_minutes, ctx, wall_prev)

    def checkpoint(loss: float | None) -> None:
        if not ctx.is_main:
            return
        wall = clock.wall_time_s()
        st = {
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "wall_time_s": wall,
            "rng": {"generator": g.get_state(), "torch": torch.get_rng_state()},
            "model_config": asdict(config.model),
            "data_hash": data_hash,
        }
        card = {
            "config": asdict(config),
            "data_hash": data_hash,
            "steps": step,
            "wall_time_s": wall,
            "device": str(device),
            "metrics": {"loss": loss},
        }
        save_checkpoint(out, CHECKPOINT_KIND, st, card)

    losses: list[float] = []
    model.train()
    bar = tqdm(
        total=config.max_steps, initial=step, desc="train-evaluator", unit="step", disable=None if ctx.is_main else True
    )
    while (config.max_steps is None or step < config.max_steps) and not clock.out_of_time():
        x, mask, caps = batcher.sample(config.batch_size, g)
        caps_t = torch.from_numpy(caps).to(device)
        if net is not None:  # this rank's rows of the global batch
            x_t, mask_t = torch.from_numpy(x).to(device), torch.from_numpy(mask).to(device)
            tz, mz = net(text_table[caps_t[shard]], x_t[shard], mask_t[shard])
            scaled = _global_loss(tz, mz, caps_t, config.model.margin, ctx)
            loss = scaled.detach() / ctx.world_size
        else:
            tz = model.encode_text(text_table[caps_t])
            mz = model.encode_motion(torch.from_numpy(x).to(device), torch.from_numpy(mask).to(device))
            scaled = loss = contrastive_margin_loss(tz, mz, caps_t, config.model.margin)
        opt.zero_grad(set_to_none=True)
        scaled.backward()
        opt.step()
        step += 1
        losses.append(float(loss.detach()))
        bar.update(1)
        if clock.checkpoint_due():
            checkpoint(float(np.mean(losses[-100:])))
    bar.close()
    final = float(np.mean(losses[-100:])) if losses else None
    checkpoint(final)
    ddp.barrier()  # the checkpoint exists for every rank once this returns
    return {"path": out, "steps": step, "losses": losses, "loss": final}


def evaluate_sets(
    evaluator: Evaluator,
    text_emb: np.ndarray,
    motions: list[np.ndarray],
    reference_motions: list[np.ndarray],
    replications: int = 20,
    seed: int = 0,
    mm_motions: list[list[np.ndarray]] | None = None,
) -> dict[str, tuple[float, float]]:
    """Table-2 metrics of one motion set with its (n, 384) caption/prompt embeddings.

    ``reference_motions``: the test set (FID); ``mm_motions``: per text, 10-30 generations
    (MultiModality). Each replication reshuffles the R-precision batches and redraws the pairs;
    returns {metric: (mean, 1.96 std / sqrt(R))}. To also resample generations per replication,
    call :func:`metrics.replicate` with your own ``run_once``.
    """
    t = evaluator.embed_texts(text_emb)
    m = evaluator.embed_motions(motions)
    ref = evaluator.embed_motions(reference_motions)
    mm = None
    if mm_motions is not None:
        mm = np.stack([evaluator.embed_motions(group) for group in mm_motions])
    return metrics.replicate(lambda rng: metrics.protocol_metrics(t, m, ref, rng, mm), replications, seed)
