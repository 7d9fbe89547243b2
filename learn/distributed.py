"""Data-parallel training with PyTorch's own ``torch.distributed``, one process per GPU, launched by torchrun.

    torchrun --nproc-per-node N cli.py train-mdm ...      (also finetune, train-evaluator, train-policy)

torchrun sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``;
:func:`init_distributed` reads them and joins the process group (backend ``nccl`` on CUDA, ``gloo``
on the CPU). Without them every helper here is a no-op for a single process, so single-process
training is unchanged.

Supervised stages (train-mdm, finetune, train-evaluator) split ONE global batch of size B: every
rank draws the whole batch and its random numbers (clips, crops, noise, diffusion steps, caption
drop mask) from the same seeded generator and keeps the rows :func:`shard_indices` assigns to it,
so N processes compute exactly the step one process computes with batch B. Gradients are averaged
by :class:`DataParallel` (``DistributedDataParallel``); a loss that is a ratio over the global batch
is rescaled on each rank by :func:`shard_weight` so that the average of the ranks' gradients is the
gradient of the global loss.

PPO (train-policy) follows rsl_rl's multi-GPU mode: each rank simulates its own worlds (seed + rank),
gradients are all-reduced per minibatch (:func:`all_reduce_grads`), the observation normaliser folds
in all-reduced batch statistics (:func:`all_reduce_moments`) and the adaptive learning rate uses
the KL averaged over ranks, so all ranks keep identical parameters.

Rank 0 writes logs and checkpoints; the others wait at :func:`barrier`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from robotmdm.robot.errors import InputError


@dataclass(frozen=True)
class DistContext:
    """Where this process stands in the process group (rank 0 of 1 when not distributed)."""

    rank: int = 0
    """Global rank of this process."""
    world_size: int = 1
    """Number of processes."""
    local_rank: int = 0
    """Rank on this host (selects the GPU)."""
    backend: str | None = None
    """'nccl', 'gloo' or None (not distributed)."""

    @property
    def enabled(self) -> bool:
        """True inside an initialised process group (also for a 1-process torchrun)."""
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs and checkpoints."""
        return self.rank == 0


def launched_by_torchrun() -> bool:
    """True when torchrun's environment variables are set."""
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def context() -> DistContext:
    """The current process group's context (single process when none is initialised)."""
    if not (dist.is_available() and dist.is_initialized()):
        return DistContext()
    return DistContext(
        rank=dist.get_rank(),
        world_size=dist.get_world_size(),
        local_rank=int(os.environ.get("LOCAL_RANK", dist.get_rank())),
        backend=str(dist.get_backend()),
    )


def resolve_device(device: str | torch.device | None, ctx: DistContext) -> torch.device:
    """The device of this rank: a CUDA device becomes ``cuda:<local_rank>`` in a process group."""
    dev = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    if ctx.enabled and dev.type == "cuda":
        return torch.device("cuda", ctx.local_rank)
    return dev


def init_distributed(device: str | torch.device | None = None) -> tuple[DistContext, torch.device]:
    """Join torchrun's process group when launched by torchrun (else a no-op); returns (context, device).

    Backend: nccl when ``device`` is CUDA, else gloo. Each rank uses ``cuda:<LOCAL_RANK>``.
    Calling it again in an initialised group returns the existing context.
    """
    if dist.is_available() and dist.is_initialized():
        ctx = context()
        return ctx, resolve_device(device, ctx)
    if not launched_by_torchrun():
        return DistContext(), resolve_device(device, DistContext())
    if not dist.is_available():
        raise InputError("torch.distributed is not available in this PyTorch build")
    want = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if want.type == "cuda":
        if not torch.cuda.is_available() or local_rank >= torch.cuda.device_count():
            raise InputError(f"rank with LOCAL_RANK={local_rank}: no such CUDA device")
        torch.cuda.set_device(local_rank)
        backend = "nccl"
    else:
        backend = "gloo"
    dist.init_process_group(backend=backend)
    ctx = context()
    return ctx, resolve_device(want, ctx)


def shutdown() -> None:
    """Leave the process group (if any)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier() -> None:
    """Wait for all ranks (no-op for one process)."""
    if context().enabled:
        dist.barrier()


# ---------------------------------------------------------------------------------------------
# Sharding the global batch
# ---------------------------------------------------------------------------------------------
def shard_indices(n: int, rank: int, world_size: int) -> np.ndarray:
    """Rows of a global batch of ``n`` that ``rank`` takes: rank, rank + W, rank + 2W, ...

    As ``DistributedSampler`` interleaves a dataset, but without padding: the shards partition
    ``range(n)`` exactly (sizes differ by at most one), so nothing is counted twice.
    """
    if world_size < 1 or not 0 <= rank < world_size:
        raise ValueError(f"rank {rank} outside a world of {world_size}")
    return np.arange(rank, n, world_size)


def check_batch(batch_size: int, ctx: DistContext, what: str = "batch_size") -> None:
    """Every rank needs at least one row of the global batch."""
    if batch_size < ctx.world_size:
        raise InputError(f"{what} {batch_size} is smaller than the {ctx.world_size} processes")


def shard_weight(local: float | torch.Tensor, total: float | torch.Tensor, world_size: int) -> float | torch.Tensor:
    """Factor W local / total that turns a rank's ratio ``sum_local / local`` into its share of the global
    ratio ``sum_all / total``: DDP averages gradients over W ranks, and
    (1 / W) sum_r W (local_r / total) (sum_r / local_r) = sum_all / total."""
    return world_size * local / total


# ---------------------------------------------------------------------------------------------
# Collectives
# ---------------------------------------------------------------------------------------------
def all_reduce_sum(t: torch.Tensor) -> torch.Tensor:
    """Sum of ``t`` over ranks (in place; returned for chaining). No-op for one process."""
    if context().enabled:
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def all_reduce_mean(t: torch.Tensor) -> torch.Tensor:
    """Mean of ``t`` over ranks (in place; returned). No-op for one process."""
    ctx = context()
    if ctx.enabled and ctx.world_size > 1:
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
        t /= ctx.world_size
    return t


def broadcast_object(obj: Any, src: int = 0) -> Any:
    """Rank ``src``'s picklable ``obj`` on every rank."""
    if not context().enabled:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


