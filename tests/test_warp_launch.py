"""kernels.warp_util.launch: the CUDA block size follows the world count and the card's SMs; an override for
benchmarks; the CPU path unchanged."""

import numpy as np
import pytest
import warp as wp

from robotmdm.kernels.warp_util import (
    BLOCK_DIM_DEFAULT,
    block_dim_for,
    block_dim_for_sms,
    init_warp,
    launch,
    set_block_dim,
)
from robotmdm.robot.errors import InputError


def test_block_dim_fills_every_sm_before_it_grows():
    h100 = 132
    assert block_dim_for_sms(h100, 4096) == 32  # 128 blocks, not 16 of 256
    assert block_dim_for_sms(h100, 16384) == 64  # 256 blocks
    assert block_dim_for_sms(h100, 65536) == 256 == BLOCK_DIM_DEFAULT
    assert block_dim_for_sms(h100, 1) == 32
    for threads in (1, 100, 4096, 10_000, 16384, 40_000, 1_000_000):
        b = block_dim_for_sms(h100, threads)
        assert 32 <= b <= 256 and b & (b - 1) == 0
        # the largest such size: one step up would leave SMs without a block
        assert b == 256 or threads < 2 * b * h100
        assert b == 32 or threads >= b * h100


def test_override_and_its_bounds():
    init_warp()
    try:
        set_block_dim(128)
        assert block_dim_for("cpu", 4096) == 128
    finally:
        set_block_dim(None)
    assert block_dim_for("cpu", 4096) == BLOCK_DIM_DEFAULT  # ignored on the CPU anyway
    for bad in (16, 100, 2048):
        with pytest.raises(InputError, match=f"block_dim {bad}"):
            set_block_dim(bad)


@wp.kernel
def _scale_kernel(x: wp.array2d(dtype=float), s: float, y: wp.array2d(dtype=float)):
    i, j = wp.tid()
    y[i, j] = s * x[i, j]


def test_launch_runs_a_2d_kernel_on_the_cpu():
    init_warp()
    x = wp.array(np.arange(12, dtype=np.float32).reshape(3, 4), dtype=float, device="cpu")
    y = wp.zeros((3, 4), dtype=float, device="cpu")
    launch(_scale_kernel, dim=(3, 4), inputs=[x, 2.0], outputs=[y], device="cpu")
    np.testing.assert_array_equal(y.numpy(), 2.0 * np.arange(12, dtype=np.float32).reshape(3, 4))
