"""The default policy, fine-tuned on real mocap since session 32 (checkpoints/policy.pt, issue 17): its card traces it
to the library policy it replaced (checkpoints/policy_library.pt), and on the shared CMU clips, imported as a user
imports them, it meets issue 17's targets where the library policy falls in every 5-s episode."""

from __future__ import annotations

import json

import pytest
from test_mocap_bvh import CMU

import cli
from robotmdm.learn.checkpoint import shipped
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.fileio import sha256_file
from robotmdm.robot.motion import Motion

MOCAP_POLICY, LIBRARY_POLICY = cli.DEFAULT_POLICY, cli.LIBRARY_POLICY


def _card(path: str) -> dict:
    with open(path + ".json") as f:
        return json.load(f)


def test_card_traces_the_default_policy_to_the_library_one():
    card, library = _card(MOCAP_POLICY), _card(LIBRARY_POLICY)
    assert card["kind"] == "ppo_policy" and card["slim"] and card["file"] == "policy.pt"
    assert card["sha256"] == sha256_file(MOCAP_POLICY) and library["sha256"] == sha256_file(LIBRARY_POLICY)
    assert (card["num_obs"], card["num_actions"]) == (library["num_obs"], library["num_actions"])
    shipped_as = card["shipped_as"]
    assert library["sha256"] in shipped_as["trained_from"][0] and card["iterations"] > library["iterations"]
    assert library["sha256"] in shipped_as["replaces"] and "policy.pt" in library["replaced_by"]
    # Each later stage names the checkpoint it was warm-started from; the last one is this policy's warm start (stage 9,
    # the default it replaces, named in "replaces" by its sha256).
    assert card["config"]["warm_start"]["sha256"] in shipped_as["replaces"]
    assert card["config"]["warm_start"]["sha256"] in shipped_as["trained_from"][-1]
    # The critic kept as the default was checked against this policy's returns; the retrained one ships beside it.
    critic = _card(shipped("critic_mocap.pt"))
    assert critic["slim"] and critic["sha256"] == sha256_file(shipped("critic_mocap.pt"))
    assert "checkpoints/policy.pt" in critic["policy_checkpoint"] and "critic.pt" in shipped_as["critic"]


@pytest.mark.skipif(not CMU.is_dir(), reason="shared CMU BVH clips absent")
def test_default_policy_tracks_the_shared_cmu_clips(tmp_path, capsys):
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
    errors = {}
    for name, policy in (("library", LIBRARY_POLICY), ("default", MOCAP_POLICY)):
        out = tmp_path / f"{name}.json"
        argv = ["evaluate", "tracking", "--policy", policy, "--dataset", str(ds), "--split", "train",
                "--episodes", "32", "--seconds", "5", "--device", "cpu", "--out", str(out)]  # fmt: skip
        assert cli.main(argv) == 0
        capsys.readouterr()
        res = json.loads(out.read_text())
        falls[name], errors[name] = res["fall_rate"]["mean"], res["lower_dof_deg"]["mean"]
    # Measured (docs/TRACKING.md, sessions 32 and 35): the library policy falls in every episode, the default one in
    # none, lower DoFs 3.48 deg (stage 9, the default of sessions 32-34: 3.57); issue 17's targets are <= 10 % and <= 4.
    assert falls["library"] > 0.9 and falls["default"] <= 0.1, falls
    assert errors["default"] <= 4.0, errors
    # `track` on an imported clip that the library policy drops points the user to the default policy.
    clip = load_dataset(ds).split("train")[0]
    motion = tmp_path / "131_01.npz"
    Motion(clip.features, clip.fps, ["a walk"], dict(clip.meta)).save(motion)
    track = ["track", "--motion", str(motion), "--seconds", "5", "--device", "cpu"]
    assert cli.main([*track, "--policy", LIBRARY_POLICY]) == 0
    out = capsys.readouterr().out
    assert "fell at" in out and f"the default --policy {MOCAP_POLICY}" in out
    assert cli.main(track) == 0
    out = capsys.readouterr().out
    assert "fell" in out and "the default --policy" not in out
