"""The shipped mocap policy (checkpoints/policy_mocap.pt, issue 17): its card traces it to the default policy, and
on the shared CMU clips, imported as a user imports them, it falls in fewer 5-s episodes than the default policy."""

from __future__ import annotations

import json

import pytest
from test_mocap_bvh import CMU

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.fileio import sha256_file
from robotmdm.robot.motion import Motion

MOCAP_POLICY = cli.MOCAP_POLICY


def _card(path: str) -> dict:
    with open(path + ".json") as f:
        return json.load(f)


def test_card_traces_the_mocap_policy_to_the_default_one():
    card, default = _card(MOCAP_POLICY), _card(cli.DEFAULT_POLICY)
    assert card["kind"] == "ppo_policy" and card["slim"] and card["file"] == "policy_mocap.pt"
    assert card["sha256"] == sha256_file(MOCAP_POLICY)
    assert (card["num_obs"], card["num_actions"]) == (default["num_obs"], default["num_actions"])
    shipped = card["shipped_as"]
    assert default["sha256"] in shipped["trained_from"][0] and card["iterations"] > default["iterations"]
    # Each later stage names the checkpoint it was warm-started from; the last one is this policy's warm start.
    assert card["config"]["warm_start"]["sha256"] in shipped["trained_from"][-1]
    assert "critic" in shipped["not_the_default_because"]


@pytest.mark.skipif(not CMU.is_dir(), reason="shared CMU BVH clips absent")
def test_mocap_policy_falls_less_on_the_shared_cmu_clips(tmp_path, capsys):
    caps = tmp_path / "caps.tsv"
    caps.write_text(
        "file\tcaption\tsplit\n"
        "131_01\ta person starts walking, walks forward and stops\ttrain\n"
        "131_02\ta person starts walking, walks forward and stops\ttrain\n"
        "131_03\ta person starts hopping, hops and stops\ttrain\n"
    )
    ds = tmp_path / "cmu"
    assert cli.main(["dataset", "import-bvh", str(CMU), "--captions", str(caps), "--out", str(ds), "--quiet"]) == 0
    falls = {}
    for name, policy in (("default", cli.DEFAULT_POLICY), ("mocap", MOCAP_POLICY)):
        out = tmp_path / f"{name}.json"
        argv = ["evaluate", "tracking", "--policy", policy, "--dataset", str(ds), "--split", "train",
                "--episodes", "32", "--seconds", "5", "--device", "cpu", "--out", str(out)]  # fmt: skip
        assert cli.main(argv) == 0
        capsys.readouterr()
        falls[name] = json.loads(out.read_text())["fall_rate"]["mean"]
    # Measured (docs/TRACKING.md, session 31): the default policy falls in every episode, the mocap one in none;
    # issue 17's target is <= 10 %.
    assert falls["default"] > 0.9 and falls["mocap"] <= 0.1, falls
    # `track` on an imported clip that the default policy drops points the user to the mocap policy.
    clip = load_dataset(ds).split("train")[0]
    motion = tmp_path / "131_01.npz"
    Motion(clip.features, clip.fps, ["a walk"], dict(clip.meta)).save(motion)
    track = ["track", "--motion", str(motion), "--seconds", "5", "--device", "cpu"]
    assert cli.main(track) == 0
    out = capsys.readouterr().out
    assert "fell at" in out and f"try --policy {MOCAP_POLICY}" in out
    assert cli.main([*track, "--policy", MOCAP_POLICY]) == 0
    assert "try --policy" not in capsys.readouterr().out
