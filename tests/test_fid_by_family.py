"""bench/fid_by_family.py: Table 2's FID split over the families, from evaluate table2 --save-embeddings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench

from robotmdm.robot.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def _bench():
    mod = load_bench("fid_by_family")
    return mod


def _data(seed=0, n_per=40, d=6):
    rng = np.random.default_rng(seed)
    fam = np.repeat(["a", "b", "c"], n_per)
    centres = {"a": 0.0, "b": 3.0, "c": -3.0}
    ref = np.stack([rng.normal(centres[f], 1.0, d) for f in fam])
    return ref, fam, rng


def test_the_family_that_differs_carries_the_fid():
    mod = _bench()
    ref, fam, rng = _data()
    gen = ref + rng.normal(0, 1e-3, ref.shape)  # every family as the data ...
    gen[fam == "b"] += 1.5  # ... but b, shifted
    split = mod.family_split(ref, fam, gen, mod.fid(gen, ref))
    assert split["b"]["share"] > 0.99 and split["b"]["fid_if_real"] < 1e-3
    assert abs(split["a"]["share"]) < 0.01 and abs(split["c"]["share"]) < 0.01
    assert split["b"]["mean_shift"] > 10 * max(split["a"]["mean_shift"], split["c"]["mean_shift"])
    assert split["b"]["clips"] == 40


def test_a_collapsed_family_has_a_small_spread_ratio():
    mod = _bench()
    ref, fam, _ = _data(1)
    gen = ref.copy()
    gen[fam == "c"] = ref[fam == "c"].mean(0)  # every c motion the same: the mode, no variety
    split = mod.family_split(ref, fam, gen, mod.fid(gen, ref))
    assert split["c"]["spread_ratio"] < 1e-6 and split["a"]["spread_ratio"] == pytest.approx(1.0)
    assert split["c"]["mean_shift"] < 1e-6 and split["c"]["share"] > 0.9


def test_round_trip_and_bad_file(tmp_path):
    ref, fam, rng = _data(2)
    path = tmp_path / "t2.embeddings.npz"
    np.savez(path, reference=ref, family=fam, **{"motions/MDM": ref + rng.normal(0, 0.3, ref.shape)})
    res = subprocess.run([sys.executable, str(REPO / "bench" / "fid_by_family.py"), "--embeddings", str(path)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "t2.embeddings.fid_by_family.json").is_file() and "| family |" in res.stdout
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    res = subprocess.run([sys.executable, str(REPO / "bench" / "fid_by_family.py"), "--embeddings", str(bad)],
                         capture_output=True, text=True, timeout=120, cwd=tmp_path)  # fmt: skip
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "not a Table 2 embeddings file" in lines[0]


@pytest.mark.skipif(not (REPO / "checkpoints" / "evaluator.pt").is_file(), reason="shipped evaluator needed")
def test_clean_training_row_is_zero_for_train_copies_and_skips_defective_families(tmp_path):
    """--dataset's floor row: train clips identical to the test clips sit at shift 0; a family whose training
    clips all carry a defect label has no floor."""
    from test_fid_floor import family_dataset

    from robotmdm.learn.evaluation.evaluator import load_evaluator
    from robotmdm.robot.dataset import load_dataset

    evaluator = REPO / "checkpoints" / "evaluator.pt"
    ds_path = family_dataset(tmp_path / "ds", defective_family="family_3")
    test = load_dataset(ds_path).split("test")
    model, _ = load_evaluator(evaluator, "cpu")
    ref = model.embed_motions([c.features[: model.config.max_frames] for c in test])
    fam = np.array([c.meta["family"] for c in test])
    floor = _bench().clean_training_shift(ref, fam, load_dataset(ds_path), str(evaluator))
    assert "family_3" not in floor and len(floor) == 7
    assert all(v["mean_shift"] < 1e-5 and v["clips"] == v["of"] == 1 for v in floor.values())


def test_clean_test_mask_follows_the_defect_labels_and_refuses_another_dataset(tmp_path):
    """fid_clean_subset's mask: the test clips without a defect label, in test-split order; a dataset whose test
    families differ from the embeddings' is refused."""
    from test_finetune import synthetic_clips

    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import load_dataset, write_dataset

    rows = []
    for k, c in enumerate(synthetic_clips(6)):
        meta = {"clip_id": f"t{k}", "family": f"family_{k % 3}", "defects": ["jitter"] if k in (1, 4) else []}
        rows.append(Clip(c.features, c.captions, "test", meta, 30.0))
    ds = write_dataset(tmp_path / "ds", rows, {"name": "mask"})
    fam = np.array([f"family_{k % 3}" for k in range(6)])
    mask = _bench().clean_test_mask(fam, load_dataset(ds))
    assert mask.tolist() == [True, False, True, True, False, True]
    with pytest.raises(InputError, match="does not match"):
        _bench().clean_test_mask(fam[::-1].copy(), load_dataset(ds))
