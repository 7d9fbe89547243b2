"""One normalisation rule for every model that reads motion features (the (n, 47) columns of
``robot/motion.py``): the critic v(m), the MDM denoiser and the text/motion evaluator.

Per column c with training mean mu_c and standard deviation s_c (population, over every valid frame
the model learnt from), and the floor f_c of the column's group (physical units, below):

    y_c = clip((x_c - mu_c) / s_c, -clip, +clip)     if s_c >  f_c
    y_c = 0                                          if s_c <= f_c   (the column is constant)

A column that was constant in training (column 6, the rotation-vector z of the root in the heading
frame, is zero by construction) therefore carries no signal into the network, whatever a generator
writes there: its first-layer weights were never trained, so any input there would be read through
random weights. Clipping bounds what an out-of-range input of any other column can do.

The floors sit below every real column's spread in the shipped data (the smallest, root roll, has
s = 8e-3 rad) and far above the numerical noise of a constant column (s ~ 1e-17):

========================  ======  ================
group                      floor   unit
========================  ======  ================
root height                1e-3    m
root linear velocity       1e-2    m/s
root yaw rate              1e-2    rad/s
root orientation           1e-3    rad
joint positions            1e-3    rad
joint velocities           1e-2    rad/s
========================  ======  ================

:class:`RunningMeanVar` holds the mergeable running statistics (Chan et al.'s parallel formula) that
the PPO observation normaliser and :class:`FeatureNormalizer` share; the PPO observation normaliser
keeps its own output rule (its observations are not motion features, and the shipped policy was
trained with it).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, ROOT_HEIGHT, ROOT_ROT, ROOT_VEL_XY, ROOT_YAW_RATE

FLOOR_ROOT_HEIGHT_M = 1e-3
"""Std floor of the root height [m]."""
FLOOR_ROOT_VEL_M_S = 1e-2
"""Std floor of the root linear velocity in the heading frame [m/s]."""
FLOOR_YAW_RATE_RAD_S = 1e-2
"""Std floor of the root yaw rate [rad/s]."""
FLOOR_ROOT_ROT_RAD = 1e-3
"""Std floor of the root orientation relative to the heading frame (rotation vector) [rad]."""
FLOOR_JOINT_POS_RAD = 1e-3
"""Std floor of the joint positions [rad]."""
FLOOR_JOINT_VEL_RAD_S = 1e-2
"""Std floor of the joint velocities [rad/s]."""
INPUT_CLIP = 5.0
"""Normalised inputs of the critic are clipped to +- this many training standard deviations."""


def feature_std_floor() -> np.ndarray:
    """The std floor of each of the 47 feature columns in physical units (table above), shape (47,)."""
    f = np.zeros(FEATURE_DIM)
    f[ROOT_HEIGHT] = FLOOR_ROOT_HEIGHT_M
    f[ROOT_VEL_XY] = FLOOR_ROOT_VEL_M_S
    f[ROOT_YAW_RATE] = FLOOR_YAW_RATE_RAD_S
    f[ROOT_ROT] = FLOOR_ROOT_ROT_RAD
    f[JOINT_POS] = FLOOR_JOINT_POS_RAD
    f[JOINT_VEL] = FLOOR_JOINT_VEL_RAD_S
    return f


def live_columns(std: torch.Tensor, floor: torch.Tensor | None = None) -> torch.Tensor:
    """True where a column varied in training (std above its floor), shape of ``std``; (47,) by default."""
    floor = torch.as_tensor(feature_std_floor() if floor is None else floor, dtype=std.dtype, device=std.device)
    return std > floor * (1.0 + 1e-6)  # a std stored at exactly the floor (MDM's fit) counts as constant


def standardize(
    x: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, clip: float | None = INPUT_CLIP
) -> torch.Tensor:
    """The rule of the module docstring: (x - mean) / std on live columns, 0 on constant ones, clipped.

    ``x`` (..., 47); ``mean``, ``std`` (47,) training statistics (std the plain spread, not floored);
    ``clip``: None keeps the normalised value unbounded (a generator's own space must stay invertible).
    """
    live = live_columns(std)
    y = (x - mean.to(x.dtype)) / std.clamp(min=1e-12).to(x.dtype)
    y = torch.where(live.to(x.device), y, torch.zeros_like(y))
    return y if clip is None else y.clamp(-clip, clip)


class RunningMeanVar(nn.Module):
    """Mean and population variance of every sample seen so far, as float64 buffers (they travel in
    ``state_dict``). ``update`` folds in a batch, ``merge`` another estimate (mean_b, var_b, n_b),
    e.g. one all-reduced from other GPUs (Chan et al.):

        n = n_a + n_b,  d = mean_b - mean_a,
        mean = mean_a + d n_b / n,
        var  = (var_a n_a + var_b n_b + d^2 n_a n_b / n) / n.
    """

    mean: torch.Tensor
    var: torch.Tensor
    count: torch.Tensor

    def __init__(self, shape: int | tuple[int, ...]):
        super().__init__()
        shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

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
        if isinstance(count_b, torch.Tensor):
            n_b = count_b.to(dtype=torch.float64, device=self.count.device)
            if float(n_b) <= 0:
                return
        else:  # a host number stays one (a float64 kernel argument): no device copy or sync per batch
            n_b = float(count_b)
            if n_b <= 0:
                return
        mean_b = mean_b.to(self.mean)
        var_b = var_b.to(self.var)
        n_a = self.count
        n = n_a + n_b
        d = mean_b - self.mean
        self.mean.copy_(self.mean + d * (n_b / n))
        self.var.copy_((self.var * n_a + var_b * n_b + d.square() * (n_a * n_b / n)) / n)
        self.count.copy_(n)


class FeatureNormalizer(RunningMeanVar):
    """Running statistics of motion features (..., 47) and the rule of the module docstring.

    ``legacy``: the rule before it existed, y = (x - mean) / sqrt(var + 1e-8), unclipped (kept to
    measure what the rule changes; the shipped critic's saved statistics load under either).
    """

    def __init__(self, clip: float | None = INPUT_CLIP, legacy: bool = False):
        super().__init__(FEATURE_DIM)
        self.clip = clip
        self.legacy = legacy

    @property
    def std(self) -> torch.Tensor:
        """Training spread of each column, sqrt(var) (float64, (47,))."""
        return torch.sqrt(self.var.clamp(min=0.0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.legacy:
            return (x - self.mean.to(x.dtype)) / torch.sqrt(self.var + 1e-8).to(x.dtype)
        return standardize(x, self.mean.float(), self.std.float(), self.clip)