def agree(flag: bool) -> bool:
    """Rank 0's decision (e.g. 'the wall-clock budget is spent') on every rank, so all stop together."""
    return bool(broadcast_object(bool(flag)))


@torch.no_grad()
def broadcast_module(module: nn.Module, src: int = 0) -> None:
    """Copy rank ``src``'s parameters and buffers into ``module`` on every rank."""
    if not context().enabled:
        return
    for t in list(module.parameters()) + list(module.buffers()):
        dist.broadcast(t.data, src=src)


def all_reduce_grads(params: Iterable[nn.Parameter]) -> None:
    """Average the gradients of ``params`` over ranks in one flat all-reduce (rsl_rl's multi-GPU update).

    Parameters without a gradient on this rank count as zero (and then get one)."""
    ctx = context()
    if not ctx.enabled or ctx.world_size == 1:
        return
    params = [p for p in params if p.requires_grad]
    for p in params:
        if p.grad is None:
            p.grad = torch.zeros_like(p)
    flat = torch.cat([p.grad.reshape(-1) for p in params])
    dist.all_reduce(flat, op=dist.ReduceOp.SUM)
    flat /= ctx.world_size
    offset = 0
    for p in params:
        n = p.numel()
        p.grad.copy_(flat[offset : offset + n].view_as(p))
        offset += n


@torch.no_grad()
def all_reduce_moments(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Mean, population variance and count of the samples ``x`` (n, ...) of ALL ranks (float64).

    Each rank contributes (n_r, n_r mean_r, n_r (var_r + mean_r^2)); the global moments follow as
    mean = sum n_r mean_r / n, var = sum n_r (var_r + mean_r^2) / n - mean^2.
    """
    shape = x.shape[1:]
    x = x.detach().to(torch.float64).reshape(x.shape[0], -1)
    n_local = float(x.shape[0])
    mean = x.mean(0) if n_local > 0 else x.new_zeros(x.shape[1])
    var = x.var(0, unbiased=False) if n_local > 0 else x.new_zeros(x.shape[1])
    ctx = context()
    if not ctx.enabled or ctx.world_size == 1:
        return mean.reshape(shape), var.reshape(shape), n_local
    # Two passes: the global mean first, then the spread about it (stable where |mean| >> std).
    buf = torch.cat([mean * n_local, x.new_tensor([n_local])])
    dist.all_reduce(buf, op=dist.ReduceOp.SUM)
    n = float(buf[-1])
    g_mean = buf[:-1] / max(n, 1.0)
    m2 = n_local * (var + (mean - g_mean).square())
    dist.all_reduce(m2, op=dist.ReduceOp.SUM)
    return g_mean.reshape(shape), (m2 / max(n, 1.0)).reshape(shape), n


def all_gather_rows(z: torch.Tensor, sizes: list[int]) -> list[torch.Tensor]:
    """Every rank's ``z`` (sizes[r] rows each, other dims equal), detached, as a list in rank order."""
    ctx = context()
    if not ctx.enabled or ctx.world_size == 1:
        return [z.detach()]
    m = max(sizes)
    pad = z.detach().new_zeros((m, *z.shape[1:]))
    pad[: z.shape[0]] = z.detach()
    out = [torch.empty_like(pad) for _ in range(ctx.world_size)]
    dist.all_gather(out, pad)
    return [o[:s] for o, s in zip(out, sizes)]


# ---------------------------------------------------------------------------------------------
# DDP
# ---------------------------------------------------------------------------------------------
class DataParallel(DistributedDataParallel):
    """``DistributedDataParallel`` whose attribute look-ups fall through to the wrapped module, so code
    written for the bare model (``model.config``, ``model.normalizer``) takes the wrapper unchanged."""

    def __getattr__(self, name: str) -> Any:
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.module, name)


def wrap_ddp(model: nn.Module, ctx: DistContext, device: torch.device) -> nn.Module:
    """``model`` wrapped in :class:`DataParallel` inside a process group, else ``model`` itself.

    DDP broadcasts rank 0's parameters and buffers at construction, so every rank starts equal."""
    if not ctx.enabled:
        return model
    ids = [device.index] if device.type == "cuda" else None
    return DataParallel(model, device_ids=ids, output_device=ids[0] if ids else None)
