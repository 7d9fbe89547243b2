"""bench/mocap_turns.py: heading statistics against library clips whose turn is known, and its per-motion rows."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench

from robotmdm.robot.clip import Clip
from robotmdm.robot.dataset import write_dataset
from robotmdm.robot.errors import InputError
from robotmdm.robot.library import LibraryConfig, generate_clip

ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("mocap_turns")
CFG = LibraryConfig(min_duration=4.0, max_duration=4.0)


def _clip(family: str, seed: int, cid: str) -> Clip:
    g = generate_clip(family, np.random.default_rng(seed), CFG, defective=False)
    return Clip(g.solved.features, [family], "train", {"clip_id": cid}, 30.0)


def test_tilt_stats_count_two_bends_and_their_rates():
    """A stand whose root pitches forward to 60 deg twice (linear ramps of 0.5 s at 30 fps): two bends, the peak,
    and 120 deg/s down and up."""
    stand = _clip("stand_idle", 1, "s")
    f = stand.features.copy()
    ramp = np.linspace(0.0, 60.0, 16)
    tilt = np.concatenate([np.zeros(10), ramp, ramp[::-1], np.zeros(10), ramp, ramp[::-1]])
    f, tilt = f[: len(tilt)], np.radians(tilt)
    f[:, 4:7] = 0.0
    f[:, 5] = tilt  # ROOT_ROT: a pitch about y
    stats = bench.tilt_stats([Clip(f, ["bends"], "train", {"clip_id": "b"}, 30.0)])["b"]
    assert stats["bends"] == 2 and stats["peak_deg"] == pytest.approx(60.0)
    assert stats["fastest_bend_deg_s"] == pytest.approx(120.0) and stats["fastest_rise_deg_s"] == pytest.approx(120.0)
    assert bench.tilt_stats([stand])["s"]["bends"] == 0


def test_heading_stats_know_a_turn_from_a_stand():
    stand, turn = _clip("stand_idle", 1, "s"), _clip("turn_in_place", 1, "t")
    s, t = bench.heading_stats([stand]), bench.heading_stats([turn])
    assert s["yaw_rate_radps"]["p95"] < 1e-6 and s["heading_range_deg_median"] < 1e-3
    assert t["yaw_rate_radps"]["p95"] > 0.2 and t["heading_range_deg_median"] > 20.0
    walk = bench.heading_stats([_clip("walk_forward", 1, "w")])
    assert walk["travel_off_heading_deg"]["p50"] < 5.0  # a straight walk goes where the pelvis faces
    # The library turns on planted feet (a few degrees where the soles within 1 cm include the swing's ends).
    assert t["stances"] >= 3 and t["pivot_per_stance_deg"]["p90"] < 10.0


def test_pivot_statistic_sees_a_pivoting_stance_foot():
    """A walk turned with --turn-pivot (robot/augment.py) pivots its planted feet by the share drawn."""
    from robotmdm.robot.augment import AugmentConfig, augment_features
    from robotmdm.robot.description import load_robot

    walk = generate_clip("walk_forward", np.random.default_rng(3), LibraryConfig(min_duration=6.0, max_duration=6.0))
    still = dict(speed=(1.0, 1.0), warp_amplitude=0.0, mirror_prob=0.0, project=False)
    cfg = AugmentConfig(**still, turn_deg=180.0, turn_pivot=1.0)
    out, p = augment_features(walk.solved.features, 30.0, np.random.default_rng(2), cfg, load_robot())
    base = bench.heading_stats([Clip(walk.solved.features, ["w"], "train", {}, 30.0)])
    turned = bench.heading_stats([Clip(out, ["w"], "train", {}, 30.0)])
    assert turned["pivot_per_stance_deg"]["p90"] > base["pivot_per_stance_deg"]["p90"] + 10.0, (p, turned)
    assert turned["heading_range_deg_median"] > 45.0


def test_rows_per_motion_and_bad_input(tmp_path):
    clips = [_clip("stand_idle", 1, "s"), _clip("turn_in_place", 1, "t")]
    write_dataset(tmp_path / "ds", clips, {})
    out = tmp_path / "o.json"
    argv = ["--sets", f"lib={tmp_path / 'ds'}", "--policies", "p=checkpoints/policy.pt", "--episodes", "4",
            "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 0
    row = json.loads(out.read_text())["sets"]["lib"]
    assert row["clips"] == 2 and set(row["policies"]["p"]["fall_time_s"]) == {"s", "t"}
    assert 0.0 <= row["policies"]["p"]["fall_rate_5s"]["mean"] <= 1.0
    assert set(row["policies"]["p"]["why"]) == {i for i, t in row["policies"]["p"]["fall_time_s"].items() if t}
    with pytest.raises(InputError, match="give --sets"):
        bench.main(["--out", str(out)])
    # A flagged clip is left out unless --with-flagged; the per-motion tracking runs --track-seconds long.
    flagged = Clip(clips[0].features, ["s"], "train", {"clip_id": "f", "defects": ["joint_limits"]}, 30.0)
    write_dataset(tmp_path / "ds2", [clips[1], flagged], {})
    two = ["--sets", f"lib={tmp_path / 'ds2'}", "--out", str(out)]
    assert bench.main(two) == 0 and json.loads(out.read_text())["sets"]["lib"]["clips"] == 1
    assert bench.main([*two, "--with-flagged"]) == 0 and json.loads(out.read_text())["sets"]["lib"]["clips"] == 2
    with pytest.raises(InputError, match="--track-seconds"):
        bench.main([*two, "--policies", "p=checkpoints/policy.pt", "--track-seconds", "-1"])


def test_sole_tilt_statistic_knows_a_flat_stance_from_a_tilted_one():
    """A library stand plants flat soles; the same stand with both ankles pitched by 0.2 rad (11.5 deg) stands on
    tilted ones (the lowest sole point within 1 cm of the ground: still planted)."""
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.motion import features_from_states, states_from_features

    stand = _clip("stand_idle", 1, "s")
    flat = bench.heading_stats([stand])
    robot = load_robot()
    st = states_from_features(stand.features, stand.fps)
    for name in ("left_ankle_pitch", "right_ankle_pitch"):
        st.joint_pos[:, list(robot.joint_names).index(name)] += 0.2
    tilted = bench.heading_stats([Clip(features_from_states(st), ["s"], "train", {}, stand.fps)])
    assert flat["planted_sole_tilted_frac"] < 0.05 and flat["planted_sole_tilt_deg"]["p95"] < 1.0
    assert tilted["planted_sole_tilted_frac"] > 0.95
    assert tilted["planted_sole_tilt_deg"]["p50"] == pytest.approx(np.degrees(0.2), abs=1.0)


def test_root_tilt_is_the_up_axis_angle_whatever_the_twist():
    """robot.motion.root_tilt_deg is the angle between the root's up axis and the world's (the rotated e_z of
    robot.rotations as the reference): a pitch of 76 deg with a twist about the pitched body's own axis reads 76,
    where the heading-free rotation's norm (its old definition) reads more; a pure yaw-free roll reads its angle."""
    from robotmdm.robot.motion import FEATURE_DIM, ROOT_ROT, root_tilt_deg
    from robotmdm.robot.rotations import quat_from_axis_angle, quat_mul, quat_rotate, quat_to_rotvec

    rng = np.random.default_rng(0)
    pitch = quat_from_axis_angle(np.array([0.0, 1.0, 0.0]), np.radians(76.0))
    twist = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(rng.uniform(-40.0, 40.0, 8)))
    q = quat_mul(np.broadcast_to(pitch, twist.shape), twist)  # the body twisted about its own up axis, then pitched
    f = np.zeros((len(q), FEATURE_DIM))
    f[:, ROOT_ROT] = quat_to_rotvec(q)
    up = quat_rotate(q, np.broadcast_to(np.array([0.0, 0.0, 1.0]), (len(q), 3)))
    want = np.degrees(np.arccos(np.clip(up[:, 2], -1.0, 1.0)))
    np.testing.assert_allclose(want, 76.0, atol=1e-6)
    np.testing.assert_allclose(root_tilt_deg(f), want, atol=1e-4)
    assert np.degrees(np.linalg.norm(f[:, ROOT_ROT], axis=1)).max() > 80.0  # what the norm read
    f[:, ROOT_ROT] = [np.radians(30.0), 0.0, 0.0]
    np.testing.assert_allclose(root_tilt_deg(f), 30.0, atol=1e-4)


