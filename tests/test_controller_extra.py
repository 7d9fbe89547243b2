"""train-policy on a broader distribution: --extra-motions (augmented dataset copies, generated
.npz motions), warm-started from the shipped policy with --init."""

import json

import numpy as np
import pytest

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.motion import Motion


def test_extra_motions_warm_start_and_bad_path(tmp_path, capsys):
    ds, aug, gen = tmp_path / "ds", tmp_path / "aug", tmp_path / "gen"
    assert cli.main(["dataset", "build", "--out", str(ds), "--clips", "12", "--quiet"]) == 0
    assert cli.main(["dataset", "augment", str(ds), "--out", str(aug), "--copies", "1", "--only-augmented",
                     "--quiet"]) == 0  # fmt: skip
    n_aug = len(load_dataset(aug).split("train"))
    assert n_aug > 0 and all(c.meta.get("augmented_from") for c in load_dataset(aug).clips)
    twisted = tmp_path / "aug_twist"
    assert cli.main(["dataset", "augment", str(ds), "--out", str(twisted), "--copies", "1", "--only-augmented",
                     "--twist-deg", "20", "--twist-hz", "0.5", "2", "--quiet"]) == 0  # fmt: skip
    peaks = [c.meta["augment"]["twist_peak_deg"] for c in load_dataset(twisted).clips]
    assert len(peaks) == len(load_dataset(aug).clips) and all(0.0 <= p <= 20.0 for p in peaks) and max(peaks) > 0
    capsys.readouterr()
    assert cli.main(["dataset", "augment", str(ds), "--out", str(tmp_path / "x"), "--twist-hz", "2", "1"]) == 2
    assert "--twist-hz 2.0 1.0" in capsys.readouterr().err and not (tmp_path / "x").exists()
    turned = tmp_path / "aug_turn"
    assert cli.main(["dataset", "augment", str(ds), "--out", str(turned), "--copies", "1", "--only-augmented",
                     "--turn-deg", "120", "--turn-window-s", "1", "2", "--quiet"]) == 0  # fmt: skip
    turns = [c.meta["augment"].get("turn_deg", 0.0) for c in load_dataset(turned).clips]
    assert len(turns) == len(peaks) and all(abs(t) <= 120.0 for t in turns) and max(np.abs(turns)) > 10.0
    assert cli.main(["dataset", "augment", str(ds), "--out", str(tmp_path / "y"), "--turn-window-s", "0", "1"]) == 2
    assert "--turn-window-s 0.0 1.0" in capsys.readouterr().err and not (tmp_path / "y").exists()
    assert cli.main(["dataset", "augment", str(ds), "--out", str(tmp_path / "z"), "--turn-pivot", "1.5"]) == 2
    assert "--turn-pivot 1.5" in capsys.readouterr().err and not (tmp_path / "z").exists()
    gen.mkdir()
    clip = load_dataset(ds).split("train")[0]
    for k in range(2):
        Motion(np.asarray(clip.features), clip.fps, ["generated"], {}).save(gen / f"m{k}.npz")
    capsys.readouterr()
    with open(cli.DEFAULT_POLICY + ".json") as f:
        shipped_iterations = json.load(f)["iterations"]
    args = ["train-policy", "--dataset", str(ds), "--max-clips", "3", "--out", str(tmp_path / "pol"), "--worlds", "8",
            "--device", "cpu", "--init", cli.DEFAULT_POLICY, "--max-iterations", str(shipped_iterations + 1),
            "--extra-motions", str(aug), "--extra-motions", str(gen)]  # fmt: skip
    assert cli.main(args) == 0
    assert f"{shipped_iterations + 1} iterations" in capsys.readouterr().out
    card = json.loads((tmp_path / "pol" / f"model_{shipped_iterations + 1:06d}.pt.json").read_text())
    assert card["dataset_hash"] != load_dataset(ds).data_hash  # the extras are part of the training data
    # The warm start continues the shipped policy's adaptive learning rate: the first update stays
    # a small step (restarting at the configured 1e-3 gave a KL of 8.6 and clipped 90 % of samples).
    rows = (tmp_path / "pol" / "progress.csv").read_text().splitlines()
    first = dict(zip(rows[0].split(","), rows[1].split(",")))
    assert float(first["kl"]) < 0.5, first
    bad = ["train-policy", "--dataset", str(ds), "--out", str(tmp_path / "pol2"), "--worlds", "8", "--device", "cpu",
           "--extra-motions", str(tmp_path / "nope")]  # fmt: skip
    assert cli.main(bad) == 2
    assert "nope: --extra-motions folder not found" in capsys.readouterr().err


