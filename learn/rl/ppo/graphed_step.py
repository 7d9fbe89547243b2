"""One step replayed from a CUDA graph: the launch overhead of a small network's update (or of the rollout's
inference), paid once.

PPO's update is 5 epochs x 4 minibatches of a ~0.5 M-parameter MLP. On a GPU each minibatch step (gather, forward,
loss, backward, gradient clip, fused Adam, the adaptive LR rule) is a few hundred small kernels, and the host's
Python and autograd bookkeeping to issue them takes longer than the GPU takes to run them: measured on an H100
(docs/bench/ppo_throughput_h100_session14.json), the update took 8.3 ms per policy step at 4,096 worlds and 8.8 ms
at 16,384, four times the data for the same time. A CUDA graph records the kernels of one step once and replays
them with one launch (torch.cuda.CUDAGraph; PyTorch's "whole-network capture").

What the step reads and writes must stay at the same addresses between replays: the parameters, the optimiser's
state (Adam with ``capturable=True``), the rollout buffers it gathers from, the input tensors :attr:`inputs` the
caller fills (the minibatch's indices; the observations the policy acts on and its noise), and whatever statistics it
accumulates in place. Tensors the step creates come from the graph's memory pool: after the capture, each replay
overwrites the same ones, so a caller that keeps them (as references the step stored) reads the newest replay's.
Gradients are allocated inside that pool at capture (the step sets them to None first, so backward writes rather
than accumulates). Python control flow in the step is frozen at capture: anything that changes it (an anchor set,
a checkpoint loaded into the optimiser) must call :meth:`reset`.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


class GraphedStep:
    """``step(*inputs)`` run eagerly for the first ``warmup`` calls (on a side stream, as capture requires), then
    captured once and replayed: every call does the same work on the same numbers as the eager step would.

    ``step``: the whole step on the device, in place, for input tensors shaped and typed as ``inputs_like`` (a
    minibatch's indices (batch,) int64; a batch of observations (W, num_obs) float32 and the policy's standard-normal
    noise (W, num_actions)); it must not read device values back to the host (no ``.item()``, ``float(t)``,
    data-dependent Python branches) and should draw no random numbers: what is random comes in as an input, drawn
    eagerly by the caller (a sampler inside a capture ties the CUDA generator's state to the graph, and a capture
    that fails halfway leaves the generator unusable for every later eager draw of the process).
    """

    def __init__(self, step: Callable[..., None], *inputs_like: torch.Tensor, warmup: int = 3):
        if not inputs_like:
            raise ValueError("GraphedStep needs at least one input tensor")
        for x in inputs_like:
            if x.device.type != "cuda":
                raise ValueError(f"GraphedStep needs a CUDA device, not {x.device}")
        self.step = step
        self.warmup = int(warmup)
        self.inputs = tuple(torch.zeros_like(x) for x in inputs_like)
        """The tensors the captured step reads: :meth:`__call__` copies its arguments into them."""
        self.graph: torch.cuda.CUDAGraph | None = None
        self._eager_calls = 0
        self.replays = 0
        """Calls served by a replay of the graph (a capture counts: it is replayed at once)."""

    @property
    def input(self) -> torch.Tensor:
        """The first input tensor (the only one of a one-input step)."""
        return self.inputs[0]

    def reset(self) -> None:
        """Forget the graph (and its memory pool): the next calls warm up and capture again."""
        self.graph, self._eager_calls = None, 0

    def __call__(self, *xs: torch.Tensor) -> None:
        if len(xs) != len(self.inputs):
            raise ValueError(f"GraphedStep: {len(xs)} inputs, captured for {len(self.inputs)}")
        for x, buf in zip(xs, self.inputs):
            if x.shape != buf.shape:
                raise ValueError(f"GraphedStep: input shape {tuple(x.shape)}, captured for {tuple(buf.shape)}")
            if x is not buf:  # a caller may fill an input in place (the act's noise): nothing to copy then
                buf.copy_(x)
        device = self.inputs[0].device
        if self.graph is None and self._eager_calls < self.warmup:
            # Warm-up on a side stream: lazy initialisations (cuBLAS workspaces, autograd's and the optimiser's
            # state) happen here, outside the capture, and these steps are ordinary training steps.
            side = torch.cuda.Stream(device=device)
            side.wait_stream(torch.cuda.current_stream(device))
            with torch.cuda.stream(side):
                self.step(*self.inputs)
            torch.cuda.current_stream(device).wait_stream(side)
            self._eager_calls += 1
            return
        if self.graph is None:
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):  # records the step; nothing runs until the replay below
                self.step(*self.inputs)
            self.graph = graph
        self.graph.replay()
        self.replays += 1
