"""What every trainer of the diffusion side shares: its base config, batches, the wall clock, EMA.

``train-mdm`` (Eq. 6), ``finetune`` (Eq. 7) and ``train-evaluator`` read the same kind of data
(clips with captions), draw batches the same way, run under a wall-clock budget with checkpoints at
a fixed period and resume exactly; the generators keep an exponential moving average of their
weights. Each piece lives here once:

* :class:`TrainerConfig`: the fields every such entry point has (data, output, budget, optimiser
  basics, seed, device, resume); each trainer's config extends it;
* :class:`MotionBatcher`: random (cropped clip, caption) batches from one seeded generator, built
  on the host; :class:`DeviceBatcher`: the same kind of batch with the whole training set resident
  on the device and every batch gathered there by torch ops, in length buckets (train-mdm);
* :class:`WallClock`: the budget (decided by rank 0 in a process group), the checkpoint period and
  the wall time accumulated across resumes;
* :class:`EMA`: theta_ema <- d theta_ema + (1 - d) theta with a warm-up of d;
* :class:`CsvLog`: a progress CSV whose columns are fixed by its first row (PPO, the critic).

Imports: robot and the shared ``learn`` modules only, so that every subsystem may use it.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from robotmdm.learn import distributed as ddp
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import pad_motions


@dataclass
class TrainerConfig:
    """Fields shared by the diffusion-side training entry points (train-mdm, finetune, train-evaluator)."""

    dataset: str = ""
    """Dataset folder (robot/dataset.py format); its 'train' split is used."""
    out: str = ""
    """Checkpoint file (a JSON card is written beside it); resumed from when it exists."""
    text_cache: str | None = None
    """Caption embedding cache (.npz); None: the trainer's default (see its config)."""
    allow_encoder: bool = True
    """Run the sentence encoder for captions missing from the cache (False on machines without it)."""
    minutes: float | None = 10.0
    """Wall-clock budget of this invocation [min]; None: no limit (then set max_steps)."""
    max_steps: int | None = None
    """Stop at this total step count (counted across resumes); None: budget only."""
    batch_size: int = 64
    """Motions (or text/motion pairs) per step."""
    lr: float = 1e-4
    """AdamW learning rate."""
    checkpoint_minutes: float = 5.0
    """Checkpoint period [min]."""
    seed: int = 0
    """Seed of weights, batches, noise and dropout."""
    device: str = "cpu"
    """Torch device."""
    resume: bool = True
    """Continue from ``out`` when it exists (False: start over and overwrite)."""

    def validate(self, min_batch: int = 1) -> None:
        """One InputError line for a shared field out of range (each trainer checks its own fields after)."""
        if self.batch_size < min_batch:
            raise InputError(f"batch_size must be >= {min_batch}, got {self.batch_size}")
        if self.minutes is None and self.max_steps is None:
            raise InputError("give a budget: minutes or max_steps")
        if self.minutes is not None and self.minutes < 0:
            raise InputError(f"minutes must be >= 0, got {self.minutes}")
        if self.lr <= 0:
            raise InputError(f"lr must be positive, got {self.lr}")


