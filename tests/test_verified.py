"""``robotmdm generate --candidates N [--verify]`` (learn/app/verified.py) on a tiny MDM trained here,
with the shipped critic and policy: ranking by the critic, the simulator's certificate in the .npz,
verification.json and the CSV export's sidecar, the selection rule, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench, train_tiny_mdm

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
    "draws", "stood_draws",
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
    all4 = generate(
        tiny["mdm"], PROMPTS, seconds=1, samples=4, seed=0, steps=3, allow_encoder=False, plant_feet=True
    )  # the CLI's default: candidates are ranked with their feet planted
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


def test_select_candidates_draws(monkeypatch):
    """--verify-draws R: every tracked candidate runs on R randomised robots (R worlds), its certificate is
    the worst draw's, and it passes only if it stood on all R; when none passes, the most draws stood wins."""
    import robotmdm.learn.app.verified as verified
    import robotmdm.learn.rl.critic as critic_mod

    class FakeCritic:
        kappa, num_members = 1.0, 1

    # Candidate i's fall time [s] on draw d (0: stood). Ranking by score: 0, 1, 2.
    falls = {0: (0.0, 1.5, 0.0), 1: (0.0, 0.0, 0.0), 2: (2.0, 0.5, 0.0)}
    scores = {0: 0.9, 1: 0.5, 2: 0.1}
    motions = [Motion(features=np.full((40, 47), i, np.float32), meta={"sample": i}) for i in range(3)]
    calls = []

    def fake_certs(feats, fps, policy, **kw):
        calls.append(kw)
        ids = [int(f[0, 0]) for f in feats]
        assert ids == [0, 1, 2] * 3  # draw-major: world d * 3 + j holds candidate j's draw d
        out = []
        for w, i in enumerate(ids):
            t = falls[i][w // 3]
            out.append({"fell": t > 0, "fall_time_s": t or None, "failure": f"fell at {t:.2f} s" if t else None,
                        "mean_reward": 0.5 - 0.1 * (w // 3)})  # fmt: skip
        return out

    monkeypatch.setattr(critic_mod, "load_critic", lambda path, device: FakeCritic())
    monkeypatch.setattr(critic_mod, "realism_of_motions", lambda c, f, pessimistic=False:
                        np.array([scores[int(x[0, 0])] for x in f]))  # fmt: skip
    monkeypatch.setattr(verified, "certificates", fake_certs)
    cfg = verified.SelectConfig(candidates=3, verify=True, top_k=3, randomize=True, draws=3, critic=str(CRITIC),
                                policy=str(POLICY))  # fmt: skip
    res = verified.select_candidates(motions, ["'p'"], cfg)
    assert calls[0]["randomize"] is True and res.picks == [1]  # 0 fell on draw 1; 1 stood on all three
    c = res.motions[0].meta["certificate"]
    assert c["passed"] and c["draws"] == 3 and c["stood_draws"] == 3 and c["mean_reward"] == pytest.approx(0.3)
    # Candidate 1 now falls on two draws: none passes; 0 stood on 2 of 3 draws, 1 and 2 on 1 -> 0, with its
    # worst draw's fall (1.5 s), although 1 stood longer in its worst draw (3 s).
    falls[1] = (0.0, 3.0, 3.0)
    res = verified.select_candidates(motions, ["'p'"], cfg)
    c = res.motions[0].meta["certificate"]
    assert res.picks == [0] and not c["passed"] and c["stood_draws"] == 2 and c["fall_time_s"] == 1.5
    # worst_draw: the earliest fall of several.
    w = verified.worst_draw([{"fell": True, "fall_time_s": 2.0, "mean_reward": 0.1},
                             {"fell": True, "fall_time_s": 0.5, "mean_reward": 0.9}])  # fmt: skip
    assert w["fall_time_s"] == 0.5 and w["stood_draws"] == 0 and w["draws"] == 2


def test_generate_candidates_bad_input(tiny, tmp_path):
    assert cli.main(_argv(tiny, tmp_path / "a", "--candidates", "0")) == 2
    # several robots only on the randomised robot
    assert cli.main(_argv(tiny, tmp_path / "d", "--candidates", "2", "--verify", "--verify-draws", "2")) == 2
    assert cli.main(_argv(tiny, tmp_path / "b", "--candidates", "2", "--samples", "2")) == 2
    assert cli.main(_argv(tiny, tmp_path / "c", "--candidates", "2", "--critic", str(tmp_path / "nope.pt"))) == 2
    assert cli.main(_argv(tiny, tmp_path / "e", "--candidates", "2", "--verify-rounds", "2")) == 2  # needs --verify


def test_generate_verify_rounds_end_to_end(tiny, tmp_path):
    out = tmp_path / "gen"
    assert cli.main(_argv(tiny, out, "--candidates", "2", "--verify", "--verify-top", "1", "--verify-rounds", "2")) == 0
    report = json.loads((out / "verification.json").read_text())
    for rec in report["motions"]:
        sel, cert = rec["selection"], rec["certificate"]
        # A pick that failed in round 1 was sampled again; one that passed in round 1 was not.
        assert sel["round"] <= sel["rounds"] and sel["rounds"] == (1 if sel["round"] == 1 and cert["passed"] else 2)
        assert Motion.load(out / rec["file"]).meta["selection"] == sel


# ---------------------------------------------------------------------------------------------- timelines
def test_generate_timeline_verify_end_to_end(tiny, tmp_path, capsys):
    """``generate --timeline ... --candidates 2 --verify``: one motion of the timeline's length, selected and
    certified like a prompt's."""
    out = tmp_path / "tl"
    spec = f"0-1.5: {PROMPTS[0]}; 1.5-3: {PROMPTS[1]}"
    argv = ["generate", "--checkpoint", tiny["mdm"], "--timeline", spec, "--steps", "3", "--no-encoder",
            "--out", str(out), "--sim-device", "cpu", "--candidates", "2", "--verify", "--verify-top", "2"]  # fmt: skip
    assert cli.main(argv) == 0
    captured = capsys.readouterr()
    report = json.loads((out / "verification.json").read_text())
    assert len(report["motions"]) == 1 and len(list(out.glob("*.npz"))) == 1
    rec = report["motions"][0]
    m = Motion.load(out / rec["file"])
    assert m.n_frames == 90 and m.texts == PROMPTS and [s["end_s"] for s in m.meta["timeline"]] == [1.5, 3.0]
    assert m.meta["selection"] == rec["selection"] and m.meta["certificate"] == rec["certificate"]
    assert rec["selection"]["candidates"] == 2 and rec["selection"]["verified"] == 2
    assert set(rec["certificate"]) == CERT_KEYS and rec["certificate"]["simulated_seconds"] == pytest.approx(89 / 30)
    assert rec["timeline"] == m.meta["timeline"] and m.meta["sample"] in (0, 1)
    if not rec["certificate"]["passed"]:
        assert f"the timeline {spec!r}" in captured.err
    assert "best of 2 by the critic" in captured.out and "verified: " in captured.out
    assert cli.main(argv[:-6] + ["--candidates", "2", "--samples", "2"]) == 2  # one motion per timeline
    # Constrained prompts: generate_composed's candidates are prompt-major, so each prompt gets its own motion.
    out2 = tmp_path / "path"
    argv2 = _argv(tiny, out2, "--root-path", "0.9:0.2,0", "--candidates", "3")
    assert cli.main(argv2) == 0
    recs = json.loads((out2 / "verification.json").read_text())["motions"]
    assert [r["prompt"] for r in recs] == PROMPTS and all(r["selection"]["candidates"] == 3 for r in recs)
    assert all(Motion.load(out2 / r["file"]).meta["constraints"]["root_path"] == "0.9:0.2,0" for r in recs)
    from robotmdm.learn.diffusion.timeline import ComposeConfig, generate_composed
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions

    cands = generate_composed(ComposeConfig(checkpoint=tiny["mdm"], prompts=PROMPTS, seconds=1, samples=3, steps=3,
                                            root_path="0.9:0.2,0", allow_encoder=False))  # fmt: skip
    scores = realism_of_motions(load_critic(CRITIC), [m.features for m in cands], pessimistic=True)
    for p, rec in enumerate(recs):
        assert [m.meta["prompt"] for m in cands[3 * p : 3 * p + 3]] == [PROMPTS[p]] * 3
        got = rec["selection"]["candidate_realism_pessimistic"]
        assert got == pytest.approx(sorted(scores[3 * p : 3 * p + 3], reverse=True), abs=1e-5)


def test_select_candidates_rule(monkeypatch):
    """The shared selection path on hand-made scores and certificates: request-major groups, ranked by the
    (pessimistic) critic value, only the top k tracked, the best-ranked one that stood, else the longest-standing."""
    import robotmdm.learn.app.verified as verified
    import robotmdm.learn.rl.critic as critic_mod

    class FakeCritic:
        kappa, num_members = 1.0, 1

    # Candidate i: column 0 = its score, column 1 = its fall time [s] (0: it stood).
    # Request 0 ranks 1, 3, 2, 0; request 1 ranks 5, 6, 4, 7.
    table = {0: (0.1, 0.0), 1: (0.9, 1.0), 2: (0.5, 0.0), 3: (0.7, 2.0),
             4: (0.3, 0.5), 5: (0.8, 3.0), 6: (0.6, 2.0), 7: (0.2, 0.0)}  # fmt: skip
    motions = [Motion(features=np.full((40, 47), i, np.float32), meta={"sample": i % 4}) for i in range(8)]
    tracked = []

    def fake_certs(feats, fps, policy, **kw):
        ids = [int(f[0, 0]) for f in feats]
        tracked.extend(ids)
        return [{"fell": table[i][1] > 0, "fall_time_s": table[i][1] or None,
                 "failure": f"fell at {table[i][1]:.2f} s" if table[i][1] else None} for i in ids]  # fmt: skip

    monkeypatch.setattr(critic_mod, "load_critic", lambda path, device: FakeCritic())

    def fake_realism(critic, feats, pessimistic=False):
        return np.array([table[int(f[0, 0])][0] for f in feats])

    monkeypatch.setattr(critic_mod, "realism_of_motions", fake_realism)
    monkeypatch.setattr(verified, "certificates", fake_certs)
    cfg = verified.SelectConfig(candidates=4, verify=True, top_k=3, critic=str(CRITIC), policy=str(POLICY))
    res = verified.select_candidates(motions, ["'req a'", "the timeline 'x'"], cfg)
    assert sorted(tracked) == [1, 2, 3, 4, 5, 6]  # the top 3 of each request, in one call
    # Request 0: 1 fell, 3 fell, 2 stood -> 2 (critic rank 2). Request 1: 5, 6, 4 all fell -> 5 stood longest.
    assert res.picks == [2, 5]
    assert [m.meta["selection"]["critic_rank"] for m in res.motions] == [2, 0]
    assert [m.meta["certificate"]["passed"] for m in res.motions] == [True, False]
    assert res.motions[0].meta["selection"]["candidate_realism_pessimistic"] == [0.9, 0.7, 0.5, 0.1]
    assert len(res.failures) == 1 and "the timeline 'x'" in res.failures[0] and "fell at 3.00 s" in res.failures[0]
    # Without verify: the critic's best of each request, nothing tracked.
    tracked.clear()
    res = verified.select_candidates(motions, ["a", "b"], verified.SelectConfig(candidates=4, critic=str(CRITIC)))
    assert res.picks == [1, 5] and not tracked and "certificate" not in res.motions[0].meta
    with pytest.raises(ValueError, match="7 motions for 2 requests"):
        verified.select_candidates(motions[:7], ["a", "b"], cfg)


def test_select_in_rounds_resamples_only_what_failed(monkeypatch):
    """--verify-rounds R: a request whose tracked candidates all fell is sampled again (fresh noise per round)
    until one passes or R rounds are used; the others are not sampled again; the longest-standing pick over
    all rounds is kept when none passes."""
    import robotmdm.learn.app.verified as verified
    import robotmdm.learn.rl.critic as critic_mod

    class FakeCritic:
        kappa, num_members = 1.0, 1

    # A candidate's feature value encodes (request, round, index); its fall time [s] (0: stood) is looked up.
    falls = {(0, 0): 0.0, (1, 0): 1.0, (1, 1): 2.0, (1, 2): 0.0, (2, 0): 1.5, (2, 1): 0.5, (2, 2): 0.7}
    sampled = []

    def sample(requests, k):
        sampled.append((list(requests), k))
        return [Motion(features=np.full((40, 47), 100 * r + 10 * k + i, np.float32), meta={"sample": i})
                for r in requests for i in range(2)]  # fmt: skip

    def fake_certs(feats, fps, policy, **kw):
        out = []
        for f in feats:
            v = int(f[0, 0])
            assert v % 10 == 0  # top_k 1: only each round's best-ranked candidate (index 0) is tracked
            t = falls[(v // 100, (v // 10) % 10)]
            out.append({"fell": t > 0, "fall_time_s": t or None, "failure": f"fell at {t:.2f} s" if t else None})
        return out

    monkeypatch.setattr(critic_mod, "load_critic", lambda path, device: FakeCritic())
    monkeypatch.setattr(verified, "certificates", fake_certs)
    # Index 0 ranks first in every request (a higher score), so it is the pick whenever it stands.
    monkeypatch.setattr(
        critic_mod,
        "realism_of_motions",
        lambda c, feats, pessimistic=False: np.array([1.0 - int(f[0, 0]) % 10 for f in feats]),
    )
    cfg = verified.SelectConfig(candidates=2, verify=True, top_k=1, critic=str(CRITIC), policy=str(POLICY), rounds=3)
    res = verified.select_in_rounds(sample, ["'a'", "'b'", "'c'"], cfg)
    # Request 0 passes in round 1; request 1 passes in round 3; request 2 never does.
    assert sampled == [([0, 1, 2], 0), ([1, 2], 1), ([1, 2], 2)]
    sel = [m.meta["selection"] for m in res.motions]
    assert [(s["round"], s["rounds"]) for s in sel] == [(1, 1), (3, 3), (1, 3)]  # c: round 1's stood longest
    assert [m.meta["certificate"]["passed"] for m in res.motions] == [True, True, False]
    assert [int(m.features[0, 0]) for m in res.motions] == [0, 120, 200]
    assert res.picks == [0, 6 + 4 + 0, 4]  # indices into all rounds' candidates, in sampling order
    assert len(res.failures) == 1 and "'c' (3 rounds of 2)" in res.failures[0] and "fell at 1.50 s" in res.failures[0]
    # One round: exactly select_candidates on the first sample.
    sampled.clear()
    one = verified.select_in_rounds(sample, ["'a'", "'b'", "'c'"], verified.SelectConfig(**{**vars(cfg), "rounds": 1}))
    assert sampled == [([0, 1, 2], 0)] and len(one.failures) == 2
    with pytest.raises(verified.InputError, match="--verify-rounds: .* need --verify"):
        verified.check_select(verified.SelectConfig(rounds=2, critic=str(CRITIC)))


def test_bench_timeline_track_verified(tiny, tmp_path):
    """``bench/timeline.py --track-candidates``'s function on the tiny MDM: the picks, the proof rate equal to
    the certificates, the nominal re-run of the verified picks agreeing with them, both robots' rows."""
    import argparse

    from robotmdm.learn.diffusion.text_encoder import TextEmbedder
    from robotmdm.learn.diffusion.timeline import Segment
    from robotmdm.learn.diffusion.train_mdm import load_mdm

    bench = load_bench("timeline")
    model, sched, _ = load_mdm(tiny["mdm"], "cpu")
    tls = [[Segment(0.0, 1.0, PROMPTS[0]), Segment(1.0, 2.5, PROMPTS[1])],
           [Segment(0.0, 1.5, PROMPTS[1]), Segment(1.5, 2.5, PROMPTS[0])]]  # fmt: skip
    args = argparse.Namespace(track_candidates=3, verify_top=2, device="cpu", seed=0, steps=2, transition=0.5,
                              batch_size=64, critic=str(CRITIC), policy=str(POLICY),
                              verify_randomized=True, verify_draws=1, verify_rounds=2,
                              save_candidates=str(tmp_path / "cand.npz"), load_candidates=None,
                              plant_feet=False)  # fmt: skip
    doc = bench.track_verified(model, sched, tls, TextEmbedder(tiny["mdm"] + ".texts.npz", allow_encoder=False), args,
                               model.config.fps)  # fmt: skip
    assert doc["timelines"] == 2 and doc["candidates"] == 3 and doc["verify_top"] == 2
    assert doc["picks"]["first"] == [0, 0]
    assert all(0 <= p < 3 for p in doc["picks"]["critic"] + doc["picks"]["verified"])
    ver = doc["rows"]["verified"]
    assert ver["nominal"]["agrees_with_certificates"] == "2 of 2"
    assert doc["verification"]["proof_rate"] == pytest.approx(1.0 - ver["nominal"]["fall_rate"]["mean"])
    # --verify-randomized: a fourth pick, verified on the randomised robot under the verification's seed.
    vr = doc["verification_randomized"]
    assert vr["robot"] == "randomized" and vr["seed"] == 0 and 0 <= vr["passed"] <= 2
    assert all(0 <= p < 3 for p in doc["picks"]["verified_randomized"])
    for name in ("first", "critic", "verified", "verified_randomized"):
        for robot, seed in (("nominal", 0), ("randomized", 1000)):
            row = doc["rows"][name][robot]
            fr = row["fall_rate"]
            assert row["seed"] == seed and fr["of"] == 2 and fr["mean"] == fr["fell"] / 2
            assert fr["wilson95"][0] <= fr["mean"] <= fr["wilson95"][1] and np.isfinite(row["root_rot_deg"])
    assert doc["timings_s"]["sample_s"] > 0 and doc["timings_s"]["verify_s"] > 0
    # Paired rows: where two rows picked the same candidate of a timeline, it met the same randomised robot.
    rows, picks = doc["rows"], doc["picks"]
    for a, b in (("first", "critic"), ("first", "verified"), ("critic", "verified")):
        for r in range(2):
            if picks[a][r] == picks[b][r]:
                assert rows[a]["randomized"]["fell_per_timeline"][r] == rows[b]["randomized"]["fell_per_timeline"][r]
    # --verify-rounds 2: a timeline whose round-1 pick passed keeps it; one that failed used a second round.
    vro = doc["verification_rounds"]
    for r in range(2):
        assert vro["rounds_used"][r] == (2 if rows["verified"]["nominal"]["fell_per_timeline"][r] else 1)
        assert vro["pick_round_and_sample"][r][0] <= vro["rounds_used"][r]
        if vro["rounds_used"][r] == 1:
            assert vro["pick_round_and_sample"][r] == [1, picks["verified"][r]]
            assert rows["verified_rounds"]["nominal"]["fell_per_timeline"][r] is False
    assert vro["passed"] >= doc["verification"]["passed"]
    # --save-candidates / --load-candidates: the same candidates verified again without sampling, same picks.
    args.load_candidates, args.verify_rounds = args.save_candidates, 1
    again = bench.track_verified(model, sched, tls, None, args, model.config.fps)
    assert again["picks"] == picks and again["verification_rounds"] is None
    assert again["rows"]["verified"]["nominal"] == rows["verified"]["nominal"]
    with pytest.raises(SystemExit, match="saved for other timelines"):
        bench.load_candidates(args.save_candidates, [["x"], ["y"]], 3)
    # --plant-feet: the same saved candidates, planted before the selection (recorded in the JSON).
    args.plant_feet = True
    planted = bench.track_verified(model, sched, tls, None, args, model.config.fps)
    assert planted["plant_feet"] is True and again["plant_feet"] is False and planted["timings_s"]["plant_s"] > 0
    assert planted["rows"]["first"]["nominal"]["fall_rate"]["of"] == 2


def test_fall_interval_wilson():
    """Wilson's interval against hand-computed values (0 of 20: [0, 0.161]; 4 of 20: [0.081, 0.416])."""

    bench = load_bench("timeline")
    lo, hi = bench.fall_interval(np.zeros(20))["wilson95"]
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.1611, abs=1e-4)
    r = bench.fall_interval(np.r_[np.ones(4), np.zeros(16)])
    assert r["mean"] == 0.2 and r["fell"] == 4 and r["wilson95"] == pytest.approx([0.0807, 0.4160], abs=1e-4)


def test_generate_plant_feet(tiny, tmp_path, capsys):
    """``generate`` plants the feet by default (single prompts, a timeline, with --candidates): the same samples
    as --no-plant-feet with the root path from the planted feet, the report in the meta; not with --root-path
    (there the default keeps the sampled root, and an explicit --plant-feet is refused)."""
    from robotmdm.robot.motion import JOINT_POS, ROOT_HEIGHT, ROOT_YAW_RATE

    raw, planted, explicit = tmp_path / "raw", tmp_path / "planted", tmp_path / "explicit"
    assert cli.main(_argv(tiny, raw, "--no-plant-feet")) == 0 and cli.main(_argv(tiny, planted)) == 0
    assert cli.main(_argv(tiny, explicit, "--plant-feet")) == 0
    for name in sorted(p.name for p in raw.glob("*.npz")):
        a, b = Motion.load(raw / name), Motion.load(planted / name)
        np.testing.assert_array_equal(Motion.load(explicit / name).features, b.features)
        assert "plant_feet" not in a.meta
        rep = b.meta["plant_feet"]
        assert rep["slide_after_mps"] <= rep["slide_before_mps"] + 1e-6
        for cols in (JOINT_POS, ROOT_HEIGHT, ROOT_YAW_RATE):  # same sample: only the root's path differs
            np.testing.assert_allclose(b.features[:, cols], a.features[:, cols], atol=1e-5)
    spec = f"0-1.5: {PROMPTS[0]}; 1.5-3: {PROMPTS[1]}"
    tl = ["generate", "--checkpoint", tiny["mdm"], "--timeline", spec, "--steps", "3", "--no-encoder",
          "--out", str(tmp_path / "tl"), "--sim-device", "cpu", "--plant-feet"]  # fmt: skip
    assert cli.main(tl + ["--candidates", "2"]) == 0
    (m,) = [Motion.load(p) for p in (tmp_path / "tl").glob("*.npz")]
    assert "plant_feet" in m.meta and m.n_frames == 90
    assert cli.main(_argv(tiny, tmp_path / "path", "--root-path", "0.9:0.2,0")) == 0
    assert all("plant_feet" not in Motion.load(p).meta for p in (tmp_path / "path").glob("*.npz"))
    capsys.readouterr()
    assert cli.main(_argv(tiny, tmp_path / "bad", "--plant-feet", "--root-path", "0.9:0.2,0")) == 2
    assert "--plant-feet" in capsys.readouterr().err
    assert cli.main(_argv(tiny, tmp_path / "bad2", "--plant-feet", "--no-plant-feet")) == 2


def test_bench_table3_verified_rows(tiny, tmp_path, monkeypatch):
    """``bench/table3_protocols.py --verified N`` on the tiny MDM: the plain row tracks each prompt's first of its N
    candidates, the NAME+verifiedN row one of that prompt's critic's best k (what select_candidates returns), and the
    JSON counts the certificates."""

    import robotmdm.learn.rl.track as track
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    standing = np.zeros((60, 47), np.float32)
    standing[:, 0] = 0.45
    write_dataset(tmp_path / "ds", [Clip(standing, [p], "test", {"clip_id": f"c{k}"}) for k, p in enumerate(PROMPTS)],
                  {})  # fmt: skip
    tracked, real = [], track.evaluate_tracking
    monkeypatch.setattr(track, "evaluate_tracking", lambda policy, fs, fps, cfg: tracked.append(fs) or real(
        policy, fs, fps, cfg))  # fmt: skip
    bench = load_bench("table3_protocols")
    out, texts = tmp_path / "t3.json", tiny["mdm"] + ".texts.npz"
    argv = ["--dataset", str(tmp_path / "ds"), "--models", f"tiny={tiny['mdm']}", "--texts", texts, "--no-encoder",
            "--motions", "2", "--verified", "3", "--verify-top-k", "2", "--gen-seconds", "1", "--gen-steps", "3",
            "--episodes", "2", "--seconds", "1", "--protocols", "first_frame/nominal", "--sim-device", "cpu",
            "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 0
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {"tiny first_frame/nominal", "tiny+verified3 first_frame/nominal"}
    v = doc["verification"]["tiny+verified3"]
    assert v["of"] == 2 and 0 <= v["passed"] <= 2 and v["top_k"] == 2 and set(v["critic_rank_of_pick"]) <= {0, 1}
    cands = [m.features for m in generate_for_prompts(tiny["mdm"], [p for p in PROMPTS for _ in range(3)], 1.0, 0,
                                                       steps=3, text_cache=texts)]  # fmt: skip
    plain, verified = tracked
    for r in range(2):
        np.testing.assert_array_equal(plain[r], cands[3 * r])
        assert any(np.array_equal(verified[r], c) for c in cands[3 * r : 3 * r + 3])
    with pytest.raises(SystemExit):
        bench.main([*argv[:-2], "--verified", "1", "--out", str(out)])
    # Certified on randomised robots (generate --verify --randomize --verify-draws K): its own row, and every pick's
    # certificate is the worst of K randomised rollouts.
    import robotmdm.learn.app.verified as verified_mod

    certs, real_select = [], verified_mod.select_candidates

    def spy(motions, requests, sel):
        res = real_select(motions, requests, sel)
        certs.extend(m.meta["certificate"] for m in res.motions)
        return res

    monkeypatch.setattr(verified_mod, "select_candidates", spy)
    assert bench.main([*argv[:-2], "--verify-randomize", "--verify-draws", "2", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {"tiny first_frame/nominal", "tiny+verified3r2 first_frame/nominal"}
    assert len(certs) == 2 and all(c["randomized_robot"] and c["draws"] == 2 for c in certs)
    with pytest.raises(SystemExit):  # several draws of the nominal robot would be one robot K times
        bench.main([*argv[:-2], "--verify-draws", "2", "--out", str(out)])


def test_bench_table3_policies_track_the_same_motions(tiny, tmp_path, monkeypatch):
    """``bench/table3_protocols.py --policies A=P B=Q``: each policy tracks the same generated motions (sampled once),
    rows 'ROW PROTOCOL @NAME', and each row is the row ``--policy`` alone writes; --verified needs one policy."""

    import robotmdm.learn.rl.track as track
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    standing = np.zeros((60, 47), np.float32)
    standing[:, 0] = 0.45
    write_dataset(tmp_path / "ds", [Clip(standing, [p], "test", {"clip_id": f"c{k}"}) for k, p in enumerate(PROMPTS)],
                  {})  # fmt: skip
    library = REPO / "checkpoints" / "policy_library.pt"
    if not library.is_file():
        pytest.skip("checkpoints/policy_library.pt is needed")
    tracked, real = [], track.evaluate_tracking
    monkeypatch.setattr(track, "evaluate_tracking", lambda policy, fs, fps, cfg: tracked.append((str(policy), fs))
                        or real(policy, fs, fps, cfg))  # fmt: skip
    bench = load_bench("table3_protocols")
    common = ["--dataset", str(tmp_path / "ds"), "--models", f"tiny={tiny['mdm']}", "--texts",
              tiny["mdm"] + ".texts.npz", "--no-encoder", "--motions", "2", "--gen-seconds", "1", "--gen-steps", "3",
              "--episodes", "4", "--seconds", "1", "--protocols", "first_frame/nominal", "random_frame/nominal",
              "--sim-device", "cpu"]  # fmt: skip
    both = tmp_path / "both.json"
    assert bench.main([*common, "--policies", f"a={POLICY}", f"b={library}", "--out", str(both)]) == 0
    rows = json.loads(both.read_text())["rows"]
    assert set(rows) == {f"tiny {p} @{n}" for p in ("first_frame/nominal", "random_frame/nominal") for n in "ab"}
    assert [p for p, _ in tracked] == [str(POLICY), str(library)] * 2
    for _, fs in tracked[1:]:  # one sampling: every policy and protocol tracks the same motions
        assert all(np.array_equal(f, g) for f, g in zip(fs, tracked[0][1]))
    one = tmp_path / "one.json"
    assert bench.main([*common, "--policy", str(library), "--out", str(one)]) == 0
    alone = json.loads(one.read_text())["rows"]
    assert set(alone) == {"tiny first_frame/nominal", "tiny random_frame/nominal"}
    for proto in ("first_frame/nominal", "random_frame/nominal"):
        assert alone[f"tiny {proto}"] == rows[f"tiny {proto} @b"]
    with pytest.raises(SystemExit):
        bench.main([*common, "--policies", f"a={POLICY}", "--verified", "2", "--out", str(one)])


def test_bench_table3_project_limits_rows(tiny, tmp_path, monkeypatch):
    """``bench/table3_protocols.py --project-limits``: a NAME+limits row tracks the same motions projected onto the
    joint limits, and every row records its joint-limit frames (none for the projected row)."""

    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    standing = np.zeros((60, 47), np.float32)
    standing[:, 0] = 0.45
    write_dataset(tmp_path / "ds", [Clip(standing, [p], "test", {"clip_id": f"c{k}"}) for k, p in enumerate(PROMPTS)],
                  {})  # fmt: skip
    bench = load_bench("table3_protocols")
    out = tmp_path / "t3.json"
    argv = ["--dataset", str(tmp_path / "ds"), "--models", f"tiny={tiny['mdm']}", "--texts", tiny["mdm"] + ".texts.npz",
            "--no-encoder", "--motions", "2", "--project-limits", "--gen-seconds", "1", "--gen-steps", "3",
            "--episodes", "2", "--seconds", "1", "--protocols", "first_frame/nominal", "--sim-device", "cpu",
            "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 0
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {"tiny first_frame/nominal", "tiny+limits first_frame/nominal"}
    assert set(doc["joint_limit_frames_mean"]) == {"tiny", "tiny+limits"}
    assert doc["joint_limit_frames_mean"]["tiny+limits"] == 0.0 and doc["joint_limit_frames_mean"]["tiny"] >= 0.0
    # The sampled rows are tracked and written before the projection starts: a run cut off while projecting (a GPU
    # call's time limit; here the projection raises) keeps them on disk.
    import robotmdm.learn.diffusion.generate as gen

    def cut_off(*_a, **_k):
        raise KeyboardInterrupt

    monkeypatch.setattr(gen, "project_onto_limits_many", cut_off)
    out.unlink()
    with pytest.raises(KeyboardInterrupt):
        bench.main(argv)
    assert set(json.loads(out.read_text())["rows"]) == {"tiny first_frame/nominal"}


def test_bench_table3_realism_range_of_every_split(tiny, tmp_path):
    """Issue 16's range check in ``bench/table3_protocols.py --critic``: generated Realism against the best test clip
    and against the best clip of any split (the data the critic learnt on), each the critic's own value."""

    from robotmdm.learn.rl.critic import load_critic, realism_of_motions
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import load_dataset, write_dataset

    t = np.arange(60) / 30.0
    clips = []
    for k, split in enumerate(["train", "train", "val", "test"]):
        f = np.zeros((60, 47), np.float32)
        f[:, 0] = 0.45
        f[:, 7:27] = 0.1 * k * np.sin(2 * np.pi * t)[:, None]  # joint positions: each clip its own amplitude
        clips.append(Clip(f, [PROMPTS[k % 2]], split, {"clip_id": f"c{k}"}))
    write_dataset(tmp_path / "ds", clips, {})
    bench = load_bench("table3_protocols")
    out = tmp_path / "t3.json"
    argv = ["--dataset", str(tmp_path / "ds"), "--models", f"tiny={tiny['mdm']}", "--texts",
            tiny["mdm"] + ".texts.npz", "--no-encoder", "--motions", "2", "--gen-seconds", "1", "--gen-steps", "3",
            "--episodes", "2", "--seconds", "1", "--protocols", "first_frame/nominal", "--sim-device", "cpu",
            "--critic", str(CRITIC), "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 0
    doc = json.loads(out.read_text())
    ds = load_dataset(tmp_path / "ds")
    r = realism_of_motions(load_critic(str(CRITIC), "cpu"), [c.features for c in ds.clips])
    assert doc["realism_dataset_all"]["max"] == pytest.approx(float(np.nanmax(r)), abs=1e-5)
    assert doc["realism_dataset_all"]["split_of_max"] == ds.clips[int(np.nanargmax(r))].split
    assert doc["realism_dataset_test"]["max"] == pytest.approx(float(r[3]), abs=1e-5)
    assert doc["realism_dataset_all"]["max"] >= doc["realism_dataset_test"]["max"]
    g = doc["realism"]["tiny"]
    assert 0 <= g["fraction_above_best_clip_any_split"] <= g["fraction_above_best_dataset_clip"] <= 1


def test_generate_for_prompts_samples_exactly_the_entries_asked_for(tiny, monkeypatch):
    """No surplus samples: len(prompts) motions in calls of at most MAX_MOTIONS_PER_CALL, each entry its own
    noise (also across calls), reproducible for a seed."""
    import robotmdm.learn.diffusion.generate as gen

    calls, real = [], gen.generate
    monkeypatch.setattr(gen, "generate", lambda ckpt, ps, **kw: calls.append(len(ps)) or real(ckpt, ps, **kw))
    monkeypatch.setattr(gen, "MAX_MOTIONS_PER_CALL", 3)
    prompts = [PROMPTS[0]] * 4 + [PROMPTS[1]]
    kw = dict(steps=3, text_cache=tiny["mdm"] + ".texts.npz")
    ms = gen.generate_for_prompts(tiny["mdm"], prompts, 1.0, 0, **kw)
    assert calls == [3, 2] and [m.meta["prompt"] for m in ms] == prompts
    same_prompt = [m.features for m in ms[:4]]  # entries 0-2 in the first call, entry 3 in the second
    assert all(not np.array_equal(same_prompt[i], same_prompt[j]) for i in range(4) for j in range(i + 1, 4))
    again = gen.generate_for_prompts(tiny["mdm"], prompts, 1.0, 0, **kw)
    assert all(np.array_equal(a.features, b.features) for a, b in zip(ms, again))
