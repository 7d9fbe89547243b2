"""RobotMDM fine-tuning (Eq. 7) on tiny synthetic clips with a hand-made critic whose value is higher
for smaller joint velocities: Realism must rise, L_MDM stay bounded, resume be exact, the CLI work."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

import cli
from robotmdm.learn.checkpoint import read_card, save_checkpoint
from robotmdm.learn.diffusion.finetune import (
    FinetuneConfig,
    critic_gradient_columns,
    data_value_cap,
    finetune,
    finetune_loss,
)
from robotmdm.learn.diffusion.generate import sample_motions
from robotmdm.learn.diffusion.mdm import MDMConfig
from robotmdm.learn.diffusion.scheduler import SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
from robotmdm.learn.diffusion.train_mdm import TrainClip, TrainMDMConfig, load_mdm, train_mdm, training_loss
from robotmdm.learn.rl.critic import MotionCritic, load_critic, realism_per_motion, window_values
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, pad_motions

CAPTIONS = ["a robot waves", "a robot walks forward", "a robot turns left", "a robot squats"]
TINY = MDMConfig(d_model=64, num_layers=2, num_heads=4, ff_dim=128, dropout=0.0, max_frames=90)


def synthetic_clips(n_clips=4, n_frames=(60, 75, 90, 66), seed=0, captions=CAPTIONS) -> list[TrainClip]:
    """Sinusoidal joint motions (frequency rising with the clip index) with consistent velocities."""
    rng = np.random.default_rng(seed)
    clips = []
    for k in range(n_clips):
        n = n_frames[k % len(n_frames)]
        t = np.arange(n) / 30.0
        f = np.zeros((n, FEATURE_DIM), np.float32)
        f[:, 0] = 0.45 + 0.02 * np.sin(2 * np.pi * 0.5 * t)
        phase = rng.uniform(0, 2 * np.pi, 20)
        q = 0.3 * np.sin(2 * np.pi * (0.5 + 0.25 * (k % 4)) * t[:, None] + phase)
        f[:, JOINT_POS] = q
        f[:, JOINT_VEL] = np.gradient(q, 1 / 30.0, axis=0)
        clips.append(TrainClip(f, [captions[k % len(captions)]]))
    return clips


def fake_cache(path, texts, seed=0) -> EmbeddingCache:
    rng = np.random.default_rng(seed)
    texts = list(dict.fromkeys(texts))
    v = rng.normal(size=(len(texts), EMBED_DIM)).astype(np.float32)
    cache = EmbeddingCache(path)
    cache.put(texts, v / np.linalg.norm(v, axis=1, keepdims=True))
    cache.save()
    return cache


def velocity_critic(future_frames: int = 2, scale: float = 1.0) -> MotionCritic:
    """v(m) = 1 - (scale / 20 W) sum_{frames, joints} [elu(qd) + elu(-qd)]: symmetric, convex, maximal at qd = 0.

    elu(x) + elu(-x) = |x| + exp(-|x|) - 1 >= 0, so v is highest for motions whose joints stand still.
    """
    critic = MotionCritic(future_frames, hidden=(2 * 20 * (future_frames + 1),), activation="elu")
    w = critic.window
    lin, out = critic.mlp[0], critic.mlp[2]
    with torch.no_grad():
        lin.weight.zero_()
        lin.bias.zero_()
        k = 0
        for f in range(w):
            for j in range(JOINT_VEL.start, JOINT_VEL.stop):
                lin.weight[k, f * FEATURE_DIM + j] = 1.0
                lin.weight[k + 1, f * FEATURE_DIM + j] = -1.0
                k += 2
        out.weight.fill_(-scale / (20 * w))
        out.bias.fill_(1.0)
    return critic.eval().requires_grad_(False)


def save_critic(path, critic: MotionCritic):
    state = {"model": critic.state_dict(), "arch": critic.arch()}
    return save_checkpoint(path, "motion_critic", state, {"config": {"hand_made": "velocity"}})


def train_base(tmp_path, clips, steps=150, **kw) -> TrainMDMConfig:
    cfg = TrainMDMConfig(
        out=str(tmp_path / "mdm.pt"),
        text_cache=str(tmp_path / "texts.npz"),
        allow_encoder=False,
        minutes=None,
        max_steps=steps,
        batch_size=16,
        lr=2e-3,
        ema_decay=0.9,
        model=TINY,
        diffusion=SchedulerConfig(num_train_timesteps=50),
        **kw,
    )
    train_mdm(cfg, clips=clips)
    return cfg


def ft_config(tmp_path, base: TrainMDMConfig, critic_path, **kw) -> FinetuneConfig:
    d = dict(
        mdm=base.out,
        critic=str(critic_path),
        out=str(tmp_path / "robotmdm.pt"),
        text_cache=base.text_cache,
        allow_encoder=False,
        minutes=None,
        max_steps=40,
        lr=1e-3,
        beta=0.005,
        batch_size=16,
        ema_decay=0.5,
        progress=False,
    )
    d.update(kw)
    return FinetuneConfig(**d)


def mdm_and_finetune(tmp_path, base_steps: int, ft_steps: int):
    """A tiny MDM (``base_steps``) on the synthetic clips, the velocity critic file and its ``ft_steps``-step
    RobotMDM fine-tune, all under ``tmp_path``: (clips, base config, fine-tune config). Shared by the tests of what
    reads both models (slim export, blends, Table 2)."""
    clips = synthetic_clips()
    fake_cache(tmp_path / "texts.npz", CAPTIONS)
    base = train_base(tmp_path, clips, steps=base_steps)
    save_critic(tmp_path / "critic.pt", velocity_critic())
    ft = ft_config(tmp_path, base, tmp_path / "critic.pt", max_steps=ft_steps)
    finetune(ft, clips=clips)
    return clips, base, ft


def tiny_setup(tmp, n_clips: int = 4, steps: int = 150):
    """A tiny MDM trained on ``n_clips`` synthetic clips, a velocity critic file and the caption cache under ``tmp``:
    (tmp, clips, base config)."""
    torch.set_num_threads(1)
    clips = synthetic_clips(n_clips)
    fake_cache(tmp / "texts.npz", CAPTIONS)
    base = train_base(tmp, clips, steps=steps)
    save_critic(tmp / "critic.pt", velocity_critic())
    return tmp, clips, base


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny MDM trained on synthetic clips, a velocity critic file and the caption cache."""
    return tiny_setup(tmp_path_factory.mktemp("ft"))


