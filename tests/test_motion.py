"""Motion representation: state <-> feature round trips, heading invariance, file format."""

import numpy as np
import pytest

from robotmdm.robot import motion as M
from robotmdm.robot.errors import InputError
from robotmdm.robot.rotations import quat_from_rotvec, quat_from_yaw, quat_mul, rotate_z, yaw_from_quat


def random_smooth_states(seed: int, n: int = 120, fps: float = 30.0) -> M.MotionStates:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    freqs = rng.uniform(0.2, 2.0, size=(3, 26))
    phases = rng.uniform(0, 2 * np.pi, size=(3, 26))
    wave = lambda k, a: a * np.sin(t[:, None] * freqs[k] + phases[k])
    root_pos = np.cumsum(wave(0, 0.02)[:, :3], axis=0) + [0.0, 0.0, 0.5]
    root_rot = wave(1, 0.3)[:, :3] + np.array([0.0, 0.0, 1.0]) * t[:, None] * rng.uniform(-1, 1)
    joint_pos = wave(2, 0.5)[:, :20]
    return M.MotionStates(
        root_pos=root_pos,
        root_quat=quat_from_rotvec(root_rot),
        joint_pos=joint_pos,
        joint_vel=M.joint_velocities(joint_pos, fps),
        fps=fps,
    )


@pytest.mark.parametrize("seed", range(5))
def test_state_feature_state_round_trip(seed):
    s = random_smooth_states(seed)
    f = M.features_from_states(s)
    assert f.shape == (s.n_frames, M.FEATURE_DIM) and f.dtype == np.float32
    r = M.states_from_features(f, s.fps, start_xy=s.root_pos[0, :2], start_yaw=yaw_from_quat(s.root_quat[0]))
    assert np.abs(r.root_pos - s.root_pos).max() < 1e-5
    # q and -q are the same rotation.
    assert np.abs(np.abs(np.sum(r.root_quat * s.root_quat, axis=-1)) - 1.0).max() < 1e-5
    assert np.abs(r.joint_pos - s.joint_pos).max() < 1e-5
    assert np.abs(r.joint_vel - s.joint_vel).max() < 1e-5


@pytest.mark.parametrize("seed", range(3))
def test_heading_invariance(seed):
    s = random_smooth_states(seed)
    rng = np.random.default_rng(100 + seed)
    yaw, shift = rng.uniform(-np.pi, np.pi), np.array([*rng.uniform(-5, 5, 2), 0.0])
    moved = M.MotionStates(
        root_pos=rotate_z(s.root_pos, yaw) + shift,
        root_quat=quat_mul(quat_from_yaw(np.full(s.n_frames, yaw)), s.root_quat),
        joint_pos=s.joint_pos,
        joint_vel=s.joint_vel,
        fps=s.fps,
    )
    np.testing.assert_allclose(M.features_from_states(moved), M.features_from_states(s), atol=2e-5)


def test_walking_forward_has_positive_forward_velocity():
    n, fps = 60, 30.0
    yaw = 0.7
    t = np.arange(n) / fps
    pos = np.stack([np.cos(yaw) * 0.5 * t, np.sin(yaw) * 0.5 * t, np.full(n, 0.5)], axis=1)
    s = M.MotionStates(pos, quat_from_yaw(np.full(n, yaw)), np.zeros((n, 20)), np.zeros((n, 20)), fps)
    f = M.features_from_states(s)
    np.testing.assert_allclose(f[:, M.ROOT_VEL_XY], np.tile([0.5, 0.0], (n, 1)), atol=1e-5)
    np.testing.assert_allclose(f[:, M.ROOT_ROT], 0.0, atol=1e-6)


def test_pad_motions_mask():
    a, b = np.ones((5, 47), np.float32), np.ones((3, 47), np.float32)
    x, mask = M.pad_motions([a, b])
    assert x.shape == (2, 5, 47)
    assert mask.tolist() == [[True] * 5, [True] * 3 + [False] * 2]
    assert np.all(x[1, 3:] == 0)


def test_motion_file_round_trip(tmp_path):
    s = random_smooth_states(0)
    m = M.Motion.from_states(s, texts=["a person waves"], meta={"family": "wave", "amp": 0.3})
    path = m.save(tmp_path / "clip.npz")
    back = M.Motion.load(path)
    np.testing.assert_array_equal(back.features, m.features)
    assert back.fps == 30.0 and back.texts == ["a person waves"] and back.meta["family"] == "wave"


def test_motion_file_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="not found"):
        M.Motion.load(tmp_path / "missing.npz")
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"PK\x03\x04 this is not a zip")
    with pytest.raises(InputError, match="corrupt.npz"):
        M.Motion.load(corrupt)
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, format_version=1, features=np.zeros((4, 40)), fps=30.0, joint_names=np.array(["a"]))
    with pytest.raises(InputError, match=r"expected shape \(n, 47\)"):
        M.Motion.load(wrong)
    with pytest.raises(InputError, match="NaN"):
        M.Motion(features=np.full((3, 47), np.nan, np.float32)).save(tmp_path / "nan.npz")
    assert not (tmp_path / "nan.npz").exists()
