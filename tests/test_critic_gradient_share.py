"""bench/critic_gradient_share.py: where Eq. 7's critic gradient acts, per feature-column group."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from conftest import load_bench
from test_finetune import synthetic_clips, velocity_critic

from robotmdm.robot.motion import FEATURE_DIM, JOINT_VEL

REPO = Path(__file__).resolve().parents[1]


def _bench():
    mod = load_bench("critic_gradient_share")
    return mod


def test_groups_partition_the_features():
    groups = _bench().column_groups()
    cols = np.concatenate(list(groups.values()))
    assert sorted(cols.tolist()) == list(range(FEATURE_DIM))
    assert [len(g) for g in groups.values()] == [7, 20, 20]


def test_gradient_energy_is_where_the_critic_reads():
    """The velocity critic reads joint velocities only: all the energy sits in JOINT_VEL, scaled by std^2."""
    bench = _bench()
    critic = velocity_critic()
    motions = [c.features for c in synthetic_clips()]
    ones = bench.gradient_energy(critic, torch.ones(FEATURE_DIM), motions)
    assert ones[: JOINT_VEL.start].max() == 0.0 and ones[JOINT_VEL].min() > 0.0
    std = torch.ones(FEATURE_DIM)
    std[JOINT_VEL.start] = 3.0
    scaled = bench.gradient_energy(critic, std, motions)
    np.testing.assert_allclose(scaled[JOINT_VEL.start], 9.0 * ones[JOINT_VEL.start], rtol=1e-5)
    np.testing.assert_allclose(scaled[JOINT_VEL.start + 1 :], ones[JOINT_VEL.start + 1 :], rtol=1e-6)
