"""Dataset format: write/load round trip, corrupt files, and the CLI end to end."""

import json

import numpy as np
import pytest

import cli
from robotmdm.robot.clip import Clip
from robotmdm.robot.dataset import load_dataset, write_dataset
from robotmdm.robot.errors import InputError


def _clips(n=5, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        f = rng.normal(size=(20 + i, 47)).astype(np.float32)
        meta = {"family": "test", "params": {"i": i}, "defects": ["jitter"] if i % 2 else [], "clip_id": f"c{i}"}
        out.append(Clip(f, [f"caption {i}", f"other {i}", "shared"], ["train", "val", "test"][i % 3], meta))
    return out


def test_round_trip(tmp_path):
    clips = _clips()
    write_dataset(tmp_path / "ds", clips, {"seed": 1})
    ds = load_dataset(tmp_path / "ds")
    assert len(ds.clips) == 5 and ds.info == {"seed": 1} and len(ds.data_hash) == 64
    for a, b in zip(clips, ds.clips):
        assert np.array_equal(a.features, b.features) and a.captions == b.captions
        assert a.split == b.split and a.meta == b.meta and b.fps == 30.0
    assert [c.meta["clip_id"] for c in ds.split("val")] == ["c1", "c4"]
    assert len(ds.captions()) == 15
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["n_clips"] == 5 and manifest["format_version"] == 1
    with pytest.raises(InputError):
        ds.split("nope")


def _expect(path, fragment):
    with pytest.raises(InputError) as err:
        load_dataset(path)
    assert fragment in str(err.value), str(err.value)


def test_corrupt_files(tmp_path):
    d = tmp_path / "ds"
    _expect(tmp_path / "missing", "not found")
    write_dataset(d, _clips(), {})
    (d / "manifest.json").write_text("{not json")
    _expect(d, "manifest.json")
    write_dataset(d, _clips(), {})
    (d / "motions.npz").write_bytes(b"garbage")
    _expect(d, "motions.npz")
    write_dataset(d, _clips(), {})
    np.savez(d / "motions.npz", features=np.zeros((10, 12), np.float32), offsets=np.arange(6), fps=np.ones(5))
    _expect(d, "features must be")
    np.savez(
        d / "motions.npz",
        features=np.zeros((10, 47), np.float32),
        offsets=np.array([0, 5, 3, 8, 9, 10]),
        fps=np.ones(5),
    )
    _expect(d, "offsets inconsistent")
    write_dataset(d, _clips(), {})
    rows = json.loads((d / "clips.json").read_text())
    rows[0]["captions"] = ["tampered"]
    (d / "clips.json").write_text(json.dumps(rows))
    _expect(d, "data_hash")
    write_dataset(d, _clips(), {})
    (d / "manifest.json").unlink()
    _expect(d, "incomplete")
    with pytest.raises(InputError):
        write_dataset(d, [Clip(np.zeros((3, 5), np.float32), ["x"], "train")], {})


def test_cli_build_and_stats(tmp_path, capsys):
    out = tmp_path / "lib"
    assert cli.main(["dataset", "build", "--out", str(out), "--clips", "40", "--seed", "2", "--quiet"]) == 0
    line = capsys.readouterr().out.strip()
    assert "40 clips" in line and "built" in line
    ds = load_dataset(out)
    assert len(ds.clips) == 40 and ds.info["seed"] == 2
    assert all(len(c.captions) >= 3 and 2.0 <= c.duration_s <= 10.0 for c in ds.clips)
    # Cached: same config and seed -> skipped; another seed -> rebuilt.
    assert cli.main(["dataset", "build", "--out", str(out), "--clips", "40", "--seed", "2", "--quiet"]) == 0
    assert "cached" in capsys.readouterr().out
    assert cli.main(["dataset", "stats", str(out)]) == 0
    text = capsys.readouterr().out
    for word in ("clips 40", "hours", "unique", "family counts", "defect counts", "self-collision", "clean"):
        assert word in text


def test_cli_bad_input(tmp_path, capsys):
    assert cli.main(["dataset", "stats", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not found" in err
    (tmp_path / "bad").mkdir()
    assert cli.main(["dataset", "stats", str(tmp_path / "bad")]) == 2
    assert cli.main(["dataset", "build", "--out", str(tmp_path / "x"), "--clips", "0"]) == 2