def test_followed_tilt_compares_the_peaks_up_to_the_fall():
    """bench/mocap_turns.followed_tilt: a reference pitched to 60 deg tracked by a robot that pitches half as far has
    peaks 60 and 30 and a gap of 30 deg; a fall cuts both at the fall's frame."""
    from types import SimpleNamespace

    from robotmdm.robot.motion import FEATURE_DIM, ROOT_ROT

    tilt = np.radians(np.concatenate([np.linspace(0.0, 60.0, 31), np.linspace(60.0, 0.0, 31)]))
    ref, sim = np.zeros((len(tilt), FEATURE_DIM)), np.zeros((len(tilt), FEATURE_DIM))
    ref[:, ROOT_ROT.start + 1], sim[:, ROOT_ROT.start + 1] = tilt, tilt / 2.0
    got = bench.followed_tilt(SimpleNamespace(features=sim, fell=False, fall_time_s=None), ref, 30.0)
    assert got["ref_peak_deg"] == pytest.approx(60.0) and got["sim_peak_deg"] == pytest.approx(30.0)
    assert got["max_gap_deg"] == pytest.approx(30.0)
    cut = bench.followed_tilt(SimpleNamespace(features=sim, fell=True, fall_time_s=0.5), ref, 30.0)  # frame 15
    assert cut["ref_peak_deg"] == pytest.approx(28.0) and cut["sim_peak_deg"] == pytest.approx(14.0)
