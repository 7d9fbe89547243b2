"""The two import pipelines end to end (library and CLI), with bad inputs skipped by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench
from test_mocap_bvh import CMU, write_walk

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.mirror import mirror_features
from robotmdm.robot.mocap.importer import ImportConfig, import_humanml3d
from robotmdm.robot.mocap.keypoints import SMPL22_INDEX
from robotmdm.robot.mocap.synthetic import robot_source

ROOT = Path(__file__).resolve().parents[1]


def _smpl(kp_zup: np.ndarray) -> np.ndarray:
    """Canonical (z up) keypoints -> HumanML3D-like (T, 22, 3), y up."""
    out = np.zeros((kp_zup.shape[0], 22, 3))
    out[:] = kp_zup[:, :1, [1, 2, 0]]
    for k, idx in enumerate(SMPL22_INDEX.values()):
        out[:, idx] = kp_zup[:, k][:, [1, 2, 0]]
    return out


def _humanml3d(root):
    (root / "new_joints").mkdir(parents=True)
    (root / "texts").mkdir()
    # 20 fps, human size: 4.5 s, 4 s and 1.5 s (too short) clips
    for cid, n, seed in (("000001", 90, 0), ("000002", 80, 1), ("000003", 30, 2)):
        kp = robot_source(n, seed=seed, fps=20.0)["keypoints"] * 2.0
        np.save(root / "new_joints" / f"{cid}.npy", _smpl(kp).astype(np.float32))
    np.save(root / "new_joints" / "M000001.npy", np.zeros((90, 22, 3), np.float32))
    bad = _smpl(robot_source(60, seed=3, fps=20.0)["keypoints"] * 2.0)
    bad[5, 7] = np.nan  # left ankle
    np.save(root / "new_joints" / "000004.npy", bad)
    np.save(root / "new_joints" / "000009.npy", bad)  # not in any split
    (root / "texts" / "000001.txt").write_text(
        "a person waves the left hand#a/DET#0.0#0.0\nsomeone sways#x#0.0#0.0\na person squats#x#0.5#3.0\n"
    )
    (root / "texts" / "M000001.txt").write_text("a person waves the right hand#a/DET#0.0#0.0\n")
    (root / "texts" / "000002.txt").write_text("a person turns left#x#0#0\n")
    (root / "texts" / "000003.txt").write_text("short#x#0#0\n")
    (root / "texts" / "000004.txt").write_text("broken#x#0#0\n")
    (root / "train.txt").write_text("000001\nM000001\n000003\n000004\n")
    (root / "val.txt").write_text("000002\n")
    (root / "test.txt").write_text("000005\n")


def test_humanml3d_import(tmp_path):
    _humanml3d(tmp_path / "hml")
    s = import_humanml3d(tmp_path / "hml", tmp_path / "out", ImportConfig(progress=False))
    ds = load_dataset(tmp_path / "out")
    ids = {c.meta["clip_id"]: c for c in ds.clips}
    # 000001 full + sub-clip [0.5 s, 3 s) and its mirror M000001 (own captions); 000002 + M000002
    assert set(ids) == {"000001", "000001_15_90", "M000001", "000002", "M000002"}, set(ids)
    assert ids["000001"].captions == ["a person waves the left hand", "someone sways"]
    assert ids["M000001"].captions == ["a person waves the right hand"]
    assert ids["M000002"].captions == ["a person turns right"]
    assert ids["000001_15_90"].n_frames == 75 and ids["000001"].n_frames == 134  # 89 / 20 s at 30 fps
    np.testing.assert_allclose(ids["M000001"].features, mirror_features(ids["000001"].features), atol=1e-6)
    assert ids["000002"].split == "val" and ids["000001"].split == "train"
    assert s.dropped_short >= 1 and s.keypoint_error_cm < 2.0
    text = "\n".join(s.skipped)
    assert "000004.npy: NaN or Inf positions" in text
    assert "000009.npy: not listed" in text and "lists 000005" in text
    assert "clips kept" in s.text() and "foot skate" in s.text()


def test_bvh_import_cli_with_bad_files(tmp_path, capsys):
    src = tmp_path / "bvh"
    src.mkdir()
    write_walk(src / "walk_zyx.bvh", "ZYX")
    write_walk(src / "walk_yxz.bvh", "YXZ", units=0.01)
    good = (src / "walk_zyx.bvh").read_text().splitlines()
    (src / "trunc.bvh").write_text("\n".join(good[:-40]))
    write_walk(src / "odd.bvh", names=[f"b{i}" for i in range(21)])
    write_walk(src / "nocap.bvh")
    caps = tmp_path / "caps.tsv"
    caps.write_text(
        "file\tcaption\tsplit\nwalk_zyx.bvh\ta person walks forward|someone walks\ttrain\n"
        "walk_yxz\ta person walks on the left\ttest\ntrunc\tbroken\t\nodd\todd\t\nghost.bvh\tnot there\t\n"
    )
    rc = cli.main(["dataset", "import-bvh", str(src), "--captions", str(caps), "--out", str(tmp_path / "o"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "clips in             5" in out and "clips kept           4" in out
    assert "skipped files        4" in out
    for name in ("trunc.bvh: truncated", "odd.bvh: unknown joint names", "nocap.bvh: no caption", "'ghost'"):
        assert name in out, name
    ds = load_dataset(tmp_path / "o")
    c = {x.meta["clip_id"]: x for x in ds.clips}
    assert c["walk_zyx"].captions == ["a person walks forward", "someone walks"]
    assert c["Mwalk_yxz"].captions == ["a person walks on the right"] and c["Mwalk_yxz"].split == "test"
    np.testing.assert_allclose(c["walk_zyx"].features, c["walk_yxz"].features, atol=2e-3)


def test_empty_and_missing_inputs(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    caps = tmp_path / "c.csv"
    caps.write_text("a.bvh,walk\n")
    assert cli.main(["dataset", "import-bvh", str(tmp_path / "empty"), "--captions", str(caps), "--out", "x"]) == 2
    assert "empty: empty folder, no .bvh files" in capsys.readouterr().err
    assert cli.main(["dataset", "import-humanml3d", str(tmp_path / "nope"), "--out", "x"]) == 2
    assert "nope: HumanML3D folder not found" in capsys.readouterr().err
    (tmp_path / "hml" / "new_joints").mkdir(parents=True)
    assert cli.main(["dataset", "import-humanml3d", str(tmp_path / "hml"), "--out", "x"]) == 2
    assert "empty folder" in capsys.readouterr().err


@pytest.mark.skipif(not CMU.is_dir(), reason="shared CMU BVH clips absent")
def test_real_cmu_import(tmp_path, capsys):
    caps = tmp_path / "caps.csv"
    caps.write_text("131_01,a person starts walking and stops\n131_02,a person walks\n131_03,a person hops\n")
    out = tmp_path / "cmu"
    assert cli.main(["dataset", "import-bvh", str(CMU), "--captions", str(caps), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    ds = load_dataset(out)
    assert len(ds.clips) == 6 and ds.hours > 0.01
    s = ds.info["summary"]
    assert s["keypoint_error_cm"] < 3.0 and s["skate_robot_cm_s"] <= s["skate_source_cm_s"]
    assert "clips kept           6" in text


@pytest.mark.skipif(not CMU.is_dir(), reason="shared CMU BVH clips absent")
def test_flat_feet_keeps_planted_soles_flat(tmp_path, capsys):
    """``--flat-feet 0.3`` (the IK's flat-sole weight on contact frames, default 0.01) puts more of the planted soles
    of a real walk flat on the ground, at a small cost in keypoint error, and the manifest records the weight.
    Measured on the shared clips (docs/TRACKING.md, session 31): planted soles tilted over 3 deg in 95 % of planted
    frames by default, 76 % with --flat-feet 0.3 --rebalance; the library's 11 %."""

    bench = load_bench("mocap_turns")
    src = tmp_path / "bvh"
    src.mkdir()
    (src / "131_01.bvh").write_bytes((CMU / "131_01.bvh").read_bytes())
    caps = tmp_path / "caps.csv"
    caps.write_text("131_01,a person starts walking and stops\n")
    stats, err = {}, {}
    for w in ("0.01", "0.3"):
        out = tmp_path / f"flat{w}"
        argv = ["dataset", "import-bvh", str(src), "--captions", str(caps), "--out", str(out), "--quiet"]
        assert cli.main([*argv, "--flat-feet", w, "--no-mirror"]) == 0
        capsys.readouterr()
        ds = load_dataset(out)
        assert ds.info["retarget"]["w_foot_flat"] == float(w)
        stats[w] = bench.heading_stats(ds.split("train"))["planted_sole_tilted_frac"]
        err[w] = ds.info["summary"]["keypoint_error_cm"]
    assert stats["0.3"] < stats["0.01"] - 0.1, stats
    assert err["0.01"] < err["0.3"] < err["0.01"] + 0.5, err
