"""bench/rotation_criterion.py: the twist-free swing of a root rotation, and the two rotation errors it compares."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import load_bench

from robotmdm.kernels.tracking import TrackingConfig
from robotmdm.robot.motion import FEATURE_DIM, ROOT_HEIGHT, ROOT_ROT, heading_decompose
from robotmdm.robot.rotations import quat_from_axis_angle, quat_mul, quat_rotate, quat_to_rotvec

ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("rotation_criterion")
Z = np.array([0.0, 0.0, 1.0])


def _features(q: np.ndarray) -> np.ndarray:
    """(n, 47) features with the heading-free part of world rotations q (n, 4) as the task computes it."""
    f = np.zeros((len(q), FEATURE_DIM), np.float32)
    f[:, ROOT_ROT] = quat_to_rotvec(heading_decompose(q)[1])
    f[:, ROOT_HEIGHT] = 0.5
    return f


def test_swing_drops_the_turn_about_the_vertical_and_keeps_the_tilt():
    rng = np.random.default_rng(0)
    axes = np.concatenate([rng.normal(size=(16, 2)), np.zeros((16, 1))], axis=1)
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    s = quat_from_axis_angle(axes, rng.uniform(0.0, 2.5, 16))  # rotations about horizontal axes
    q = quat_mul(quat_from_axis_angle(np.broadcast_to(Z, (16, 3)), rng.uniform(-3.0, 3.0, 16)), s)
    got = bench.swing(q)
    np.testing.assert_allclose(np.abs((got * s).sum(axis=1)), 1.0, atol=1e-9)  # the same rotation (up to sign)
    np.testing.assert_allclose(got[:, 3], 0.0, atol=1e-12)
    zs = np.broadcast_to(Z, (16, 3))
    np.testing.assert_allclose(quat_rotate(got, zs)[:, 2], quat_rotate(q, zs)[:, 2], atol=1e-9)  # the up axis's tilt


def test_deep_bend_turned_about_its_own_up_axis_reads_larger_heading_free_than_twist_free():
    """Bent 80 deg forward, the robot turned 10 deg from the reference about its own up axis (nearly horizontal now):
    its x axis swings sideways, the heading of its ground projection moves about six times as far, and the
    heading-free angle the task compares reads 45 deg for a 10-deg difference; the twist-free angle stays near 10.
    Upright, the two agree."""
    pitch = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(80.0))
    turn = quat_from_axis_angle(Z, np.radians(10.0))
    theta, theta_sw = bench.rotation_errors(_features(quat_mul(pitch, turn)[None]), _features(pitch[None]))
    assert np.degrees(theta[0]) > 40.0 and 8.0 < np.degrees(theta_sw[0]) < 15.0
    roll = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.radians(10.0))
    upright = bench.rotation_errors(_features(roll[None]), _features(np.array([[1.0, 0.0, 0.0, 0.0]])))
    np.testing.assert_allclose(np.degrees(upright), 10.0, atol=1e-4)


def test_motion_times_read_the_first_frame_past_each_limit():
    n = 60
    tilt = np.radians(np.linspace(0.0, 90.0, n))
    q_ref = quat_from_axis_angle(np.broadcast_to(np.array([0.0, 1.0, 0.0]), (n, 3)), tilt)
    ref, sim = _features(q_ref), _features(np.tile(np.array([1.0, 0.0, 0.0, 0.0]), (n, 1)))  # the robot stays up
    result = SimpleNamespace(features=sim, fell=True, fall_time_s=1.3, fall_causes=("rotation_error",))
    got = bench.motion_times(result, ref, 30.0, TrackingConfig())
    first = int(np.ceil(np.degrees(1.0) / (90.0 / (n - 1))))  # the first frame past 1 rad of pitch
    assert got["swing_s"] == pytest.approx(first / 30.0) and got["heading_free_s"] == pytest.approx(first / 30.0)
    assert got["height_s"] is None and got["alternative_s"] == got["swing_s"]
