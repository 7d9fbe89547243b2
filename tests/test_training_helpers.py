"""Shared training helpers of learn/training.py that no trainer's test covers on its own."""

from __future__ import annotations

import pytest
import torch

from robotmdm.learn.training import SMALL_BATCH_ROWS, small_batch_threads


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


def test_small_batch_threads_one_thread_for_small_cpu_batches_and_restores(two_threads):
    with small_batch_threads("cpu", 4):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == 2
    with small_batch_threads(torch.device("cpu"), SMALL_BATCH_ROWS):
        assert torch.get_num_threads() == 1
    with pytest.raises(RuntimeError):  # restored on an exception too
        with small_batch_threads("cpu", 1):
            raise RuntimeError("boom")
    assert torch.get_num_threads() == 2


def test_small_batch_threads_leaves_large_batches_and_cuda_alone(two_threads):
    with small_batch_threads("cpu", SMALL_BATCH_ROWS + 1):
        assert torch.get_num_threads() == 2
    with small_batch_threads("cuda:0", 4):
        assert torch.get_num_threads() == 2
    wp = pytest.importorskip("warp")
    with small_batch_threads(wp.get_device("cpu"), 4):  # a Warp device is recognised by its alias
        assert torch.get_num_threads() == 1
