"""bench/fid_floor.py: the FID of real clips standing in for generated ones, against the test split."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import load_bench
from test_finetune import synthetic_clips

from robotmdm.robot.errors import InputError

REPO = Path(__file__).resolve().parents[1]
EVALUATOR = REPO / "checkpoints" / "evaluator.pt"


def _bench():
    mod = load_bench("fid_floor")
    return mod


def family_dataset(path, defective_family: str | None = None):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    rows = []
    for k, c in enumerate(synthetic_clips(8)):  # one family per clip, its train copy identical to its test clip
        fam = f"family_{k}"
        rows.append(Clip(c.features, c.captions, "test", {"clip_id": f"t{k}", "family": fam}, 30.0))
        meta = {"clip_id": f"r{k}", "family": fam, "defects": ["jitter"] if fam == defective_family else []}
        rows.append(Clip(c.features, c.captions, "train", meta, 30.0))
    return write_dataset(path, rows, {"name": "fid_floor"})


@pytest.mark.skipif(not EVALUATOR.is_file(), reason="shipped checkpoints/evaluator.pt is needed")
def test_identical_stand_ins_score_zero_and_a_family_without_clean_clips_is_refused(tmp_path, capsys):
    out = tmp_path / "floor.json"
    argv = ["--dataset", str(family_dataset(tmp_path / "ds")), "--evaluator", str(EVALUATOR), "--draws", "2"]
    assert _bench().main(argv + ["--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    # Every stand-in is its test clip itself: FID 0 up to the matrix square root's round-off, for both rows.
    assert doc["rows"]["any"]["fid_mean"] == pytest.approx(0, abs=1e-3)
    assert doc["rows"]["clean"]["fid_mean"] == pytest.approx(0, abs=1e-3)
    assert doc["test_clips"] == 8 and doc["train_defective_fraction"] == 0
    bad = family_dataset(tmp_path / "bad", defective_family="family_3")
    with pytest.raises(InputError, match="family 'family_3': no training clip"):
        _bench().main(["--dataset", str(bad), "--evaluator", str(EVALUATOR), "--draws", "2", "--out", str(out)])
