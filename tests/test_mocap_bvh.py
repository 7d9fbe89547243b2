"""BVH reader, FK, mappings, units and up axis, bad inputs, and mirroring."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robotmdm.robot.errors import InputError
from robotmdm.robot.mirror import mirror_features, mirror_table
from robotmdm.robot.mocap.bvh import bvh_forward_kinematics, bvh_keypoints, parse_bvh, write_bvh
from robotmdm.robot.mocap.keypoints import KP, MIXAMO_MAPPING, leg_length
from robotmdm.robot.mocap.synthetic import walking_skeleton


def shared_data() -> Path:
    env = os.environ.get("ROBOTMDM_SHARED_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


CMU = shared_data() / "cmu_bvh"


def write_walk(path: Path, order: str = "ZYX", units: float = 1.0, z_up: bool = False, names=None) -> Path:
    """The synthetic walker as BVH with rotation channels in ``order`` (same motion for any order)."""
    w = walking_skeleton(seconds=3.0, fps=60.0)
    n, nj = w["angles"].shape[:2]
    rot = Rotation.from_euler("XYZ", w["angles"].reshape(-1, 3), degrees=True)
    root = w["root"].copy()
    offsets = w["offsets"].copy()
    if z_up:  # y up -> z up: (x, y, z) -> (x, -z, y), applied to the root frame and offsets
        turn = Rotation.from_euler("x", 90, degrees=True)
        root = turn.apply(root)
        offsets = turn.apply(offsets)
        rot_m = rot.as_matrix().reshape(n, nj, 3, 3)
        rot_m[:, 0] = turn.as_matrix() @ rot_m[:, 0]
        # child offsets stay in the (turned) root's frame: undo the turn below the root
        offsets[1:] = w["offsets"][1:]
        rot = Rotation.from_matrix(rot_m.reshape(-1, 3, 3))
    eul = rot.as_euler(order, degrees=True).reshape(n, nj, 3)
    chan = [f"{a}rotation" for a in order]
    channels = [["Xposition", "Yposition", "Zposition"] + chan] + [chan] * (nj - 1)
    frames = np.concatenate([root / units, eul.reshape(n, -1)], axis=1)
    return write_bvh(path, names or w["names"], w["parents"], offsets / units, channels, frames, 1 / 60)


def test_channel_orders_give_the_same_positions(tmp_path):
    a = bvh_forward_kinematics(parse_bvh(write_walk(tmp_path / "zyx.bvh", "ZYX")))
    b = bvh_forward_kinematics(parse_bvh(write_walk(tmp_path / "xzy.bvh", "XZY")))
    assert a.shape == (180, 21, 3)
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_fk_matches_hand_computation(tmp_path):
    names, parents = ["root", "a", "b"], [-1, 0, 1]
    offsets = np.array([[0, 0, 0], [0, 1, 0], [0, 0, 2]], dtype=float)
    channels = [["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"], ["Zrotation"], []]
    channels[2] = ["Xrotation", "Yrotation", "Zrotation"]
    frames = np.array([[1, 2, 3, 90, 0, 0, 0, 0, 0, 0]], dtype=float)
    p = bvh_forward_kinematics(parse_bvh(write_bvh(tmp_path / "h.bvh", names, parents, offsets, channels, frames, 0.1)))
    # Root yaw of 90 deg about y maps local z=2 to world x=2.
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 3, 3], [3, 3, 3]], atol=1e-9)


def test_units_and_up_axis_are_normalised(tmp_path):
    ref, _ = bvh_keypoints(parse_bvh(write_walk(tmp_path / "m.bvh")), units="auto")
    cm, info = bvh_keypoints(parse_bvh(write_walk(tmp_path / "cm.bvh", units=0.01, z_up=True)))
    assert info["metres_per_unit"] == pytest.approx(0.01)
    assert ref.shape[0] == 90  # 180 frames at 60 fps (2.98 s) -> 30 fps
    # Same shape of the skeleton (z up, metres); the facing may differ, heights must agree.
    np.testing.assert_allclose(cm[..., 2], ref[..., 2], atol=1e-3)
    assert leg_length(cm) == pytest.approx(0.82, abs=0.01)
    assert (ref[:, KP["head"], 2] > ref[:, KP["pelvis"], 2]).all()


def test_truncated_bvh(tmp_path):
    good = write_walk(tmp_path / "w.bvh").read_text().splitlines()
    bad = tmp_path / "trunc.bvh"
    bad.write_text("\n".join(good[:-50]) + "\n")
    with pytest.raises(InputError, match=r"trunc\.bvh: truncated: declares 180 frames, has 130"):
        parse_bvh(bad)
    half = tmp_path / "half.bvh"
    half.write_text("\n".join(good[: len(good) // 20]))
    with pytest.raises(InputError, match="half.bvh"):
        parse_bvh(half)
    cut_row = tmp_path / "row.bvh"
    cut_row.write_text("\n".join(good[:-1] + [good[-1][:20]]))
    with pytest.raises(InputError, match="row.bvh: truncated or malformed frames"):
        parse_bvh(cut_row)


def test_unknown_joint_names_need_a_mapping(tmp_path):
    names = [f"bone{i}" for i in range(21)]
    path = write_walk(tmp_path / "odd.bvh", names=names)
    with pytest.raises(InputError, match=r"odd\.bvh: unknown joint names .*--mapping"):
        bvh_keypoints(parse_bvh(path))
    from robotmdm.robot.mocap.keypoints import load_mapping
    from robotmdm.robot.mocap.synthetic import WALK_NAMES

    m = tmp_path / "map.json"
    m.write_text(json.dumps({"mapping": {k: names[WALK_NAMES.index(v)] for k, v in MIXAMO_MAPPING.items()}}))
    mapping, _ = load_mapping(m)
    kp, info = bvh_keypoints(parse_bvh(path), mapping)
    assert info["mapping"] == "user" and np.isfinite(kp).all()
    m.write_text(json.dumps({"pelvis": "bone0"}))
    with pytest.raises(InputError, match="map.json: mapping lacks keypoints"):
        load_mapping(m)


def test_nan_positions(tmp_path):
    path = write_walk(tmp_path / "nan.bvh")
    lines = path.read_text().splitlines()
    lines[-10] = " ".join(["nan"] + lines[-10].split()[1:])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"nan\.bvh: NaN or Inf positions in 1 of 180 frames"):
        bvh_keypoints(parse_bvh(path))


@pytest.mark.skipif(not CMU.is_dir(), reason="shared CMU BVH clips absent")
def test_real_cmu_clip():
    m = parse_bvh(CMU / "131_01.bvh")
    assert len(m.skeleton.names) == 31 and m.fps == pytest.approx(120, rel=1e-3)
    kp, info = bvh_keypoints(m)
    assert info["mapping"] == "cmu" and info["metres_per_unit"] == pytest.approx(0.056)
    assert 0.7 < leg_length(kp) < 0.9
    assert kp.shape[0] == pytest.approx(994 / 4, abs=2)
    # walking forward: the pelvis travels more than a metre, the feet reach the floor
    assert np.linalg.norm(kp[-1, 0, :2] - kp[0, 0, :2]) > 1.0
    speed = np.linalg.norm(np.diff(kp[:, KP["left_ankle"]], axis=0), axis=-1) * 30
    assert speed.max() < 6.0  # no Euler-order glitches


def test_mirror_twice_is_identity_and_signs(robot):
    rng = np.random.default_rng(0)
    f = rng.normal(size=(20, 47)).astype(np.float32)
    np.testing.assert_array_equal(mirror_features(mirror_features(f)), f)
    partner, sign = mirror_table(robot)
    names = robot.joint_names
    j = names.index("left_hip_roll")
    assert names[partner[j]] == "right_hip_roll" and sign[j] == -1
    j = names.index("left_knee")
    assert names[partner[j]] == "right_knee" and sign[j] == 1
    assert sign[names.index("head_yaw")] == -1 and partner[names.index("neck_pitch")] == names.index("neck_pitch")
    g = mirror_features(f)
    assert g[0, 2] == -f[0, 2] and g[0, 3] == -f[0, 3] and g[0, 1] == f[0, 1]
    with pytest.raises(InputError):
        mirror_features(f[:, :40])