def _eval_batch(model, clips, table, seed=0):
    x, mask = pad_motions([c.features for c in clips])
    mask_t = torch.from_numpy(mask)
    x = model.normalizer.normalize(torch.from_numpy(x)) * mask_t[..., None]
    g = torch.Generator().manual_seed(seed)
    t = torch.randint(0, 50, (len(clips),), generator=g)
    noise = torch.randn(x.shape, generator=g)
    return x, mask_t, table, t, noise


@torch.no_grad()
def _scores(path, clips, critic, emb):
    """(L_MDM, predicted Realism, generated Realism) of a checkpoint on fixed inputs."""
    model, sched, _ = load_mdm(path)
    x, mask, text, t, noise = _eval_batch(model, clips, emb)
    keep = torch.ones(len(clips), dtype=torch.bool)
    out = training_loss(model, sched, x, text, mask, t=t, noise=noise, keep_cond=keep)
    pred = realism_per_motion(critic, model.normalizer.denormalize(out.x0_pred), mask).mean()
    gen_text = emb.repeat_interleave(2, 0)
    gen = sample_motions(model, sched, gen_text, 60, 2.5, torch.Generator().manual_seed(1), steps=10)
    return float(out.l_mdm), float(pred), float(realism_per_motion(critic, gen).mean())


