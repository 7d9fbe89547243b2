"""Shared test fixtures. Every test runs on the CPU; tests marked ``cuda`` skip without a GPU."""

from __future__ import annotations

import os
import tempfile

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
# Caches the code keeps per user (caption embeddings) go to a folder of this test session, not ~/.cache.
os.environ.setdefault("ROBOTMDM_CACHE", tempfile.mkdtemp(prefix="robotmdm-test-cache-"))


def pytest_configure(config):
    config.addinivalue_line("markers", "cuda: needs a CUDA device (skipped without one)")
    config.addinivalue_line("markers", "slow: longer end-to-end test (still CPU, still in CI)")


def _cuda_available() -> bool:
    try:
        from robotmdm.kernels.warp_util import cuda_available

        return cuda_available()  # a quiet Warp start-up (robot/console.py)
    except Exception:  # pragma: no cover - warp missing or broken
        return False


def pytest_collection_modifyitems(config, items):
    if _cuda_available():
        return
    skip = pytest.mark.skip(reason="no CUDA device")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Every test runs torch on one intra-op thread: the tiny models of the tests run fastest, and
    reproducibly, that way on a shared 2-core machine (OpenMP threads spin against each other).
    Module-scoped fixtures that train models set it themselves (they run before this)."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def robot():
    from robotmdm.robot.description import load_robot

    return load_robot()


def warp_devices() -> list[str]:
    """Devices every kernel test runs on: always 'cpu', plus 'cuda:0' where present."""
    return ["cpu"] + (["cuda:0"] if _cuda_available() else [])
