"""Small helpers shared by the Warp kernels: device selection, float types, quaternion layout.

Numpy code and motion files store quaternions as (w, x, y, z), as MuJoCo does; Warp's ``wp.quat``
is (x, y, z, w). The conversion happens here, at the numpy boundary, and nowhere else.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from robotmdm.robot.console import quiet_native_stderr, verbose
from robotmdm.robot.devices import check_device
from robotmdm.robot.errors import InputError

wp.config.quiet = True

wp_float = wp.float32
"""Warp scalar type of every kernel array (positions [m], angles [rad], ...)."""
np_float = np.float32
"""The numpy dtype matching :data:`wp_float`."""

_initialised = False


def init_warp() -> None:
    """Initialise Warp once, quietly: no banner, and no "Warp CUDA warning: Could not find or load the
    NVIDIA CUDA driver" on a CPU machine (printed by Warp's C++ to fd 2); ``--verbose`` shows both."""
    global _initialised
    if not _initialised:
        if verbose():
            wp.config.log_level = wp.LOG_INFO
        with quiet_native_stderr():
            wp.init()
        _initialised = True


def cuda_available() -> bool:
    init_warp()
    return bool(wp.is_cuda_available())


def resolve_device(device: str | wp.context.Device | None = "cpu") -> wp.context.Device:
    """The Warp device for ``device``: a name ('cpu', 'cuda', 'cuda:0'), a device, or None.

    None picks 'cuda:0' where CUDA is present, else 'cpu'. A CUDA name on a machine without CUDA is one
    InputError line (``robot.devices.check_device``).
    """
    if isinstance(device, str):
        check_device(device)
    init_warp()
    if device is None:
        device = "cuda:0" if wp.is_cuda_available() else "cpu"
    return wp.get_device(device)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z) -> (x, y, z, w)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) -> (w, x, y, z)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def transforms_from_numpy(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Positions (..., 3) and (w, x, y, z) quaternions (..., 4) -> Warp transform rows (..., 7),
    laid out (px, py, pz, qx, qy, qz, qw) as ``wp.transform``."""
    pos = np.asarray(pos, dtype=np_float)
    quat = wxyz_to_xyzw(np.asarray(quat_wxyz, dtype=np_float))
    return np.ascontiguousarray(np.concatenate([pos, quat], axis=-1), dtype=np_float)


def transforms_to_numpy(tf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Warp transform rows (..., 7) -> positions (..., 3) and (w, x, y, z) quaternions (..., 4)."""
    tf = np.asarray(tf)
    return tf[..., 0:3].copy(), xyzw_to_wxyz(tf[..., 3:7])


def as_batch(x: np.ndarray, last: int, what: str) -> np.ndarray:
    """``x`` as a float (N, last) array; a single row (last,) becomes (1, last)."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != last:
        raise InputError(f"{what}: expected shape (N, {last}), got {tuple(np.shape(x))}")
    return a


BLOCK_DIM_DEFAULT = 256
"""Warp's own threads per CUDA block (what every launch used before :func:`launch`)."""
_block_dim_override: int | None = None


def set_block_dim(block_dim: int | None) -> None:
    """Fix the CUDA threads per block of every later :func:`launch` (None: :func:`block_dim_for` picks). For
    benchmarks comparing block sizes in one run; a captured CUDA graph keeps the size it was captured with."""
    global _block_dim_override
    if block_dim is not None and (block_dim < 32 or block_dim > 1024 or block_dim % 32):
        raise InputError(f"block_dim {block_dim}: give a multiple of 32 in [32, 1024]")
    _block_dim_override = block_dim


def block_dim_for(device, threads: int) -> int:
    """CUDA threads per block for a launch of ``threads`` threads: the largest power of two from 32 (one warp) to
    :data:`BLOCK_DIM_DEFAULT` that still gives every SM of the card a block. Our kernels run one thread per world
    (or per world and body); at Warp's 256 a launch over 4,096 worlds is 16 blocks, i.e. 16 of an H100's 132 SMs
    busy and the rest idle. Ignored on the CPU (Warp's CPU kernels loop over threads)."""
    if _block_dim_override is not None:
        return _block_dim_override
    dev = wp.get_device(device)
    if dev.is_cpu:
        return BLOCK_DIM_DEFAULT
    return block_dim_for_sms(int(getattr(dev, "sm_count", 0) or 0), threads)


def block_dim_for_sms(sm_count: int, threads: int) -> int:
    """:func:`block_dim_for` on a card of ``sm_count`` SMs: halve 256 while the launch would fill fewer blocks than
    SMs, down to 32 (4,096 threads on 132 SMs: 32 per block, 128 blocks; 16,384: 64; 65,536 and more: 256)."""
    b = BLOCK_DIM_DEFAULT
    while b > 32 and threads < b * max(sm_count, 1):
        b //= 2
    return b


def launch(kernel, dim, inputs=None, outputs=None, device=None, **kw) -> None:
    """``wp.launch`` with the block size of :func:`block_dim_for` (the kernels' one launch helper)."""
    threads = int(np.prod(dim)) if isinstance(dim, (tuple, list)) else int(dim)
    device = wp.get_device(device)
    wp.launch(
        kernel, dim=dim, inputs=inputs or [], outputs=outputs or [], device=device,
        block_dim=block_dim_for(device, threads), **kw,
    )  # fmt: skip
