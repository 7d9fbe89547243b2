"""import-bvh refuses or flags what is wrong: up axis, absurd values, same stems, BOM; the summary
counts originals and mirrors; --help names the mapping's keypoints."""

from __future__ import annotations

import numpy as np
import pytest
from test_mocap_bvh import write_walk

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.mocap.bvh import bvh_keypoints, parse_bvh
from robotmdm.robot.mocap.keypoints import KEYPOINTS
from robotmdm.robot.mocap.synthetic import walking_skeleton


def _import(src, caps, out, *extra):
    return cli.main(["dataset", "import-bvh", str(src), "--captions", str(caps), "--out", str(out), "--quiet", *extra])


def test_utf8_bom_is_read(tmp_path):
    p = write_walk(tmp_path / "w.bvh")
    plain = parse_bvh(p)
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    with_bom = parse_bvh(p)
    np.testing.assert_array_equal(plain.frames, with_bom.frames)
    assert with_bom.skeleton.names == plain.skeleton.names


def test_absurd_root_position_is_refused(tmp_path):
    p = write_walk(tmp_path / "w.bvh")
    lines = p.read_text().splitlines()
    first = lines.index("MOTION") + 3  # Frames:, Frame Time:, then the first frame
    row = lines[first + 10].split()
    row[0] = "1e30"
    lines[first + 10] = " ".join(row)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(Exception, match="absurd positions .* at frame 11"):
        bvh_keypoints(parse_bvh(p))


def test_teleporting_frame_is_refused(tmp_path):
    p = write_walk(tmp_path / "w.bvh")
    lines = p.read_text().splitlines()
    first = lines.index("MOTION") + 3
    row = lines[first + 20].split()
    row[0] = str(float(row[0]) + 50.0)  # 50 m in one 1/60 s frame
    lines[first + 20] = " ".join(row)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(Exception, match="pelvis jumps"):
        bvh_keypoints(parse_bvh(p))


def test_wrong_up_axis_is_refused_and_auto_is_upright(tmp_path):
    p = write_walk(tmp_path / "w.bvh")  # y up
    kp, info = bvh_keypoints(parse_bvh(p), up="auto")
    assert info["warnings"] == []
    assert np.median(kp[:, KEYPOINTS.index("head"), 2] - kp[:, 0, 2]) > 0.3
    with pytest.raises(Exception, match="implausible up axis"):
        bvh_keypoints(parse_bvh(p), up="x")  # the walker would lie on its side


def test_same_stem_in_two_folders(tmp_path, capsys):
    src = tmp_path / "bvh"
    (src / "a").mkdir(parents=True)
    (src / "b").mkdir()
    write_walk(src / "a" / "walk.bvh")
    write_walk(src / "b" / "walk.bvh", "YXZ")
    write_walk(src / "b" / "only.bvh")
    caps = tmp_path / "caps.tsv"
    # a bare 'walk' is ambiguous; path keys name each file; 'only' is unique and may be bare
    caps.write_text("a/walk.bvh\ta person walks in folder a\nb/walk\ta person walks in folder b\nonly\tsolo\n")
    assert _import(src, caps, tmp_path / "o", "--no-mirror") == 0, capsys.readouterr()
    ds = load_dataset(tmp_path / "o")
    by_id = {c.meta["clip_id"]: c for c in ds.clips}
    assert set(by_id) == {"a__walk", "b__walk", "only"}
    assert by_id["a__walk"].captions == ["a person walks in folder a"]
    assert by_id["b__walk"].captions == ["a person walks in folder b"]
    caps.write_text("walk\tambiguous\nonly\tsolo\n")
    assert _import(src, caps, tmp_path / "o2", "--no-mirror") == 0
    out = capsys.readouterr().out
    assert out.count("ambiguous caption 'walk'") == 2 and "skipped files        2" in out
    assert [c.meta["clip_id"] for c in load_dataset(tmp_path / "o2").clips] == ["only"]


def test_summary_counts_originals_and_mirrors_and_help_names_keypoints(tmp_path, capsys):
    src = tmp_path / "bvh"
    src.mkdir()
    write_walk(src / "w1.bvh")
    write_walk(src / "w2.bvh", "XYZ")
    caps = tmp_path / "c.csv"
    caps.write_text("w1,a person walks\nw2,a person walks left\n")
    assert _import(src, caps, tmp_path / "o") == 0
    out = capsys.readouterr().out
    assert "clips kept           4 (2 originals, 2 mirrors;" in out
    assert "projection onto the robot's limits" in out
    ds = load_dataset(tmp_path / "o")
    s = ds.info["summary"]
    assert (s["originals_kept"], s["mirrors_kept"]) == (2, 2)
    with pytest.raises(SystemExit):
        cli.main(["dataset", "import-bvh", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert all(k in help_text for k in KEYPOINTS) and "--no-project" in help_text


def test_walker_fixture_is_human_sized():
    w = walking_skeleton()
    assert 0.8 < w["root"][0, 1] < 1.0  # y up, pelvis about 0.9 m: the checks above rely on it