def _eq7_batch():
    """A tiny random MDM, its scheduler, the velocity critic, a padded batch of the synthetic clips
    (x, mask), text embeddings and a factory of identically seeded generators."""
    from robotmdm.learn.diffusion.mdm import MDM
    from robotmdm.learn.diffusion.scheduler import DiffusionScheduler

    torch.manual_seed(0)
    model = MDM(TINY)
    sched = DiffusionScheduler(SchedulerConfig())
    critic = velocity_critic()
    x, mask = pad_motions([c.features for c in synthetic_clips()])
    emb = torch.randn(4, EMBED_DIM)
    return (
        model,
        sched,
        critic,
        torch.from_numpy(x),
        emb,
        torch.from_numpy(mask),
        lambda: torch.Generator().manual_seed(3),
    )


def test_finetune_loss_is_eq7():
    model, sched, critic, x, emb, mask, g = _eq7_batch()
    res = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g())
    ref = training_loss(model, sched, x, emb, mask, g())
    torch.testing.assert_close(res.l_mdm, ref.l_mdm)
    feats = model.normalizer.denormalize(ref.x0_pred)
    # Hand sum over every valid window (frames t .. t + 2 all valid) of motion b.
    total = 0.0
    for b in range(4):
        n = int(mask[b].sum())
        total += sum(float(critic(feats[b, s : s + 3]).detach()) for s in range(n - 2))
    assert float(res.critic_term.detach()) == pytest.approx(total / 4, rel=1e-5)
    assert float(res.loss.detach()) == pytest.approx(float(ref.l_mdm.detach()) - 0.01 * total / 4, rel=1e-5)
    res.loss.backward()
    assert model.output_proj.weight.grad is not None
    assert all(p.grad is None for p in critic.parameters())


def test_value_cap_bounds_the_critic_term_and_its_gradient():
    """With the cap below every window value, the critic term is cap x (valid windows) / B and sends
    no gradient; with a cap above every value, Eq. 7 is unchanged."""
    model, sched, critic, x, emb, mask, g = _eq7_batch()
    free = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g())
    v, valid = window_values(critic, free.features.detach(), mask)
    low = float(v[valid].min()) - 1.0
    capped = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g(), value_cap=low)
    assert float(capped.critic_term.detach()) == pytest.approx(low * float(valid.sum()) / 4, rel=1e-5)
    torch.testing.assert_close(capped.realism, free.realism)  # the logged Realism is uncapped
    (grad,) = torch.autograd.grad(capped.critic_term, capped.features)
    assert float(grad.abs().max()) == 0.0
    high = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g(), value_cap=float(v.max()) + 1)
    torch.testing.assert_close(high.loss, free.loss)


def test_critic_term_only_at_low_noise():
    """critic_max_step: the term is (1 / B) sum over the motions noised at d < d_max, and the others send it
    no gradient; d_max above every step is Eq. 7 unchanged."""
    model, sched, critic, x, emb, mask, g = _eq7_batch()
    t = torch.tensor([3, 40, 10, 49])
    noise = torch.randn(x.shape, generator=g())
    keep = torch.ones(4, dtype=torch.bool)
    kw = dict(beta=0.01, t=t, noise=noise, keep_cond=keep)
    free = finetune_loss(model, sched, critic, x, emb, mask, **kw)
    v, valid = window_values(critic, free.features.detach(), mask)
    low = finetune_loss(model, sched, critic, x, emb, mask, critic_max_step=25, **kw)
    expected = float(v[[0, 2]].sum()) / 4  # motions 0 and 2 are noised at d < 25
    assert float(low.critic_term.detach()) == pytest.approx(expected, rel=1e-5)
    torch.testing.assert_close(low.l_mdm, free.l_mdm)
    (grad,) = torch.autograd.grad(low.critic_term, low.features)
    assert float(grad[[1, 3]].abs().max()) == 0.0 and float(grad[[0, 2]].abs().max()) > 0.0
    every = finetune_loss(model, sched, critic, x, emb, mask, critic_max_step=50, **kw)
    torch.testing.assert_close(every.loss, free.loss)
    with pytest.raises(InputError, match="critic_max_step_fraction"):
        finetune(FinetuneConfig(mdm="a", critic="b", dataset="c", critic_max_step_fraction=1.5))


