"""Shared test fixtures. Every test runs on the CPU; tests marked ``cuda`` skip without a GPU."""

from __future__ import annotations

import importlib.util
import os
import tempfile
from pathlib import Path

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


def train_tiny_mdm(tmp, captions: list[str], seed: int = 0):
    """A 1-layer, 32-wide MDM trained 4 steps on one synthetic 2-s clip per caption, with a random unit
    text embedding per caption in ``tmp/mdm.pt.texts.npz``. Returns (TrainMDMConfig, clips, cache path)."""
    import numpy as np

    from robotmdm.learn.diffusion.mdm import MDMConfig
    from robotmdm.learn.diffusion.scheduler import SchedulerConfig
    from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
    from robotmdm.learn.diffusion.train_mdm import TrainClip, TrainMDMConfig, train_mdm
    from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL

    rng = np.random.default_rng(seed)
    cache_path = tmp / "mdm.pt.texts.npz"
    v = rng.normal(size=(len(captions), EMBED_DIM)).astype(np.float32)
    cache = EmbeddingCache(cache_path)
    cache.put(captions, v / np.linalg.norm(v, axis=1, keepdims=True))
    cache.save()
    clips = []
    for k, cap in enumerate(captions):
        t = np.arange(60) / 30.0
        f = np.zeros((60, FEATURE_DIM), np.float32)
        f[:, 0] = 0.45
        q = 0.1 * np.sin(2 * np.pi * (0.5 + 0.5 * k) * t[:, None] + rng.uniform(0, 6, 20))
        f[:, JOINT_POS], f[:, JOINT_VEL] = q, np.gradient(q, 1 / 30.0, axis=0)
        clips.append(TrainClip(f, [cap]))
    cfg = TrainMDMConfig(
        out=str(tmp / "mdm.pt"), text_cache=str(cache_path), allow_encoder=False, minutes=None, max_steps=4,
        batch_size=4, lr=1e-3, ema_decay=0.9,
        model=MDMConfig(d_model=32, num_layers=1, num_heads=2, ff_dim=64, dropout=0.0, max_frames=60),
        diffusion=SchedulerConfig(num_train_timesteps=10),
    )  # fmt: skip
    train_mdm(cfg, clips=clips)
    return cfg, clips, cache_path


def load_bench(name: str):
    """The benchmark script bench/<name>.py as a module (bench/ is not a package): its functions under test."""
    path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
