"""Device names given by the user (``--device``), checked once before any work.

``check_device("cuda:1", "--device")`` accepts ``cpu``, ``cuda`` and ``cuda:N``; a CUDA name on a
machine without a usable NVIDIA driver, or ``cuda:N`` past the last card, is one InputError line.
The driver library is looked for directly (``libcuda`` through ctypes, the cards in /proc), so
the check costs milliseconds and imports neither torch nor warp: the CLI calls it while parsing,
and ``kernels.warp_util.resolve_device`` and the torch loaders call it too.
"""

from __future__ import annotations

import ctypes
import functools
import re
from pathlib import Path

from robotmdm.robot.errors import InputError

_DEVICE_RE = re.compile(r"^(cpu|cuda)(?::(\d+))?$")


@functools.cache
def cuda_device_count() -> int | None:
    """Number of CUDA devices: 0 when the NVIDIA driver library does not load; else the cards the driver
    lists in /proc/driver/nvidia/gpus, or None (unknown: there is a driver) where that folder is absent.
    The driver is loaded, never initialised (no ``cuInit``: that would taint processes forked later)."""
    for name in ("libcuda.so.1", "libcuda.so", "nvcuda.dll", "libcuda.dylib"):
        try:
            ctypes.CDLL(name)
            break
        except OSError:
            continue
    else:
        return 0
    gpus = Path("/proc/driver/nvidia/gpus")
    try:
        return sum(1 for _ in gpus.iterdir()) if gpus.is_dir() else None
    except OSError:
        return None


def default_device() -> str:
    """``cuda`` where this machine has an NVIDIA driver and a card (as :func:`cuda_device_count` finds them), else
    ``cpu``: the default of the ``--device`` flags of the GPU-minded scripts (bench/table3_protocols.py and the
    others that sample or score), so a run on a GPU machine that forgets the flag does not sample on its CPU."""
    return "cpu" if cuda_device_count() == 0 else "cuda"


def check_device(device: str | None, flag: str = "--device") -> str | None:
    """``device`` unchanged if this machine can run on it; None (the caller's default) passes."""
    if device is None:
        return None
    name = str(device).strip()
    m = _DEVICE_RE.match(name)
    if m is None:
        raise InputError(f"{flag} {device}: expected cpu, cuda or cuda:N")
    if m.group(1) == "cuda":
        count = cuda_device_count()
        if count == 0:
            raise InputError(
                f"{flag} {device}: CUDA is not available on this machine (no NVIDIA driver or GPU); use cpu"
            )
        index = int(m.group(2) or 0)
        if count is not None and index >= count:
            raise InputError(f"{flag} {device}: this machine has {count} CUDA device(s) (cuda:0..cuda:{count - 1})")
    return name
