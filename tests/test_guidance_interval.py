"""Guidance in a limited interval (generate --guidance-interval): which steps are guided, bit-identity with the
plain sampler where the interval is the whole chain, agreement with a reverse loop written out by hand, the
timeline sampler's agreement with the plain one, and the clear refusal of a bad interval."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import load_bench
from test_mdm import PROMPTS, TINY, fake_cache, synthetic_clips, tiny_config, tiny_sampler

import cli
from robotmdm.learn.diffusion.generate import generate, sample_motions
from robotmdm.learn.diffusion.mdm import MDM
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig, check_guidance_interval, guidance_at
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM
from robotmdm.learn.diffusion.train_mdm import train_mdm
from robotmdm.robot.errors import InputError


def random_model() -> tuple[MDM, DiffusionScheduler]:
    torch.manual_seed(1)
    model = MDM(TINY).eval()
    model.normalizer.std.uniform_(0.5, 2.0)
    return model, DiffusionScheduler(SchedulerConfig(num_train_timesteps=50))


def test_guidance_at_applies_the_scale_inside_the_interval_only():
    T = 50
    assert [guidance_at(t, T, 2.5, None) for t in range(T)] == [2.5] * T
    # u = (t + 1) / T in (0.2, 0.5]: t = 10 .. 24 (u = 0.22 .. 0.50); t = 9 has u = 0.2, outside.
    got = [guidance_at(t, T, 3.0, (0.2, 0.5)) for t in range(T)]
    assert got == [1.0] * 10 + [3.0] * 15 + [1.0] * 25
    assert [guidance_at(t, T, 3.0, (0.0, 1.0)) for t in range(T)] == [3.0] * T


def test_check_guidance_interval():
    assert check_guidance_interval(None) is None
    assert check_guidance_interval([0, 0.5]) == (0.0, 0.5)
    for bad in ([0.5, 0.5], [0.6, 0.2], [-0.1, 0.5], [0.2, 1.5], [0.1], [0.0, float("nan")]):
        with pytest.raises(InputError, match="0 <= LO < HI <= 1"):
            check_guidance_interval(bad, "--guidance-interval")


def test_whole_interval_is_the_plain_sampler_and_a_part_matches_a_hand_written_loop():
    model, sched = random_model()
    emb = torch.randn(3, EMBED_DIM)
    kw = dict(steps=10, lengths=[20, 14, 9])

    def run(**extra):
        return sample_motions(model, sched, emb, 20, 2.5, torch.Generator().manual_seed(3), **kw, **extra)

    plain = run()
    torch.testing.assert_close(run(guidance_interval=(0.0, 1.0)), plain, rtol=0, atol=0)
    part = run(guidance_interval=(0.3, 0.7))
    assert (part - plain).abs().max() > 1e-3  # the interval changes the motions: the check below can fail
    # Reference: the reverse chain with the guided x0 only at the steps whose (t + 1) / T is in (0.3, 0.7].
    g = torch.Generator().manual_seed(3)
    mask = torch.arange(20)[None, :] < torch.tensor(kw["lengths"])[:, None]
    sched.set_timesteps(10)
    x = torch.randn(3, 20, model.config.feature_dim, generator=g)
    guided = []
    for t in sched.timesteps.tolist():
        tt = torch.full((3,), t, dtype=torch.long)
        x0_c = model(x, tt, emb, mask)
        x0_u = model(x, tt, emb, mask, torch.zeros(3, dtype=torch.bool))
        inside = 0.3 < (t + 1) / 50 <= 0.7
        guided.append(inside)
        x0 = x0_u + 2.5 * (x0_c - x0_u) if inside else x0_c
        x = sched.step(x0, t, x, generator=g)
    assert 0 < sum(guided) < len(guided)
    ref = torch.where(mask[..., None], model.normalizer.denormalize(x), 0.0)
    torch.testing.assert_close(part, ref, atol=1e-5, rtol=1e-5)
    with pytest.raises(InputError, match="guidance_interval"):
        run(guidance_interval=(0.7, 0.3))


def test_generate_records_the_interval_and_the_cli_refuses_a_bad_one(tmp_path, capsys):
    cfg, kw = tiny_sampler(tmp_path)
    inter = generate(cfg.out, PROMPTS[:1], guidance_interval=[0.2, 0.6], **kw)[0]
    assert inter.meta["guidance_interval"] == [0.2, 0.6]
    assert generate(cfg.out, PROMPTS[:1], **kw)[0].meta["guidance_interval"] is None
    gen = str(tmp_path / "gen")
    base = ["generate", "--checkpoint", cfg.out, "--prompt", PROMPTS[0], "--seconds", "1", "--steps", "5",
            "--no-encoder", "--text-cache", cfg.text_cache, "--no-plant-feet", "--out", gen]  # fmt: skip
    assert cli.main([*base, "--guidance-interval", "0.2", "0.6"]) == 0
    out = capsys.readouterr().out
    assert "wrote" in out
    saved = sorted((tmp_path / "gen").glob("*.npz"))
    assert len(saved) == 1
    np.testing.assert_allclose(np.load(saved[0])["features"], inter.features, atol=1e-6)
    for bad in (["0.6", "0.2"], ["0.2", "2"]):
        code = cli.main([*base, "--guidance-interval", *bad])
        err = capsys.readouterr().err
        assert code == 2 and "--guidance-interval" in err and len(err.strip().splitlines()) == 1
    # A one-segment timeline of the same prompt is the same motion (one window: the plain sampler), interval too.
    tl = str(tmp_path / "tl")
    timeline = ["--timeline", f"0-1: {PROMPTS[0]}", "--out", tl]
    assert cli.main([*base, "--guidance-interval", "0.2", "0.6", *timeline]) == 0
    capsys.readouterr()
    (saved_tl,) = sorted((tmp_path / "tl").glob("*.npz"))
    np.testing.assert_allclose(np.load(saved_tl)["features"], inter.features, atol=1e-5)
    assert json.loads(saved_tl.with_suffix(".json").read_text())["guidance_interval"] == [0.2, 0.6]


def test_model_card_recommendation_is_the_default_and_an_argument_overrides_it(tmp_path, capsys):
    from robotmdm.learn.checkpoint import load_checkpoint, read_card
    from robotmdm.learn.diffusion.generate import card_guidance_interval, recommend_sampling

    cfg, kw = tiny_sampler(tmp_path)
    plain = generate(cfg.out, PROMPTS[:1], **kw)[0]
    inter = generate(cfg.out, PROMPTS[:1], guidance_interval=[0.5, 1.0], **kw)[0]
    assert plain.meta["guidance_interval_from"] == "default" and inter.meta["guidance_interval_from"] == "argument"
    assert cli.main(["recommend-sampling", cfg.out, "--guidance-interval", "0.5", "1", "--measured", "test"]) == 0
    assert "(0.5, 1]" in capsys.readouterr().out
    card = read_card(cfg.out)
    assert card["sampling"] == {"guidance_interval": [0.5, 1.0], "measured": "test"}
    load_checkpoint(cfg.out, "mdm")  # the checkpoint and its hash are untouched: it still verifies
    rec = generate(cfg.out, PROMPTS[:1], **kw)[0]
    assert rec.meta["guidance_interval"] == [0.5, 1.0] and rec.meta["guidance_interval_from"] == "model card"
    np.testing.assert_array_equal(rec.features, inter.features)
    every = generate(cfg.out, PROMPTS[:1], guidance_interval=[0, 1], **kw)[0]  # the argument wins: every step
    np.testing.assert_array_equal(every.features, plain.features)
    assert every.meta["guidance_interval_from"] == "argument"
    recommend_sampling(cfg.out, clear=True)
    assert card_guidance_interval(read_card(cfg.out)) is None
    np.testing.assert_array_equal(generate(cfg.out, PROMPTS[:1], **kw)[0].features, plain.features)
    # Refusals, one line each: no setting, both, a critic's card, a missing file, a broken recommendation.
    (tmp_path / "x.pt").write_bytes(b"")
    (tmp_path / "x.pt.json").write_text('{"kind": "critic"}')
    for argv, msg in [
        ([cfg.out], "give --guidance-interval LO HI, --project-limits / --no-project-limits, or --clear"),
        ([cfg.out, "--clear", "--guidance-interval", "0.5", "1"], "--clear removes every setting; give it alone"),
        ([cfg.out, "--clear", "--no-project-limits"], "--clear removes every setting; give it alone"),
        ([str(tmp_path / "x.pt"), "--clear"], "expected an MDM or RobotMDM"),
        ([str(tmp_path / "none.pt"), "--clear"], "checkpoint not found"),
    ]:
        assert cli.main(["recommend-sampling", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, err
    card["sampling"] = {"guidance_interval": [0.9, 0.1]}
    Path(cfg.out + ".json").write_text(json.dumps(card))
    with pytest.raises(InputError, match="model card 'sampling'"):
        generate(cfg.out, PROMPTS[:1], **kw)


EVALUATOR = Path(__file__).resolve().parents[1] / "checkpoints" / "evaluator.pt"


def _bench():
    return load_bench("guidance_interval")


def test_bench_parse_setting():
    bench = _bench()
    assert bench.parse_setting("2.5") == (2.5, None)
    assert bench.parse_setting("3@0.5:1") == (3.0, (0.5, 1.0))
    for bad in ("x", "2.5@0.5", "2.5@0.8:0.2", "inf"):
        with pytest.raises(InputError, match="--settings"):
            bench.parse_setting(bad)


@pytest.mark.skipif(not EVALUATOR.is_file(), reason="shipped checkpoints/evaluator.pt is needed")
def test_bench_rows_resume_and_the_whole_interval_equals_the_plain_setting(tmp_path, capsys):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=2)
    train_mdm(cfg, clips=synthetic_clips())
    clips = [c for seed in range(9) for c in synthetic_clips(seed=seed)]  # 36 clips, 4 captions
    rows = [Clip(c.features[:45], c.captions, "test", {"clip_id": f"t{k}"}, 30.0) for k, c in enumerate(clips)]
    write_dataset(tmp_path / "ds", rows, {"name": "guidance_interval"})
    out = tmp_path / "gi.json"
    args = ["--dataset", str(tmp_path / "ds"), "--text-cache", cfg.text_cache, "--models", f"tiny={cfg.out}",
            "--evaluator", str(EVALUATOR), "--max-motions", "32", "--out", str(out)]  # fmt: skip
    bench = _bench()
    assert bench.main([*args, "--settings", "2.5", "2.5@0:1"]) == 0
    doc = json.loads(out.read_text())
    a, b = doc["rows"]["tiny 2.5"], doc["rows"]["tiny 2.5@0:1"]
    assert a["guided_steps"] == b["guided_steps"] == a["steps"] == 50
    for k in ("r_precision_top3", "fid", "multimodal_dist", "diversity"):
        assert a[k] == b[k]
    assert bench.main([*args, "--settings", "2.5", "2.5@0.5:1"]) == 0  # resumes: only the new row is sampled
    again = json.loads(out.read_text())["rows"]
    assert again["tiny 2.5"]["sample_s"] == a["sample_s"] and again["tiny 2.5@0.5:1"]["guided_steps"] == 25
    assert again["tiny 2.5@0.5:1"]["fid"] != a["fid"]
    printed = capsys.readouterr().out
    assert "tiny        2.5@0.5:1" in printed
    # --project-limits: the rows without their projected twin are sampled again, the rest skipped; the twin scores the
    # same samples projected (no joint-limit frame left).
    assert bench.main([*args, "--settings", "2.5", "--project-limits"]) == 0
    rows = json.loads(out.read_text())["rows"]
    raw, lim = rows["tiny 2.5"], rows["tiny 2.5+limits"]
    assert lim["projected"] and not raw["projected"] and lim["joint_limit_frames_mean"] == 0.0
    assert raw["fid"] == a["fid"] and lim["sample_s"] == raw["sample_s"] and "tiny 2.5@0.5:1+limits" not in rows