def test_value_cap_from_data_is_the_best_training_clip(trained, tmp_path, capsys):
    """--value-cap data caps at the highest Realism of any training clip (checked against the windows
    computed here), records it on the card, and the CLI resolves it the same way."""
    tmp, clips, base = trained
    critic = load_critic(tmp / "critic.pt")
    best = max(float(realism_per_motion(critic, torch.from_numpy(c.features[None]))[0]) for c in clips)
    assert data_value_cap(critic, clips, TINY.max_frames) == pytest.approx(best, abs=1e-5)
    # Truncated to the model's frames: the cap of 30-frame prefixes is that of the prefixes.
    short = max(float(realism_per_motion(critic, torch.from_numpy(c.features[None, :30]))[0]) for c in clips)
    assert data_value_cap(critic, clips, 30) == pytest.approx(short, abs=1e-5)
    cfg = ft_config(tmp_path, base, tmp / "critic.pt", max_steps=2, value_cap="data")
    finetune(cfg, clips=clips)
    assert read_card(cfg.out)["value_cap"] == pytest.approx(best, abs=1e-5)
    # 'data:Q': the Q-quantile of the same per-clip Realism (numpy's linear interpolation).
    per_clip = [float(realism_per_motion(critic, torch.from_numpy(c.features[None]))[0]) for c in clips]
    q_cap = data_value_cap(critic, clips, TINY.max_frames, quantile=0.5)
    assert q_cap == pytest.approx(float(np.quantile(per_clip, 0.5)), abs=1e-5) and q_cap < best
    cfg_q = ft_config(tmp_path / "q", base, tmp / "critic.pt", max_steps=2, value_cap="data:0.5")
    finetune(cfg_q, clips=clips)
    assert read_card(cfg_q.out)["value_cap"] == pytest.approx(q_cap, abs=1e-5)
    for bad in ("best", "data:0", "data:1.5", "data:x", "data:"):
        with pytest.raises(InputError, match="value_cap must be finite, 'data', 'data:Q'"):
            finetune(ft_config(tmp_path, base, tmp / "critic.pt", value_cap=bad), clips=clips)
    data = _write_dataset(tmp_path / "ds", clips)
    out = tmp_path / "cli.pt"
    args = ["finetune", "--mdm", base.out, "--critic", str(tmp / "critic.pt"), "--dataset", str(data)]
    args += ["--out", str(out), "--text-cache", base.text_cache, "--no-encoder", "--max-steps", "1"]
    assert cli.main(args + ["--batch-size", "4", "--value-cap", "data"]) == 0
    train = [c for k, c in enumerate(clips) if k % 4 != 3]  # _write_dataset's train split
    assert read_card(out)["value_cap"] == pytest.approx(data_value_cap(critic, train, TINY.max_frames), abs=1e-5)
    assert cli.main(args + ["--value-cap", "high", "--no-resume"]) == 2
    assert "--value-cap high" in capsys.readouterr().err
    assert cli.main(args + ["--value-cap", "data:2", "--no-resume"]) == 2
    assert "--value-cap data:2: expected 'data:Q' with 0 < Q <= 1" in capsys.readouterr().err


