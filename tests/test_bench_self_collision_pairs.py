"""bench/self_collision_pairs.py: pair counts per pose, and the timing rows of the pair test's two forms."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench
from test_finetune import synthetic_clips

from robotmdm.robot.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def _bench():
    mod = load_bench("self_collision_pairs")
    return mod


def _dataset(path):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    rows = [Clip(c.features, c.captions, "train", {"clip_id": f"c{k}"}, 30.0) for k, c in enumerate(synthetic_clips())]
    return write_dataset(path, rows, {"name": "pairs"})


def test_timing_rows_agree_with_the_sphere_test_and_between_the_two_forms(tmp_path, capsys):
    from robotmdm.kernels.fk import forward_kinematics_batch, kinematics_model
    from robotmdm.kernels.self_collision import bounding_sphere_gaps
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.motion import states_from_features

    ds = _dataset(tmp_path / "ds")
    out = tmp_path / "pairs.json"
    argv = ["--dataset", str(ds), "--clips", "4", "--every", "3", "--margin", "0.02", "--time-poses", "40", "7"]
    assert _bench().main(argv + ["--repeats", "1", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())

    # The candidate count of each timing row: the poses (tiled to N) whose bounding-sphere gap is at most the margin.
    model = kinematics_model(None, "cpu")
    states = [states_from_features(c.features, float(c.fps)) for c in load_dataset(ds).split("train")]
    cat = lambda name: np.concatenate([getattr(s, name)[::3] for s in states])  # noqa: E731
    bp, bq = forward_kinematics_batch(model, cat("root_pos"), cat("root_quat"), cat("joint_pos"))
    passed = (bounding_sphere_gaps(model, bp, bq)[0] <= 0.02).sum(axis=1)
    assert doc["poses"] == len(passed) and doc["passed_per_pose"]["mean"] == pytest.approx(passed.mean())
    rows = doc["timing"]["rows"]
    assert [r["poses"] for r in rows] == [40, 7]
    for r in rows:
        assert r["candidates"] == passed[np.arange(r["poses"]) % len(passed)].sum()
        assert r["outputs_equal"] is True
        assert set(r["ms_per_call"]) == {"one pass", "two passes", "exact, every pair"}
        assert all(t > 0 for t in r["ms_per_call"].values())
    assert "two passes" in capsys.readouterr().out


def test_bad_timing_arguments_are_refused(tmp_path):
    ds = _dataset(tmp_path / "ds")
    with pytest.raises(InputError, match="--time-poses"):
        _bench().main(["--dataset", str(ds), "--time-poses", "0", "--out", str(tmp_path / "x.json")])
