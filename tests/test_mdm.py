"""MDM denoiser, training and generation on tiny synthetic clips (no sentence encoder needed:
caption embeddings come from a precomputed cache, as on the GPU machine)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cli
from robotmdm.learn.checkpoint import card_path, read_card
from robotmdm.learn.diffusion.generate import (
    fast_matmul,
    generate,
    joint_limit_violation,
    sample_motions,
    sampling_generator,
    save_motions,
)
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
from robotmdm.learn.diffusion.train_mdm import (
    TrainClip,
    TrainMDMConfig,
    load_mdm,
    lr_factor,
    train_mdm,
    training_loss,
)
from robotmdm.learn.training import EMA
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, Motion


def read_json(path):
    import json

    return json.loads(path.read_text())


CAPTIONS = ["a robot waves", "a robot walks forward", "a robot turns left", "a robot squats"]
PROMPTS = ["a robot waves", "dance happily"]


TINY = MDMConfig(d_model=64, num_layers=2, num_heads=4, ff_dim=128, dropout=0.0, max_frames=90)


def synthetic_clips(n_frames=(60, 75, 90, 66), seed=0) -> list[TrainClip]:
    rng = np.random.default_rng(seed)
    clips = []
    for k, (cap, n) in enumerate(zip(CAPTIONS, n_frames)):
        t = np.arange(n) / 30.0
        f = np.zeros((n, FEATURE_DIM), np.float32)
        f[:, 0] = 0.45 + 0.02 * np.sin(2 * np.pi * 0.5 * t)
        phase = rng.uniform(0, 2 * np.pi, 20)
        q = 0.3 * np.sin(2 * np.pi * (0.5 + 0.25 * k) * t[:, None] + phase)
        f[:, JOINT_POS] = q
        f[:, JOINT_VEL] = np.gradient(q, 1 / 30.0, axis=0)
        clips.append(TrainClip(f, [cap]))
    return clips


def fake_cache(path, texts=CAPTIONS + PROMPTS, seed=0) -> EmbeddingCache:
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(len(texts), EMBED_DIM)).astype(np.float32)
    cache = EmbeddingCache(path)
    cache.put(texts, v / np.linalg.norm(v, axis=1, keepdims=True))
    cache.save()
    return cache


def tiny_config(tmp_path, **kw) -> TrainMDMConfig:
    base = dict(
        out=str(tmp_path / "mdm.pt"),
        text_cache=str(tmp_path / "texts.npz"),
        allow_encoder=False,
        minutes=None,
        max_steps=10,
        batch_size=8,
        lr=1e-3,
        ema_decay=0.99,
        model=TINY,
        diffusion=SchedulerConfig(num_train_timesteps=50),
    )
    base.update(kw)
    return TrainMDMConfig(**base)


def tiny_sampler(tmp_path) -> tuple[TrainMDMConfig, dict]:
    """A tiny MDM trained 2 steps in ``tmp_path`` (caption cache beside it) and the keyword arguments of
    ``generate`` that sample it quickly: 1-s motions, 5 steps, the cache only."""
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=2)
    train_mdm(cfg, clips=synthetic_clips())
    return cfg, dict(seconds=1.0, steps=5, text_cache=cfg.text_cache, allow_encoder=False)


def test_forward_shapes_mask_and_guidance():
    torch.manual_seed(0)
    model = MDM(TINY).eval()
    x = torch.randn(3, 40, FEATURE_DIM)
    mask = torch.ones(3, 40, dtype=torch.bool)
    mask[1, 25:] = False
    c = torch.randn(3, EMBED_DIM)
    t = torch.tensor([0, 10, 49])
    out = model(x, t, c, mask)
    assert out.shape == (3, 40, FEATURE_DIM)
    assert torch.all(out[1, 25:] == 0)
    # Padded frames do not influence the valid ones.
    x2 = x.clone()
    x2[1, 25:] = 100.0
    torch.testing.assert_close(model(x2, t, c, mask)[1, :25], out[1, :25])
    # Guidance: s = 1 is the conditional prediction, s = 0 the unconditional one.
    torch.testing.assert_close(model.guided_x0(x, t, c, mask, 1.0), out)
    uncond = model(x, t, c, mask, keep_cond=torch.zeros(3, dtype=torch.bool))
    torch.testing.assert_close(model.guided_x0(x, t, c, mask, 0.0), uncond, atol=1e-5, rtol=1e-5)
    g = model.guided_x0(x, t, c, mask, 3.0)
    torch.testing.assert_close(g, uncond + 3.0 * (out - uncond), atol=1e-5, rtol=1e-5)


def test_training_loss_masks_padding_and_is_differentiable():
    torch.manual_seed(0)
    model = MDM(TINY)
    sched = DiffusionScheduler(SchedulerConfig())
    x0 = torch.randn(2, 30, FEATURE_DIM)
    mask = torch.ones(2, 30, dtype=torch.bool)
    mask[0, 20:] = False
    x0[0, 20:] = 0
    out = training_loss(
        model, sched, x0, torch.randn(2, EMBED_DIM), mask, torch.Generator().manual_seed(0), velocity_weight=0.5
    )
    assert out.x0_pred.shape == x0.shape and out.l_mdm_per_sample.shape == (2,)
    out.loss.backward()
    assert model.input_proj.weight.grad is not None
    ref = ((x0[0, :20] - out.x0_pred[0, :20]) ** 2).mean()
    torch.testing.assert_close(out.l_mdm_per_sample[0], ref)


def test_ema_tracks_weights():
    net = torch.nn.Linear(2, 2)
    ema = EMA(net, decay=0.5)
    ema.num_updates = 10**6  # past the warm-up: decay 0.5
    with torch.no_grad():
        net.weight.fill_(1.0)
    before = ema.model.weight.clone()
    ema.update(net)
    torch.testing.assert_close(ema.model.weight, 0.5 * before + 0.5)


def test_overfits_tiny_dataset(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    torch.manual_seed(0)
    res = train_mdm(tiny_config(tmp_path, max_steps=300, batch_size=16, lr=2e-3), clips=synthetic_clips())
    first, last = np.mean(res["losses"][:20]), np.mean(res["losses"][-20:])
    assert last < first / 5, (first, last)


def test_checkpoint_round_trip_and_exact_resume(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    clips = synthetic_clips()
    a = tiny_config(tmp_path / "a", max_steps=6, text_cache=str(tmp_path / "texts.npz"))
    train_mdm(a, clips=clips)
    b = tiny_config(tmp_path / "b", max_steps=3, text_cache=str(tmp_path / "texts.npz"))
    train_mdm(b, clips=clips)
    b.max_steps = 6
    res = train_mdm(b, clips=clips)
    assert res["steps"] == 6 and len(res["losses"]) == 3
    ma, _, card = load_mdm(a.out, use_ema=False)
    mb, _, _ = load_mdm(b.out, use_ema=False)
    for (k, pa), pb in zip(ma.state_dict().items(), mb.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=k)
    ea, _, _ = load_mdm(a.out)
    eb, _, _ = load_mdm(b.out)
    torch.testing.assert_close(ea.output_proj.weight, eb.output_proj.weight, rtol=0, atol=0)
    assert card["steps"] == 6 and card["config"]["model"]["d_model"] == 64 and "data_hash" in card
    assert card["metrics"]["loss"] > 0
    # Normalisation statistics travel with the checkpoint.
    assert torch.all(ma.normalizer.std > 0) and not torch.all(ma.normalizer.mean == 0)
    # A different dataset refuses to resume.
    with pytest.raises(InputError, match="other data"):
        train_mdm(b, clips=synthetic_clips(seed=1))


def test_generate_shapes_meta_and_files(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=5)
    train_mdm(cfg, clips=synthetic_clips())
    motions = generate(
        cfg.out, PROMPTS, seconds=2.5, samples=2, seed=3, guidance=2.5, text_cache=cfg.text_cache, allow_encoder=False
    )
    assert len(motions) == 4
    for m in motions:
        assert m.features.shape == (75, FEATURE_DIM) and m.features.dtype == np.float32
        assert np.all(np.isfinite(m.features))
        assert 0.0 <= m.meta["joint_limit_violation"] <= 1.0
    assert [m.meta["prompt"] for m in motions] == [PROMPTS[0]] * 2 + [PROMPTS[1]] * 2
    again = generate(
        cfg.out, PROMPTS, seconds=2.5, samples=2, seed=3, guidance=2.5, text_cache=cfg.text_cache, allow_encoder=False
    )
    np.testing.assert_array_equal(again[3].features, motions[3].features)
    assert not np.allclose(motions[0].features, motions[1].features)
    # The caption index beside the checkpoint: every prompt gets its nearest training captions.
    assert (tmp_path / "mdm.pt.captions.npz").is_file()
    assert motions[0].meta["nearest_captions"][0] == ["a robot waves", pytest.approx(1.0, abs=1e-3)]
    assert motions[0].meta["prompt_known"] and not motions[2].meta["prompt_known"]  # random unit vectors
    paths = save_motions(motions, tmp_path / "gen")
    assert read_json(paths[2].with_suffix(".json"))["prompt"] == PROMPTS[1]
    back = Motion.load(paths[2])
    assert back.texts == [PROMPTS[1]] and back.meta["prompt"] == PROMPTS[1]
    np.testing.assert_allclose(back.features, motions[2].features)
    ddim = generate(
        cfg.out, PROMPTS[:1], seconds=1.0, steps=10, sampler="ddim", text_cache=cfg.text_cache, allow_encoder=False
    )
    assert ddim[0].features.shape == (30, FEATURE_DIM) and ddim[0].meta["steps"] == 10


def test_sampling_generator_and_fast_matmul_stay_on_their_device():
    g = sampling_generator(5, "cpu")
    assert g.device.type == "cpu"
    assert torch.equal(torch.randn(4, generator=g), torch.randn(4, generator=sampling_generator(5, "cpu")))
    before = torch.get_float32_matmul_precision()
    with fast_matmul("cpu"):
        assert torch.get_float32_matmul_precision() == before  # the CPU path changes nothing
    if torch.cuda.is_available():
        assert sampling_generator(5, "cuda").device.type == "cuda"
        with fast_matmul("cuda"):
            assert torch.get_float32_matmul_precision() == "high"
        assert torch.get_float32_matmul_precision() == before


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_generate_on_cuda_is_reproducible(tmp_path):
    """Noise drawn on the card: the same seed gives the same motions on CUDA, and the motions are as
    finite and as long as on the CPU (the draws differ between the devices by design)."""
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=5)
    train_mdm(cfg, clips=synthetic_clips())
    kw = dict(seconds=2.0, samples=3, seed=4, text_cache=cfg.text_cache, allow_encoder=False)
    a = generate(cfg.out, PROMPTS, device="cuda", **kw)
    b = generate(cfg.out, PROMPTS, device="cuda", **kw)
    c = generate(cfg.out, PROMPTS, device="cpu", **kw)
    for x, y, z in zip(a, b, c, strict=True):
        np.testing.assert_allclose(x.features, y.features, rtol=1e-5, atol=1e-5)
        assert x.features.shape == z.features.shape and np.all(np.isfinite(x.features))


def test_generate_bad_inputs(tmp_path):
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=1)
    train_mdm(cfg, clips=synthetic_clips())
    kw = dict(text_cache=cfg.text_cache, allow_encoder=False, seconds=2.0)
    with pytest.raises(InputError, match="empty"):
        generate(cfg.out, ["  "], **kw)
    with pytest.raises(InputError, match="seconds"):
        generate(cfg.out, PROMPTS, **{**kw, "seconds": 20.0})
    with pytest.raises(InputError, match="not in the embedding cache"):
        generate(cfg.out, ["never seen"], **kw)
    with pytest.raises(InputError, match="not found"):
        generate(tmp_path / "missing.pt", PROMPTS, **kw)


def _random_mdm() -> tuple[MDM, DiffusionScheduler]:
    """A random-init tiny MDM in eval mode with a non-trivial normaliser, and the default scheduler (eta 0)."""
    torch.manual_seed(0)
    model = MDM(TINY).eval()
    model.normalizer.mean.normal_()
    model.normalizer.std.uniform_(0.5, 2.0)
    return model, DiffusionScheduler(SchedulerConfig(num_train_timesteps=50))


def test_sample_motions_padded_batch_equals_each_motion_alone():
    model, sched = _random_mdm()
    lengths, n = [40, 17, 33], 40
    emb = torch.randn(3, EMBED_DIM)
    x_T = torch.randn(3, n, FEATURE_DIM)
    # Deterministic DDIM (eta = 0): x_T is the only randomness, so each motion can be re-sampled alone.
    kw = dict(guidance=2.5, steps=4, sampler="ddim")
    batch = sample_motions(model, sched, emb, n, lengths=lengths, x_T=x_T, **kw)
    assert batch.shape == (3, n, FEATURE_DIM)
    for b, n_b in enumerate(lengths):
        alone = sample_motions(model, sched, emb[b : b + 1], n_b, x_T=x_T[b : b + 1, :n_b], **kw)
        torch.testing.assert_close(batch[b, :n_b], alone[0], atol=1e-5, rtol=1e-5)
        assert torch.all(batch[b, n_b:] == 0)
    # Without the mask (all 40 frames valid) the short motions come out different: the check above can fail.
    unmasked = sample_motions(model, sched, emb, n, x_T=x_T, **kw)
    assert (unmasked[1, :17] - batch[1, :17]).abs().max() > 1e-2
    torch.testing.assert_close(unmasked[0], batch[0], atol=1e-5, rtol=1e-5)


def test_sample_motions_lengths_none_keeps_the_random_draws():
    model, sched = _random_mdm()
    emb = torch.randn(2, EMBED_DIM)
    kw = dict(guidance=2.5, steps=3)
    plain = sample_motions(model, sched, emb, 20, generator=torch.Generator().manual_seed(5), **kw)
    full = sample_motions(model, sched, emb, 20, generator=torch.Generator().manual_seed(5), lengths=[20, 20], **kw)
    torch.testing.assert_close(plain, full, rtol=0, atol=0)
    g = torch.Generator().manual_seed(5)
    x_T = torch.randn(2, 20, FEATURE_DIM, generator=g)
    given = sample_motions(model, sched, emb, 20, generator=g, x_T=x_T, **kw)  # x_T is the first draw
    torch.testing.assert_close(plain, given, rtol=0, atol=0)


def test_bf16_sampling_stays_close_to_float32_and_really_runs_in_bf16():
    """sample_motions(bf16=True): the denoiser under bfloat16 autocast, the chain in float32. Same noise, 4 DDIM steps:
    the motions agree to a few percent of their scale, yet differ (autocast was on), and come back as float32."""
    model, sched = _random_mdm()
    emb = torch.randn(3, EMBED_DIM)
    x_T = torch.randn(3, 30, FEATURE_DIM)
    kw = dict(guidance=2.5, steps=4, sampler="ddim", x_T=x_T)
    fp32 = sample_motions(model, sched, emb, 30, **kw)
    bf16 = sample_motions(model, sched, emb, 30, bf16=True, **kw)
    assert bf16.dtype == torch.float32
    rel = ((bf16 - fp32).pow(2).mean() / fp32.pow(2).mean()).sqrt().item()
    assert 0 < rel < 0.03
    again = sample_motions(model, sched, emb, 30, **kw)  # float32 after the bf16 call: autocast did not leak
    torch.testing.assert_close(again, fp32, rtol=0, atol=0)


def test_blocked_attention_matches_fused_attention_with_padding():
    """blocked_attention (the CPU bf16 sampling path) against float32 scaled_dot_product_attention: exact up to
    float32 rounding on float32 inputs, to bfloat16's resolution on bfloat16 ones; padded keys get no weight (changing
    their values changes nothing) for every block size, including one that does not divide the batch."""
    import torch.nn.functional as F

    from robotmdm.learn.diffusion.mdm import blocked_attention

    g = torch.Generator().manual_seed(3)
    q, k, v = (torch.randn(5, 2, 13, 8, generator=g) for _ in range(3))
    attend = torch.ones(5, 1, 1, 13, dtype=torch.bool)
    attend[1, ..., 9:] = False
    attend[4, ..., 2:] = False
    ref = F.scaled_dot_product_attention(q, k, v, attn_mask=attend)
    for chunk in (1, 2, 5, 8):
        torch.testing.assert_close(blocked_attention(q, k, v, attend, chunk=chunk), ref, rtol=1e-5, atol=1e-5)
    v2 = v.clone()
    v2[1, :, 9:] += 100.0
    v2[4, :, 2:] -= 50.0
    torch.testing.assert_close(blocked_attention(q, k, v2, attend), ref, rtol=1e-5, atol=1e-5)
    out = blocked_attention(q.bfloat16(), k.bfloat16(), v.bfloat16(), attend)
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), ref, rtol=0, atol=0.05)
    torch.testing.assert_close(blocked_attention(q, k, v, torch.ones_like(attend)), blocked_attention(q, k, v, None))


def test_mdm_under_cpu_bf16_inference_takes_the_blocked_path():
    """Under CPU bf16 autocast without grad the denoiser's attention is blocked_attention (its prediction equals a
    forward with the fused kernel to bf16 resolution); with grad (training, fine-tuning) it keeps the fused kernel."""
    from unittest import mock

    import robotmdm.learn.diffusion.mdm as mdm_mod

    model, _ = _random_mdm()
    x, t, emb = torch.randn(2, 20, FEATURE_DIM), torch.tensor([3, 7]), torch.randn(2, EMBED_DIM)
    mask = torch.ones(2, 20, dtype=torch.bool)
    mask[1, 15:] = False
    calls = []
    real = mdm_mod.blocked_attention

    def spy(*a, **kw):
        calls.append(1)
        return real(*a, **kw)

    with torch.autocast("cpu", dtype=torch.bfloat16):
        with torch.no_grad(), mock.patch.object(mdm_mod, "blocked_attention", spy):
            blocked = model(x, t, emb, mask).float()
        assert len(calls) == model.config.num_layers
        with mock.patch.object(mdm_mod, "blocked_attention", side_effect=AssertionError):
            fused = model(x, t, emb, mask).float()  # grad enabled: the fused kernel
    scale = fused.pow(2).mean().sqrt()
    assert ((blocked - fused).pow(2).mean().sqrt() / scale).item() < 0.02


def test_sample_motions_bad_lengths():
    model, sched = _random_mdm()
    emb = torch.randn(3, EMBED_DIM)
    with pytest.raises(InputError, match="expected 3 motion lengths"):
        sample_motions(model, sched, emb, 20, steps=2, lengths=[20, 20])
    with pytest.raises(InputError, match=r"lengths must be in \[1, 20\]"):
        sample_motions(model, sched, emb, 20, steps=2, lengths=[20, 0, 5])
    with pytest.raises(InputError, match=r"lengths must be in \[1, 20\]"):
        sample_motions(model, sched, emb, 20, steps=2, lengths=np.array([21, 3, 5]))
    with pytest.raises(InputError, match="integer"):
        sample_motions(model, sched, emb, 20, steps=2, lengths=[20.0, 3.5, 5.0])
    with pytest.raises(InputError, match="x_T"):
        sample_motions(model, sched, emb, 20, steps=2, x_T=torch.randn(3, 19, FEATURE_DIM))


def test_joint_limit_violation():
    rng = np.array([[-1.0, 1.0]] * 20)
    f = np.zeros((4, FEATURE_DIM))
    f[1, 7] = 1.5
    f[3, 26] = -2.0
    assert joint_limit_violation(f, rng) == 0.5


def _tiny_dataset(tmp_path):
    ds = pytest.importorskip("robotmdm.robot.dataset", reason="robot/dataset.py (write_dataset) not available yet")
    clips = []
    for k, c in enumerate(synthetic_clips()):
        clips.append(
            ds.Clip(features=c.features, captions=c.captions, split="train" if k < 3 else "test", meta={}, fps=30.0)
        )
    out = tmp_path / "ds"
    ds.write_dataset(out, clips, {"name": "tiny"})
    return out


TINY_FLAGS = ["--d-model", "64", "--layers", "2", "--heads", "4", "--ff-dim", "128", "--max-frames", "90"]


def test_cli_train_and_generate_end_to_end(tmp_path, capsys):
    data = _tiny_dataset(tmp_path)
    fake_cache(tmp_path / "texts.npz")
    ckpt = tmp_path / "mdm.pt"
    code = cli.main(
        [
            "train-mdm",
            "--dataset",
            str(data),
            "--out",
            str(ckpt),
            "--minutes",
            "0.05",
            "--max-steps",
            "5",
            "--batch-size",
            "4",
            "--text-cache",
            str(tmp_path / "texts.npz"),
            "--no-encoder",
            *TINY_FLAGS,
        ]
    )
    assert code == 0 and ckpt.is_file() and card_path(ckpt).is_file()
    assert read_card(ckpt)["steps"] == 5
    code = cli.main(
        [
            "generate",
            "--checkpoint",
            str(ckpt),
            "--prompt",
            PROMPTS[0],
            "--prompt",
            PROMPTS[1],
            "--seconds",
            "2",
            "--samples",
            "1",
            "--out",
            str(tmp_path / "gen"),
            "--text-cache",
            str(tmp_path / "texts.npz"),
            "--no-encoder",
        ]
    )
    assert code == 0
    files = sorted((tmp_path / "gen").glob("*.npz"))
    assert len(files) == 2 and Motion.load(files[0]).n_frames == 60
    assert Motion.load(files[0]).meta["bf16"] is False
    argv = ["generate", "--checkpoint", str(ckpt), "--prompt", PROMPTS[0], "--seconds", "2", "--bf16"]
    argv += ["--out", str(tmp_path / "gen_bf16"), "--text-cache", str(tmp_path / "texts.npz"), "--no-encoder"]
    assert cli.main(argv) == 0
    half = Motion.load(sorted((tmp_path / "gen_bf16").glob("*.npz"))[0])
    assert half.meta["bf16"] is True and half.n_frames == 60
    assert cli.main(argv + ["--timeline", "0-2: " + PROMPTS[0]]) == 2  # timelines do not take it: one line, status 2
    assert "--bf16: single prompts only" in capsys.readouterr().err


def test_cli_bad_inputs(tmp_path, capsys):
    fake_cache(tmp_path / "texts.npz")
    code = cli.main(
        ["generate", "--checkpoint", str(tmp_path / "nope.pt"), "--prompt", "wave", "--out", str(tmp_path / "gen")]
    )
    err = capsys.readouterr().err
    assert code == 2 and "checkpoint not found" in err and len(err.strip().splitlines()) == 1
    cfg = tiny_config(tmp_path, max_steps=1)
    train_mdm(cfg, clips=synthetic_clips())
    code = cli.main(
        [
            "generate",
            "--checkpoint",
            cfg.out,
            "--prompt",
            "",
            "--out",
            str(tmp_path / "gen"),
            "--text-cache",
            cfg.text_cache,
            "--no-encoder",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "empty" in err and len(err.strip().splitlines()) == 1
    code = cli.main(
        [
            "train-mdm",
            "--dataset",
            str(tmp_path / "no_such_dataset"),
            "--out",
            str(tmp_path / "x.pt"),
            "--max-steps",
            "1",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("model", ["mdm", "robotmdm"])
def test_cli_generate_uses_the_shipped_model(tmp_path, capsys, model):
    fake_cache(tmp_path / "texts.npz")
    args = ["generate", "--model", model, "--prompt", PROMPTS[0], "--seconds", "1", "--steps", "2",
            "--out", str(tmp_path / model), "--text-cache", str(tmp_path / "texts.npz"), "--no-encoder"]  # fmt: skip
    assert cli.main(args) == 0
    files = sorted((tmp_path / model).glob("*.npz"))
    assert len(files) == 1 and Motion.load(files[0]).n_frames == 30
    assert "joint-limit violations" in capsys.readouterr().out


def test_sdpa_encoder_matches_torch_transformer_encoder_and_loads_its_keys():
    """mdm.Encoder (scaled_dot_product_attention) computes what nn.TransformerEncoder (pre-LN, GELU) did,
    key-padding mask included, with the same state-dict keys (old checkpoints load unchanged)."""
    from robotmdm.learn.diffusion.mdm import Encoder

    torch.manual_seed(0)
    layer = torch.nn.TransformerEncoderLayer(64, 4, 128, 0.0, activation="gelu", batch_first=True, norm_first=True)
    old = torch.nn.TransformerEncoder(layer, 2, norm=torch.nn.LayerNorm(64), enable_nested_tensor=False)
    new = Encoder(64, 4, 128, 0.0, 2)
    assert set(old.state_dict()) == set(new.state_dict())
    new.load_state_dict(old.state_dict())
    x = torch.randn(3, 20, 64)
    pad = torch.zeros(3, 20, dtype=torch.bool)
    pad[1, 12:] = True
    for training in (True, False):
        old.train(training)
        new.train(training)
        a, b = old(x, src_key_padding_mask=pad), new(x, src_key_padding_mask=pad)
        torch.testing.assert_close(b[1, :12], a[1, :12], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(b[0], a[0], atol=1e-5, rtol=1e-5)
    # Padded keys have no influence on the valid rows.
    x2 = x.clone()
    x2[1, 12:] = 50.0
    torch.testing.assert_close(new(x2, src_key_padding_mask=pad)[1, :12], b[1, :12])


def test_device_batcher_crops_pads_and_buckets():
    from robotmdm.learn.training import DeviceBatcher

    rng = np.random.default_rng(0)
    lengths = [40, 50, 60, 70, 80, 95, 120, 130]
    clips = [TrainClip(rng.normal(size=(n, FEATURE_DIM)).astype(np.float32), ["c"]) for n in lengths]
    for k, c in enumerate(clips):
        c.features[:, 0] = k  # column 0 tells the clip, column 1 the frame
        c.features[:, 1] = np.arange(c.features.shape[0])
    caption_index = [[2 * k, 2 * k + 1] for k in range(len(clips))]
    b = DeviceBatcher(clips, caption_index, max_frames=90, num_buckets=2, pad_multiple=8)
    assert b.bucket_frames == [72, 90]  # longest cropped clip of each bucket (70; 90), up to a multiple of 8
    g = torch.Generator().manual_seed(0)
    seen_caps = set()
    for bucket in (0, 1):
        x, mask, caps = b.sample(64, g, bucket)
        assert x.shape == (64, b.bucket_frames[bucket], FEATURE_DIM) and mask.shape == x.shape[:2]
        ids = x[:, 0, 0].long()
        assert set(ids.tolist()) <= set(b.bucket_members[bucket].tolist())
        for r in range(64):
            n = min(lengths[ids[r]], 90)
            assert int(mask[r].sum()) == n and bool(mask[r, :n].all())
            frames = x[r, :n, 1]
            assert torch.equal(frames, frames[0] + torch.arange(n, dtype=frames.dtype))  # a contiguous crop
            assert 0 <= frames[0] <= lengths[ids[r]] - n
            assert torch.all(x[r, n:] == 0)
            assert int(caps[r]) in caption_index[ids[r]]
            seen_caps.add(int(caps[r]))
    assert len(seen_caps) == 2 * len(clips)
    # Buckets: p_k = bucket size / N, a function of (seed, step) alone.
    ks = [b.bucket_of(3, s) for s in range(400)]
    assert ks == [b.bucket_of(3, s) for s in range(400)] and 0.4 < np.mean(ks) < 0.6
    a1 = b.sample(8, torch.Generator().manual_seed(5), 1)
    a2 = b.sample(8, torch.Generator().manual_seed(5), 1)
    assert all(torch.equal(p, q) for p, q in zip(a1, a2))


def test_host_path_still_trains(tmp_path):
    """The host path (fast=False, the benchmark's baseline) still trains and reads every loss back."""
    fake_cache(tmp_path / "texts.npz")
    res = train_mdm(tiny_config(tmp_path / "h", max_steps=3, fast=False, text_cache=str(tmp_path / "texts.npz")),
                    clips=synthetic_clips())  # fmt: skip
    assert res["steps"] == 3 and len(res["losses"]) == 3 and np.all(np.isfinite(res["losses"]))


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_fast_path_trains_on_cuda(tmp_path):
    """bf16 autocast, fused AdamW and the device batcher on the card: the loss falls and resume works."""
    fake_cache(tmp_path / "texts.npz")
    cfg = tiny_config(tmp_path, max_steps=200, batch_size=16, lr=2e-3, device="cuda", log_every=7)
    res = train_mdm(cfg, clips=synthetic_clips())
    assert len(res["losses"]) == 200 and np.mean(res["losses"][-20:]) < np.mean(res["losses"][:20]) / 3
    cfg.max_steps = 210
    assert train_mdm(cfg, clips=synthetic_clips())["steps"] == 210
    model, _, _ = load_mdm(cfg.out, "cuda")
    assert next(model.parameters()).device.type == "cuda"


def test_lr_factor_warm_up_and_decay_to_max_steps():
    """lr_factor against the closed forms: warm-up ramp, linear and cosine decay from the run's start to max_steps."""
    lin = TrainMDMConfig(max_steps=110, lr_decay="linear", lr_final_fraction=0.1)
    assert lr_factor(lin, 10, 10) == pytest.approx(1.0)
    assert lr_factor(lin, 60, 10) == pytest.approx(1.0 - 0.9 * 0.5)
    assert lr_factor(lin, 110, 10) == pytest.approx(0.1) and lr_factor(lin, 500, 10) == pytest.approx(0.1)
    cos = TrainMDMConfig(max_steps=110, lr_decay="cosine", lr_final_fraction=0.0, lr_warmup_steps=20)
    assert lr_factor(cos, 10, 10) == pytest.approx(1 / 20)  # warm-up first step
    assert lr_factor(cos, 35, 10) == pytest.approx(0.5 * (1 + np.cos(np.pi * 0.25)))  # warm-up over
    assert lr_factor(cos, 60, 10) == pytest.approx(0.5) and lr_factor(cos, 110, 10) == pytest.approx(0.0)
    assert lr_factor(TrainMDMConfig(max_steps=110, lr_warmup_steps=4), 90, 10) == 1.0  # 'none': warm-up only


def test_lr_decay_run_ends_annealed_and_refuses_bad_settings(tmp_path):
    """A warm-started run with --lr-decay linear ends at the closed-form rate (the optimiser's last lr in the
    checkpoint); a decay without --max-steps, an unknown decay and a fraction outside [0, 1] are one-line errors."""
    from robotmdm.learn.app.export import export_slim
    from robotmdm.learn.checkpoint import load_checkpoint

    fake_cache(tmp_path / "texts.npz")
    clips = synthetic_clips()
    a = tiny_config(tmp_path / "a", max_steps=3, text_cache=str(tmp_path / "texts.npz"))
    train_mdm(a, clips=clips)
    slim = export_slim(a.out, tmp_path / "slim.pt")
    b = tiny_config(tmp_path / "b", max_steps=11, init=str(slim), lr_decay="linear", lr_final_fraction=0.2,
                    text_cache=str(tmp_path / "texts.npz"))  # fmt: skip
    res = train_mdm(b, clips=clips)
    state, card = load_checkpoint(b.out, "mdm")
    last_lr = state["optimizer"]["param_groups"][0]["lr"]
    assert last_lr == pytest.approx(b.lr * (1 - 0.8 * 7 / 8))  # update k = 10 of the run 3 -> 11
    assert res["final_lr"] == pytest.approx(last_lr) and card["metrics"]["final_lr"] == pytest.approx(last_lr)
    for kw, msg in [
        (dict(lr_decay="linear", max_steps=None, minutes=1.0), "give max_steps"),
        (dict(lr_decay="step"), "lr_decay must be one of"),
        (dict(lr_decay="cosine", lr_final_fraction=1.5), "lr_final_fraction must be in"),
    ]:
        with pytest.raises(InputError, match=msg):
            train_mdm(tiny_config(tmp_path / "c", **kw), clips=clips)
    args = cli.build_parser().parse_args(
        ["train-mdm", "--dataset", "d", "--lr-decay", "cosine", "--lr-final-fraction", "0.1"]
    )
    assert (args.lr_decay, args.lr_final_fraction) == ("cosine", 0.1)


def test_preset_flags_and_warm_start_from_a_slim_export(tmp_path):
    """--preset paper gives the paper's shape; --init continues from a slim export's EMA weights (the
    multi-run recipe): step count and lineage carry on, a different shape is refused in one line."""
    from robotmdm.learn.app.export import export_slim

    args = cli.build_parser().parse_args(["train-mdm", "--dataset", "d", "--preset", "paper"])
    c = cli._mdm_config(args)
    assert (c.num_layers, c.d_model, c.ff_dim, c.num_heads) == (8, 512, 1024, 4)
    args = cli.build_parser().parse_args(["train-mdm", "--dataset", "d", "--layers", "2"])
    assert (cli._mdm_config(args).num_layers, cli._mdm_config(args).d_model) == (2, 256)

    fake_cache(tmp_path / "texts.npz")
    clips = synthetic_clips()
    a = tiny_config(tmp_path / "a", max_steps=4, text_cache=str(tmp_path / "texts.npz"))
    train_mdm(a, clips=clips)
    slim = export_slim(a.out, tmp_path / "slim.pt")
    # Zero further steps: the warm-started weights are the slim export's (float16 -> float32).
    b = tiny_config(tmp_path / "b", max_steps=4, init=str(slim), text_cache=str(tmp_path / "texts.npz"))
    assert train_mdm(b, clips=clips)["steps"] == 4
    ea, _, _ = load_mdm(a.out)
    eb, _, card = load_mdm(b.out, use_ema=False)
    torch.testing.assert_close(eb.output_proj.weight, ea.output_proj.weight.half().float(), rtol=0, atol=0)
    assert card["lineage"][-1]["steps"] == 4
    c2 = tiny_config(tmp_path / "c", max_steps=7, init=str(slim), lr_warmup_steps=2,
                     text_cache=str(tmp_path / "texts.npz"))  # fmt: skip
    res = train_mdm(c2, clips=clips)
    assert res["steps"] == 7 and len(res["losses"]) == 3
    wide = tiny_config(tmp_path / "d", max_steps=5, init=str(slim), model=MDMConfig(d_model=32, num_layers=1,
                       num_heads=4, ff_dim=64, max_frames=90), text_cache=str(tmp_path / "texts.npz"))  # fmt: skip
    with pytest.raises(InputError, match="model shape differs"):
        train_mdm(wide, clips=clips)