def test_finetune_raises_realism_and_keeps_l_mdm_bounded(trained):
    tmp, clips, base = trained
    critic = load_critic(tmp / "critic.pt")
    cache = EmbeddingCache(base.text_cache)
    emb = torch.from_numpy(np.stack([cache.get(c) for c in CAPTIONS]))
    l0, p0, g0 = _scores(base.out, clips, critic, emb)
    cfg = ft_config(tmp / "run", base, tmp / "critic.pt", max_steps=60)
    res = finetune(cfg, clips=clips)
    assert res["steps"] == 60 and len(res["log"]) == 60
    l1, p1, g1 = _scores(cfg.out, clips, critic, emb)
    assert p1 > p0 + 0.1, (p0, p1)  # predicted motions move more gently
    assert g1 > g0 + 0.1, (g0, g1)  # and so do the generated ones
    # ... while still fitting the data: L_MDM (normalised units, data variance ~1) grows by < 0.05.
    assert l1 < l0 + 0.05, (l0, l1)
    log = res["log"]
    assert np.mean([r["realism"] for r in log[-10:]]) > np.mean([r["realism"] for r in log[:10]])
    card = read_card(cfg.out)
    assert card["kind"] == "mdm" and card["finetuned_from"]["path"] == base.out
    assert card["finetuned_from"]["data_filter"] == read_card(base.out)["data_filter"]  # the start's history travels
    assert card["critic"]["sha256"] and card["steps"] == 60
    assert {"l_mdm", "critic_term", "realism", "loss"} <= set(card["metrics"])
    with open(cfg.out + ".csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 60 and set(rows[0]) >= {"step", "l_mdm", "critic_term", "realism"}


def test_resume_is_exact(trained):
    tmp, clips, base = trained
    a = ft_config(tmp / "a", base, tmp / "critic.pt", max_steps=6, ema_decay=0.9)
    finetune(a, clips=clips)
    b = ft_config(tmp / "b", base, tmp / "critic.pt", max_steps=3, ema_decay=0.9)
    finetune(b, clips=clips)
    b.max_steps = 6
    res = finetune(b, clips=clips)
    assert res["steps"] == 6 and len(res["log"]) == 3
    for use_ema in (False, True):
        ma, _, _ = load_mdm(a.out, use_ema=use_ema)
        mb, _, _ = load_mdm(b.out, use_ema=use_ema)
        for (k, pa), pb in zip(ma.state_dict().items(), mb.state_dict().values()):
            torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=k)
    with open(a.out + ".csv", newline="") as fa, open(b.out + ".csv", newline="") as fb:
        ra, rb = list(csv.DictReader(fa)), list(csv.DictReader(fb))
    assert [r["l_mdm"] for r in ra] == [r["l_mdm"] for r in rb] and len(rb) == 6
    # Another critic refuses to resume.
    save_critic(tmp / "critic2.pt", velocity_critic(scale=2.0))
    b.critic = str(tmp / "critic2.pt")
    b.max_steps = 7
    with pytest.raises(InputError, match="another critic"):
        finetune(b, clips=clips)


def test_critic_gradient_reaches_only_the_chosen_columns():
    """critic_columns='lower': the critic term and the Realism are unchanged, its gradient reaches the root and leg
    columns as before and none of the arm / neck columns (which the velocity critic does read)."""
    from robotmdm.robot.description import load_robot

    model, sched, critic, x, emb, mask, g = _eq7_batch()
    robot = load_robot()
    legs, upper = robot.lower_body_dofs, robot.upper_body_dofs
    keep = critic_gradient_columns("lower")
    assert critic_gradient_columns("all") is None
    assert keep.sum() == JOINT_POS.start + 2 * len(legs) and bool(keep[: JOINT_POS.start].all())
    assert not bool(keep[JOINT_POS.start + upper].any()) and not bool(keep[JOINT_VEL.start + upper].any())

    def grads(mask_cols):
        res = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g(), critic_column_mask=mask_cols)
        (grad,) = torch.autograd.grad(res.critic_term, res.features)
        return res, grad

    free, g_all = grads(None)
    low, g_low = grads(keep)
    torch.testing.assert_close(low.critic_term, free.critic_term)
    torch.testing.assert_close(low.realism, free.realism)
    assert float(g_all[..., JOINT_VEL.start + upper].abs().max()) > 0.0  # the critic reads the arms ...
    assert float(g_low[..., JOINT_VEL.start + upper].abs().max()) == 0.0  # ... but may not move them
    torch.testing.assert_close(g_low[..., JOINT_VEL.start + legs], g_all[..., JOINT_VEL.start + legs])
    with pytest.raises(InputError, match="critic_columns"):
        finetune(FinetuneConfig(mdm="a", critic="b", dataset="c", critic_columns="arms"))