def test_extra_repeat_lists_a_source_k_times(tmp_path, capsys):
    from robotmdm.learn.rl.train_policy import load_extra_motions
    from robotmdm.robot.errors import InputError

    ds, gen = tmp_path / "ds", tmp_path / "gen"
    assert cli.main(["dataset", "build", "--out", str(ds), "--clips", "6", "--quiet"]) == 0
    train = load_dataset(ds).split("train")
    gen.mkdir()
    for k in range(2):
        Motion(np.asarray(train[k].features), train[k].fps, ["generated"], {}).save(gen / f"m{k}.npz")
    fps = float(train[0].fps)
    once, h1 = load_extra_motions([str(ds), str(gen)], "train", fps)
    rep, h3 = load_extra_motions([str(ds), str(gen)], "train", fps, [1, 3])
    assert len(once) == len(train) + 2 and len(rep) == len(train) + 3 * 2
    # The generated source's two motions, three times over, in order, after the dataset's clips.
    tail = rep[len(train) :]
    for i, m in enumerate(tail):
        np.testing.assert_array_equal(m, once[len(train) + i % 2])
    assert h1[0] == h3[0] and h3[1] == h1[1] + "x3"  # a repeated source changes the training data's hash
    with pytest.raises(InputError, match="--extra-repeat: 2 values for 1 --extra-motions sources"):
        load_extra_motions([str(gen)], "train", fps, [2, 2])
    capsys.readouterr()
    bad = ["train-policy", "--dataset", str(ds), "--out", str(tmp_path / "p"), "--worlds", "8", "--device", "cpu",
           "--extra-motions", str(gen), "--extra-repeat", "0"]  # fmt: skip
    assert cli.main(bad) == 2
    assert "--extra-repeat" in capsys.readouterr().err


def test_anchor_coef_keeps_the_init_policy_on_the_split_clips(tmp_path, capsys):
    ds, gen = tmp_path / "ds", tmp_path / "gen"
    assert cli.main(["dataset", "build", "--out", str(ds), "--clips", "6", "--quiet"]) == 0
    clip = load_dataset(ds).split("train")[0]
    gen.mkdir()
    Motion(np.asarray(clip.features)[::-1].copy(), clip.fps, ["generated"], {}).save(gen / "m0.npz")
    with open(cli.DEFAULT_POLICY + ".json") as f:
        shipped_iterations = json.load(f)["iterations"]
    base = ["train-policy", "--dataset", str(ds), "--max-clips", "3", "--worlds", "8", "--device", "cpu",
            "--max-iterations", str(shipped_iterations + 1), "--extra-motions", str(gen)]  # fmt: skip
    capsys.readouterr()
    assert cli.main([*base, "--out", str(tmp_path / "p0"), "--anchor-coef", "1"]) == 2
    assert "--anchor-coef needs --init" in capsys.readouterr().err
    assert cli.main([*base, "--out", str(tmp_path / "p1"), "--anchor-coef", "1", "--init", cli.DEFAULT_POLICY]) == 0
    rows = (tmp_path / "p1" / "progress.csv").read_text().splitlines()
    first = dict(zip(rows[0].split(","), rows[1].split(",")))
    # The anchor is the init policy: one iteration's updates move the policy a KL of the adaptive
    # schedule's size from it, on the worlds that track the split's own clips.
    assert 0.0 <= float(first["anchor_kl"]) < 0.5, first
    card = json.loads((tmp_path / "p1" / f"model_{shipped_iterations + 1:06d}.pt.json").read_text())
    assert card["config"]["ppo"]["anchor_coef"] == 1.0
    # The card traces the fine-tune to the policy it started from, and the graphed update is the default.
    assert card["config"]["warm_start"]["file"] == cli.DEFAULT_POLICY
    with open(cli.DEFAULT_POLICY + ".json") as f:
        assert card["config"]["warm_start"]["sha256"] == json.load(f)["sha256"]
    assert card["config"]["ppo"]["cuda_graph_update"] is True
    capsys.readouterr()
    assert cli.main([*base, "--out", str(tmp_path / "p2"), "--init", str(tmp_path / "none.pt")]) == 2
    assert "none.pt: checkpoint not found (--init)" in capsys.readouterr().err
    assert not (tmp_path / "p2").exists() or not list((tmp_path / "p2").glob("model_*.pt"))


def test_train_policy_graph_update_flag():
    parse = cli.build_parser().parse_args
    assert parse(["train-policy"]).cuda_graph_update is True
    assert parse(["train-policy", "--no-cuda-graph-update"]).cuda_graph_update is False
    assert parse(["train-policy"]).cuda_graph_act is True
    assert parse(["train-policy", "--no-cuda-graph-act"]).cuda_graph_act is False
    assert parse(["train-policy"]).cuda_graph_store is False
    assert parse(["train-policy", "--cuda-graph-store"]).cuda_graph_store is True
