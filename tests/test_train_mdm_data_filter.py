"""``train-mdm --data-filter``: MDM trained (or continued) on the clips without a defect label (issue 16)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from test_mdm import TINY, fake_cache, synthetic_clips, tiny_config

import cli
from robotmdm.learn.diffusion.finetune import filter_training_clips
from robotmdm.learn.diffusion.mdm import Normalizer
from robotmdm.learn.diffusion.train_mdm import TRAIN_DATA_FILTERS, clean_clips, load_mdm, train_mdm
from robotmdm.robot.errors import InputError


def labelled_clips():
    """synthetic_clips with the second and fourth clip labelled defective (as the procedural library labels them)."""
    clips = synthetic_clips()
    for i in (1, 3):
        clips[i] = dataclasses.replace(clips[i], defects=("too_fast",))
    return clips


def test_clean_filter_trains_on_the_clean_clips_only(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    clips = labelled_clips()
    cfg = tiny_config(tmp_path, max_steps=3, data_filter="clean", text_cache=str(tmp_path / "texts.npz"))
    train_mdm(cfg, clips=clips)
    model, _, card = load_mdm(cfg.out)
    assert card["data_filter"] == {"mode": "clean", "of": 4, "kept": 2} and card["train_clips"] == 2
    # The normaliser (fitted on what the model trains on) is that of the two clean clips, not of all four.
    want = Normalizer(TINY.feature_dim).fit([clips[0].features, clips[2].features])
    torch.testing.assert_close(model.normalizer.mean, want.mean)
    assert not torch.allclose(model.normalizer.mean, Normalizer(TINY.feature_dim).fit([c.features for c in clips]).mean)
    # Another filter is other data: no resume across filters.
    with pytest.raises(InputError, match="other data"):
        train_mdm(dataclasses.replace(cfg, data_filter="all", max_steps=4), clips=clips)


def test_clean_filter_on_unlabelled_and_all_defective_data(tmp_path, capsys):
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path / "u", max_steps=2, data_filter="clean", text_cache=str(tmp_path / "texts.npz"))
    train_mdm(cfg, clips=synthetic_clips())  # unlabelled (imported mocap): every clip kept, and said so
    assert "no clip carries a defect label; all 4 kept" in capsys.readouterr().err
    assert load_mdm(cfg.out)[2]["data_filter"]["kept"] == 4
    bad = [dataclasses.replace(c, defects=("jitter",)) for c in synthetic_clips()]
    with pytest.raises(InputError, match="keeps no clip"):
        train_mdm(tiny_config(tmp_path / "b", data_filter="clean", text_cache=str(tmp_path / "texts.npz")), clips=bad)
    with pytest.raises(InputError, match="data_filter must be one of all, clean"):
        train_mdm(tiny_config(tmp_path / "c", data_filter="critic"), clips=synthetic_clips())


def test_the_same_clean_rule_as_finetune_and_the_cli_choices():
    clips = labelled_clips()
    kept, info = filter_training_clips(clips, "clean")
    assert kept == clean_clips(clips) == [clips[0], clips[2]] and info == {"mode": "clean", "of": 4, "kept": 2}
    parser = cli.build_parser()
    assert parser.parse_args(["train-mdm", "--dataset", "d"]).data_filter == "all"
    for mode in TRAIN_DATA_FILTERS:  # the CLI's literal choices (--help imports no torch) are the config's
        assert parser.parse_args(["train-mdm", "--dataset", "d", "--data-filter", mode]).data_filter == mode
    with pytest.raises(SystemExit):
        parser.parse_args(["train-mdm", "--dataset", "d", "--data-filter", "critic"])


def test_all_is_the_paper_and_keeps_the_hash(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    a = tiny_config(tmp_path / "a", max_steps=2, text_cache=str(tmp_path / "texts.npz"))
    b = tiny_config(tmp_path / "b", max_steps=2, data_filter="clean", text_cache=str(tmp_path / "texts.npz"))
    train_mdm(a, clips=labelled_clips())
    train_mdm(b, clips=labelled_clips())
    ca, cb = load_mdm(a.out)[2], load_mdm(b.out)[2]
    assert ca["data_filter"] == {"mode": "all", "of": 4, "kept": 4}
    assert ca["data_hash"] != cb["data_hash"] and len(cb["data_hash"]) == 64
    assert np.isfinite(ca["metrics"]["loss"])


def _labelled_dataset(tmp_path, defects=("too_fast", None, "jitter", None)):
    """A dataset folder of synthetic_clips, all in the train split, clip k labelled with ``defects[k]``."""
    from robotmdm.robot.dataset import Clip, write_dataset

    clips = [
        Clip(c.features, c.captions, "train", {"defects": [d]} if d else {}, fps=30.0)
        for c, d in zip(synthetic_clips(), defects)
    ]
    write_dataset(tmp_path / "ds", clips, {"name": "labelled"})
    return tmp_path / "ds"


def test_cli_continues_an_mdm_on_the_clean_clips(tmp_path, capsys):
    """The user's recipe: train (or take) an MDM, then `train-mdm --init it --data-filter clean`; the step count and the
    EMA carry on, the card says what was kept and where it started, bad data is one line and exit 2."""
    from robotmdm.learn.checkpoint import read_card

    fake_cache(tmp_path / "texts.npz")
    ds = _labelled_dataset(tmp_path)
    tiny = ["--d-model", "64", "--layers", "2", "--heads", "4", "--ff-dim", "128", "--max-frames", "90"]
    common = ["--dataset", str(ds), "--batch-size", "4", "--text-cache", str(tmp_path / "texts.npz"), "--no-encoder"]
    base = tmp_path / "mdm.pt"
    assert cli.main(["train-mdm", *common, "--out", str(base), "--max-steps", "4", *tiny]) == 0
    clean = tmp_path / "mdm_clean.pt"
    argv = [
        "train-mdm",
        *common,
        "--out",
        str(clean),
        "--init",
        str(base),
        "--data-filter",
        "clean",
        "--max-steps",
        "7",
    ]
    assert cli.main([*argv, *tiny]) == 0
    card = read_card(clean)
    assert card["steps"] == 7 and card["data_filter"] == {"mode": "clean", "of": 4, "kept": 2}
    assert card["lineage"][-1]["steps"] == 4 and card["lineage"][-1]["init"] == str(base)
    assert read_card(base)["data_filter"] == {"mode": "all", "of": 4, "kept": 4}
    capsys.readouterr()
    bad = _labelled_dataset(tmp_path / "bad", defects=("jitter",) * 4)
    argv = ["train-mdm", *common[2:], "--dataset", str(bad), "--out", str(tmp_path / "b.pt"), "--data-filter", "clean"]
    assert cli.main([*argv, *tiny]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "keeps no clip" in err[0] and "Traceback" not in err[0]
