"""Stages 1-2 end to end on a tiny budget: train-policy, train-critic, track, evaluate tracking."""

import json
from pathlib import Path

import numpy as np
import pytest

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.motion import Motion


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("controller")
    assert cli.main(["dataset", "build", "--out", str(root / "ds"), "--clips", "40"]) == 0
    return root


def test_train_policy_resume_track_and_evaluate(tiny, capsys, monkeypatch):
    ds, pol = str(tiny / "ds"), str(tiny / "pol")
    args = ["train-policy", "--dataset", ds, "--out", pol, "--worlds", "8", "--device", "cpu"]
    assert cli.main(args + ["--max-iterations", "2"]) == 0
    assert cli.main(args + ["--max-iterations", "3"]) == 0  # resumes from iteration 2
    assert "3 iterations" in capsys.readouterr().out
    ckpt = tiny / "pol" / "model_000003.pt"
    card = json.loads((tiny / "pol" / "model_000003.pt.json").read_text())
    assert card["dataset_hash"] == load_dataset(ds).data_hash and card["iterations"] == 3
    # export-policy writes its slim copy beside the checkpoint, never over the shipped checkpoints/policy.pt.
    shipped = Path(cli.__file__).resolve().parent / "checkpoints" / "policy.pt"
    before = shipped.stat().st_mtime_ns, shipped.read_bytes()[:4096]
    assert cli.main(["export-policy", str(ckpt)]) == 0
    assert f"wrote {tiny / 'pol' / 'policy.pt'}" in capsys.readouterr().out
    assert (shipped.stat().st_mtime_ns, shipped.read_bytes()[:4096]) == before
    slim = json.loads((tiny / "pol" / "policy.pt.json").read_text())
    assert slim["slim"] and slim["exported_from"]["file"] == "model_000003.pt"
    assert cli.main(["export-policy", str(tiny / "pol" / "policy.pt")]) == 2  # would write over its own input
    assert "CHECKPOINT itself" in capsys.readouterr().err
    with monkeypatch.context() as m:  # a run folder that is checkpoints/: the default would be the shipped file
        m.setattr(cli, "DEFAULT_POLICY", str(tiny / "pol" / "policy.pt"))
        assert cli.main(["export-policy", str(ckpt)]) == 2
        assert "replaces it on purpose" in capsys.readouterr().err
    assert (shipped.stat().st_mtime_ns, shipped.read_bytes()[:4096]) == before

    clip = load_dataset(ds).split("train")[0]
    Motion(clip.features, clip.fps, clip.captions, clip.meta).save(tiny / "m.npz")
    out = tiny / "sim.npz"
    assert cli.main(["track", "--motion", str(tiny / "m.npz"), "--policy", str(ckpt), "--out", str(out),
                     "--device", "cpu"]) == 0  # fmt: skip
    printed = capsys.readouterr().out
    assert "lower_dof_deg" in printed and "fell" in printed
    sim = Motion.load(out)
    assert sim.features.shape == clip.features.shape and np.isfinite(sim.features).all()
    # The simulated motion starts on the reference.
    np.testing.assert_allclose(sim.features[0, 7:27], clip.features[0, 7:27], atol=1e-3)

    res_path = tiny / "table3.json"
    assert cli.main(["evaluate", "tracking", "--policy", str(ckpt), "--dataset", ds, "--split", "train",
                     "--episodes", "4", "--seconds", "1", "--device", "cpu", "--out", str(res_path)]) == 0  # fmt: skip
    res = json.loads(res_path.read_text())
    for key in ("root_lin_vel_mps", "root_ang_vel_radps", "root_rot_deg", "upper_dof_deg", "lower_dof_deg"):
        assert res[key]["mean"] >= 0.0 and res[key]["ci95"] >= 0.0
    assert 0.0 <= res["fall_rate"]["mean"] <= 1.0 and res["episodes"] == 4
    # Every fall has at least one cause: max cause rate <= fall rate <= sum of cause rates.
    by_cause = [c["mean"] for c in res["fall_rate_by_cause"].values()]
    assert len(by_cause) == 4 and max(by_cause) <= res["fall_rate"]["mean"] <= sum(by_cause) + 1e-12


def test_train_critic_records_policy_rollouts(tiny, capsys):
    ds, pol = str(tiny / "ds"), str(tiny / "pol2")
    assert cli.main(["train-policy", "--dataset", ds, "--out", pol, "--worlds", "8", "--device", "cpu",
                     "--max-iterations", "1"]) == 0  # fmt: skip
    capsys.readouterr()
    assert cli.main(["train-critic", "--policy", pol, "--dataset", ds, "--out", str(tiny / "critic"),
                     "--worlds", "8", "--rollout-steps", "16", "--max-iterations", "2", "--validate-clips", "6",
                     "--device", "cpu"]) == 0  # fmt: skip
    summary = json.loads(capsys.readouterr().out)
    assert summary["iterations"] == 2 and summary["samples"] == 2 * 8 * 16
    assert set(summary["validation"]) >= {"spearman", "auc_defective_below_clean", "held_out_clips"}

    # Warm start on the split plus a folder of extra motions (e.g. generated ones).
    extra = tiny / "extra"
    extra.mkdir()
    for k, clip in enumerate(load_dataset(ds).split("test")[:2]):
        Motion(clip.features, clip.fps).save(extra / f"g{k}.npz")
    args = ["train-critic", "--policy", pol, "--dataset", ds, "--out", str(tiny / "critic2"), "--worlds", "8",
            "--rollout-steps", "16", "--max-iterations", "1", "--validate-clips", "0", "--device", "cpu",
            "--init", summary["checkpoint"], "--extra-motions", str(extra)]  # fmt: skip
    assert cli.main(args) == 0
    warm = json.loads(capsys.readouterr().out)
    card = json.loads(Path(warm["checkpoint"] + ".json").read_text())
    assert warm["iterations"] == 1 and card["config"]["extra_motions"] == [str(extra)]
    # A dataset folder as a source (the mocap a policy was fine-tuned on), listed twice: named with its count, and
    # the data hash on the card combines the sources'.
    mixed = [*args[:6], str(tiny / "critic4"), *args[7:], "--extra-motions", ds,
             "--extra-repeat", "1", "--extra-repeat", "2"]  # fmt: skip
    assert cli.main(mixed) == 0
    mixed_card = json.loads(Path(json.loads(capsys.readouterr().out)["checkpoint"] + ".json").read_text())
    assert mixed_card["config"]["extra_motions"] == [str(extra), ds, "x1", "x2"]
    assert mixed_card["config"]["dataset_hash"] not in (card["config"]["dataset_hash"], load_dataset(ds).data_hash)
    (tiny / "extra50").mkdir()
    Motion(clip.features, 50.0).save(tiny / "extra50" / "other_rate.npz")
    assert cli.main(args[:6] + [str(tiny / "critic3")] + args[7:-1] + [str(tiny / "extra50")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "extra50: motions at 50 fps, the dataset's at 30 fps" in err[0]


def test_missing_policy_is_one_line_error(tiny, capsys):
    clip = load_dataset(str(tiny / "ds")).clips[0]
    Motion(clip.features, clip.fps).save(tiny / "m2.npz")
    assert cli.main(["track", "--motion", str(tiny / "m2.npz"), "--policy", str(tiny / "nope.pt")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nope.pt" in err[0]