def test_bad_inputs(trained, tmp_path):
    tmp, clips, base = trained
    with pytest.raises(InputError, match="critic"):
        finetune(FinetuneConfig(mdm=base.out, critic="", max_steps=1), clips=clips)
    with pytest.raises(InputError, match="not found"):
        finetune(ft_config(tmp_path, base, tmp_path / "nope.pt", max_steps=1), clips=clips)
    with pytest.raises(InputError, match="beta"):
        finetune(ft_config(tmp_path, base, tmp / "critic.pt", beta=-1.0), clips=clips)
    with pytest.raises(InputError, match="motion_critic"):
        finetune(ft_config(tmp_path, base, base.out, max_steps=1), clips=clips)


def _write_dataset(path, clips, test_every=4):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    rows = [
        Clip(c.features, c.captions, "test" if (k % test_every == test_every - 1) else "train", {}, 30.0)
        for k, c in enumerate(clips)
    ]
    return write_dataset(path, rows, {"name": "tiny"})


def test_cli_finetune_and_generate_end_to_end(trained, tmp_path, capsys):
    tmp, clips, base = trained
    data = _write_dataset(tmp_path / "ds", clips + synthetic_clips(seed=1))
    out = tmp_path / "robotmdm.pt"
    args = ["finetune", "--mdm", base.out, "--critic", str(tmp / "critic.pt"), "--dataset", str(data)]
    args += ["--out", str(out), "--text-cache", base.text_cache, "--no-encoder", "--max-steps", "3"]
    args += ["--batch-size", "4", "--minutes", "1"]
    assert cli.main(args) == 0
    assert "wrote" in capsys.readouterr().out
    assert read_card(out)["steps"] == 3
    code = cli.main(
        ["generate", "--checkpoint", str(out), "--prompt", CAPTIONS[0], "--seconds", "1", "--steps", "5"]
        + ["--out", str(tmp_path / "gen"), "--text-cache", base.text_cache, "--no-encoder"]
    )
    assert code == 0 and len(list((tmp_path / "gen").glob("*.npz"))) == 1
    # A missing critic is one error line with status 2.
    bad = list(args)
    bad[bad.index("--critic") + 1] = str(tmp_path / "missing.pt")
    bad[bad.index("--out") + 1] = str(tmp_path / "other.pt")
    assert cli.main(bad) == 2
    err = capsys.readouterr().err
    assert "not found" in err and len(err.strip().splitlines()) == 1


def test_cli_embed_texts(tmp_path, capsys):
    data = _write_dataset(tmp_path / "ds", synthetic_clips())
    fake_cache(tmp_path / "full.npz", CAPTIONS + ["dance happily", "unused"])
    out = tmp_path / "ship.npz"
    code = cli.main(
        ["embed-texts", "--dataset", str(data), "--prompt", "dance happily", "--cache", str(tmp_path / "full.npz")]
        + ["--out", str(out)]
    )
    assert code == 0
    shipped = EmbeddingCache(out)
    assert len(shipped) == 5 and "dance happily" in shipped and "unused" not in shipped
    assert cli.main(["embed-texts", "--out", str(out)]) == 2


def test_critic_on_the_guided_prediction():
    """critic_guidance = s: the critic term scores x0_u + s (x0_c - x0_u) at the training step's M_d and d;
    L_MDM stays the conditional prediction's; the gradient reaches the denoiser through both passes."""
    model, sched, critic, x, emb, mask, g = _eq7_batch()
    with torch.no_grad():  # a fresh MDM predicts 0 (zero output layer): make x0_c and x0_u differ
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    res = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g(), critic_guidance=2.5)
    ref = training_loss(model, sched, x, emb, mask, g())
    torch.testing.assert_close(res.l_mdm, ref.l_mdm)
    with torch.no_grad():
        guided = model.normalizer.denormalize(model.guided_x0(ref.x_t, ref.t, emb, mask, 2.5))
    v, valid = window_values(critic, guided, mask)
    assert float(res.critic_term.detach()) == pytest.approx(float(v.sum()) / 4, rel=1e-5)
    paper = finetune_loss(model, sched, critic, x, emb, mask, beta=0.01, generator=g())
    assert float((paper.features - res.features).detach().abs().max()) > 1e-2  # another prediction was scored
    (-res.critic_term).backward()
    assert model.null_text.grad is not None and model.null_text.grad.abs().sum() > 0  # the unconditional pass