class MotionBatcher:
    """Random batches of (cropped clip, caption index), drawn from one ``torch.Generator``.

    ``clips[i]`` is an (n_i, 47) feature array (anything with a ``features`` attribute);
    ``caption_index[i]`` the rows of clip i's captions in the caller's embedding table. A clip longer
    than ``max_frames`` is cropped at a uniform random start; one of its captions is drawn uniformly.
    """

    def __init__(self, clips: list, caption_index: list[list[int]], max_frames: int):
        self.clips, self.caption_index, self.max_frames = clips, caption_index, max_frames

    def sample(self, batch_size: int, g: torch.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(motions (B, n, 47) zero-padded, mask (B, n) bool, caption rows (B,))."""
        ids = torch.randint(0, len(self.clips), (batch_size,), generator=g).tolist()
        u = torch.rand(batch_size, 2, generator=g).numpy()
        motions, caps = [], []
        for b, i in enumerate(ids):
            f = self.clips[i].features
            start = int(u[b, 0] * (f.shape[0] - self.max_frames + 1)) if f.shape[0] > self.max_frames else 0
            motions.append(f[start : start + self.max_frames])
            opts = self.caption_index[i]
            caps.append(opts[min(int(u[b, 1] * len(opts)), len(opts) - 1)])
        x, mask = pad_motions(motions)
        return x, mask, np.asarray(caps)


class DeviceBatcher:
    """Random (cropped clip, caption) batches drawn on the device from a resident copy of the data.

    The frames of every clip live in one (sum_i n_i, 47) tensor on ``device`` (passed through
    ``transform`` once, e.g. the normaliser); a batch is one gather, so no host array is built and
    nothing is copied per step. Clips are grouped into ``num_buckets`` length buckets (equal clip
    counts, by cropped length min(n_i, max_frames)); a batch holds clips of one bucket and is padded
    to that bucket's longest clip (rounded up to ``pad_multiple`` frames), not to ``max_frames``.
    The bucket of step k is drawn with probability proportional to its clip count (:meth:`bucket_of`,
    a pure function of (seed, k), so resume stays exact), then clips uniformly inside it: every clip
    is still drawn with probability 1/N per slot. Crop start and caption: as :class:`MotionBatcher`.
    """

    def __init__(
        self, clips: list, caption_index: list[list[int]], max_frames: int, device: torch.device | str = "cpu",
        num_buckets: int = 4, pad_multiple: int = 8, transform=None,
    ):  # fmt: skip
        if not clips or any(not c for c in caption_index):
            raise InputError("DeviceBatcher: every clip needs at least one caption")
        self.device, self.max_frames = torch.device(device), max_frames
        n = np.array([c.features.shape[0] for c in clips], dtype=np.int64)
        frames = torch.from_numpy(np.concatenate([np.asarray(c.features, np.float32) for c in clips]))
        frames = frames.to(self.device)
        self.frames = transform(frames) if transform is not None else frames
        """All frames (sum_i n_i, 47), clip i at rows offset[i] .. offset[i] + n_i."""
        self.offset = torch.from_numpy(np.concatenate([[0], np.cumsum(n)[:-1]])).to(self.device)
        self.length = torch.from_numpy(n).to(self.device)
        caps = [np.asarray(c, np.int64) for c in caption_index]
        self.cap_rows = torch.from_numpy(np.concatenate(caps)).to(self.device)
        self.cap_start = torch.from_numpy(np.concatenate([[0], np.cumsum([len(c) for c in caps])[:-1]])).to(self.device)
        self.cap_count = torch.tensor([len(c) for c in caps], device=self.device)
        crop = np.minimum(n, max_frames)
        order = np.argsort(crop, kind="stable")
        groups = [g for g in np.array_split(order, max(1, min(num_buckets, len(clips)))) if len(g)]
        self.bucket_members = [torch.from_numpy(g).to(self.device) for g in groups]
        """Clip indices of each bucket, shortest bucket first."""
        self.bucket_frames = [int(min(max_frames, -(-crop[g].max() // pad_multiple) * pad_multiple)) for g in groups]
        """Padded batch length of each bucket [frames]."""
        self.bucket_p = np.array([len(g) for g in groups], np.float64) / len(clips)

    def bucket_of(self, seed: int, step: int) -> int:
        """The bucket of training step ``step``: drawn with p_k = |bucket k| / N from (seed, step) alone."""
        if len(self.bucket_p) == 1:
            return 0
        return int(np.random.default_rng([seed, step, 0xB0C]).choice(len(self.bucket_p), p=self.bucket_p))

    def sample(
        self, batch_size: int, g: torch.Generator, bucket: int = 0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(motions (B, n_k, 47) zero-padded, mask (B, n_k) bool, caption rows (B,)) on the device, from
        ``g`` (a generator on the same device); n_k = ``bucket_frames[bucket]``."""
        members, n_k, dev = self.bucket_members[bucket], self.bucket_frames[bucket], self.device
        ids = members[torch.randint(0, len(members), (batch_size,), generator=g, device=dev)]
        u = torch.rand(batch_size, 2, generator=g, device=dev)
        n = self.length[ids]
        # Crop start s = floor(u (n - max_frames + 1)) for clips longer than max_frames, else 0.
        start = torch.where(n > self.max_frames, (u[:, 0] * (n - self.max_frames + 1)).long(), 0)
        valid = n.clamp(max=self.max_frames)  # no host scalar copied to the device
        f = torch.arange(n_k, device=dev)
        mask = f[None, :] < valid[:, None]
        rows = self.offset[ids, None] + start[:, None] + torch.minimum(f[None, :], valid[:, None] - 1)
        x = self.frames[rows] * mask[..., None]
        count = self.cap_count[ids]
        caps = self.cap_rows[self.cap_start[ids] + torch.minimum((u[:, 1] * count).long(), count - 1)]
        return x, mask, caps


class WallClock:
    """A training run's clock: its budget, its checkpoint period and its wall time across resumes.

    ``minutes`` None means no budget. In a process group (``ctx``) rank 0 decides when the budget is
    spent and every rank follows (so all ranks stop at the same step); ``ctx`` None: one process.
    """

    def __init__(
        self, minutes: float | None, checkpoint_minutes: float = 0.0, ctx: ddp.DistContext | None = None,
        wall_prev_s: float = 0.0,
    ):  # fmt: skip
        self.budget_s = None if minutes is None else minutes * 60.0
        self.period_s = checkpoint_minutes * 60.0
        self.ctx = ctx
        self.wall_prev_s = float(wall_prev_s)
        self.t0 = time.monotonic()
        self.last_checkpoint = self.t0

    def out_of_time(self) -> bool:
        """Whether the budget is spent (rank 0's answer for every rank)."""
        spent = self.budget_s is not None and time.monotonic() - self.t0 >= self.budget_s
        distributed = self.ctx is not None and self.ctx.enabled
        return ddp.agree(spent) if distributed and self.budget_s is not None else spent

    def checkpoint_due(self) -> bool:
        """True once per checkpoint period (the period restarts when it answers True)."""
        if time.monotonic() - self.last_checkpoint < self.period_s:
            return False
        self.last_checkpoint = time.monotonic()
        return True

    def wall_time_s(self) -> float:
        """Wall time of the whole run [s]: earlier invocations plus this one."""
        return self.wall_prev_s + time.monotonic() - self.t0


class EMA:
    """Exponential moving average of a model's weights: theta_ema <- d theta_ema + (1 - d) theta.

    The decay warms up as d_k = min(decay, (1 + k) / (10 + k)) over update k, so that early
    checkpoints of short runs are not dominated by the random initialisation. Buffers are copied.
    """

    def __init__(self, model: nn.Module, decay: float = 0.9999):
        if not 0.0 <= decay < 1.0:
            raise InputError(f"EMA decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.num_updates = 0
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    def current_decay(self) -> float:
        return min(self.decay, (1.0 + self.num_updates) / (10.0 + self.num_updates))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.current_decay()
        ema_p = list(self.model.parameters())
        if ema_p:  # one multi-tensor lerp for all parameters (a few kernel launches on CUDA, not one per tensor)
            torch._foreach_lerp_(ema_p, [p.detach() for p in model.parameters()], 1.0 - d)
        for be, b in zip(self.model.buffers(), model.buffers()):
            be.copy_(b)
        self.num_updates += 1

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "num_updates": self.num_updates, "decay": self.decay}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.num_updates = int(state["num_updates"])
        self.decay = float(state["decay"])


class CsvLog:
    """Append rows to a CSV whose columns are fixed by its first row (kept across resumes)."""

    def __init__(self, path: Path):
        self.path = path
        self.fields: list[str] | None = None
        if path.is_file() and path.stat().st_size > 0:
            with open(path, newline="") as f:
                self.fields = next(csv.reader(f), None)

    def write(self, row: dict[str, float]) -> None:
        new = self.fields is None
        if new:
            self.fields = list(row)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)


SMALL_BATCH_ROWS = 256
"""Largest batch that :func:`small_batch_threads` runs on one CPU thread."""


@contextlib.contextmanager
def small_batch_threads(device, rows: int) -> Iterator[None]:
    """Torch's intra-op threads set to 1 inside the block when it runs small batches on the CPU.

    A small network on a few hundred rows or fewer (the tracking policy on W worlds, one act per
    policy step) gains little from a second thread. When the other cores are busy, OpenMP's threads
    wait for each other instead: 32 ms against 0.2 ms per act of the shipped policy on 4 worlds on the
    2-core development machine (load average 3.5), 117 ms against 4.7 ms on 256. ``device``: a torch or
    Warp device or its name; ``rows``: the batch size of the block's calls. Restores the count after.
    """
    cpu = str(getattr(device, "alias", device)).startswith("cpu")
    if not cpu or rows > SMALL_BATCH_ROWS or torch.get_num_threads() == 1:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)
