"""``robotmdm generate --candidates N [--verify]`` (learn/app/verified.py) on a tiny MDM trained here,
with the shipped critic and policy: ranking by the critic, the simulator's certificate in the .npz,
verification.json and the CSV export's sidecar, the selection rule, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import train_tiny_mdm

import cli
from robotmdm.learn.app.verified import select_verified
from robotmdm.robot.motion import Motion

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "checkpoints" / "policy.pt"
CRITIC = REPO / "checkpoints" / "critic.pt"
PROMPTS = ["a robot waves", "a robot squats"]
CERT_KEYS = {
    "fell", "fall_time_s", "failure", "tracking_errors", "mean_reward", "nonfoot_clearance_m",
    "joint_limit_frame_rate", "self_collision_frame_rate", "simulated_joint_limit_frame_rate",
    "simulated_self_collision_frame_rate", "simulated_seconds", "policy", "randomized_robot", "passed",
}  # fmt: skip


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict[str, str]:
    if not (POLICY.is_file() and CRITIC.is_file()):
        pytest.skip("shipped checkpoints/policy.pt and checkpoints/critic.pt are needed")
    tmp = tmp_path_factory.mktemp("verified")
    cfg, _, _ = train_tiny_mdm(tmp, PROMPTS)
    return {"mdm": cfg.out, "dir": str(tmp)}


def _argv(tiny, out, *extra):
    argv = ["generate", "--checkpoint", tiny["mdm"], "--seconds", "1", "--steps", "3", "--no-encoder",
            "--out", str(out), "--sim-device", "cpu"]  # fmt: skip
    for p in PROMPTS:
        argv += ["--prompt", p]
    return argv + list(extra)


def test_generate_verify_end_to_end(tiny, tmp_path, capsys):
    out = tmp_path / "gen"
    assert cli.main(_argv(tiny, out, "--candidates", "3", "--verify", "--verify-top", "2")) == 0
    captured = capsys.readouterr()
    report = json.loads((out / "verification.json").read_text())
    assert len(report["motions"]) == len(PROMPTS) and report["timings_s"]["verify_s"] > 0
    for rec in report["motions"]:
        sel, cert = rec["selection"], rec["certificate"]
        assert sel["candidates"] == 3 and sel["critic_rank"] in (0, 1) and sel["verified"] == 2
        ranked = sel["candidate_realism_pessimistic"]
        assert ranked == sorted(ranked, reverse=True) and sel["realism_pessimistic"] == ranked[sel["critic_rank"]]
        assert set(cert) == CERT_KEYS and len(cert["tracking_errors"]) == 5
        assert cert["passed"] == (not cert["fell"]) and 0.0 <= cert["joint_limit_frame_rate"] <= 1.0
        assert np.isfinite(cert["nonfoot_clearance_m"]) and cert["simulated_seconds"] > 0.9
        if cert["fell"]:
            assert cert["failure"].startswith("fell at") and rec["prompt"] in captured.err
        m = Motion.load(out / rec["file"])  # the certificate travels in the motion file
        assert m.meta["certificate"] == cert and m.meta["prompt"] == rec["prompt"]
    failed = sum(not r["certificate"]["passed"] for r in report["motions"])
    assert len([line for line in captured.err.splitlines() if line.startswith("generate --verify")]) == failed
    # ... and into the CSV export's sidecar.
    csv = tmp_path / "m.csv"
    assert cli.main(["export-csv", "--motion", str(out / report["motions"][0]["file"]), "--out", str(csv)]) == 0
    side = json.loads(Path(str(csv) + ".json").read_text())
    assert side["meta"]["certificate"] == report["motions"][0]["certificate"]


def test_generate_candidates_ranks_by_critic(tiny, tmp_path):
    from robotmdm.learn.diffusion.generate import generate
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions

    out = tmp_path / "gen"
    assert cli.main(_argv(tiny, out, "--candidates", "4")) == 0
    report = json.loads((out / "verification.json").read_text())
    all4 = generate(tiny["mdm"], PROMPTS, seconds=1, samples=4, seed=0, steps=3, allow_encoder=False)
    scores = realism_of_motions(load_critic(CRITIC), [m.features for m in all4], pessimistic=True)
    for p, rec in enumerate(report["motions"]):
        assert "certificate" not in rec or rec["certificate"] is None
        best = int(np.argmax(scores[4 * p : 4 * p + 4]))
        assert rec["file"].endswith(f"_{best}.npz")
        assert rec["selection"]["realism_pessimistic"] == pytest.approx(float(scores[4 * p + best]), abs=1e-5)


def test_select_verified_rule():
    certs = {
        0: {"fell": True, "fall_time_s": 0.5},
        1: {"fell": False, "fall_time_s": None},
        2: {"fell": False, "fall_time_s": None},
        3: {"fell": True, "fall_time_s": 2.0},
    }
    assert select_verified([0, 1, 2], certs) == (1, True)
    assert select_verified([2, 1], certs) == (2, True)
    assert select_verified([0, 3], certs) == (3, False)  # none stood: the one that stood longest


def test_generate_candidates_bad_input(tiny, tmp_path):
    assert cli.main(_argv(tiny, tmp_path / "a", "--candidates", "0")) == 2
    assert cli.main(_argv(tiny, tmp_path / "b", "--candidates", "2", "--samples", "2")) == 2
    assert cli.main(_argv(tiny, tmp_path / "c", "--candidates", "2", "--critic", str(tmp_path / "nope.pt"))) == 2
