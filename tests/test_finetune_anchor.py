"""finetune --anchor-coef: the fine-tune's x_0 prediction held near a frozen teacher MDM's on chosen columns."""

from __future__ import annotations

import copy
import csv

import numpy as np
import pytest
import torch
from test_finetune import TINY, ft_config, synthetic_clips, tiny_setup, velocity_critic

from robotmdm.learn.checkpoint import load_checkpoint, read_card, save_checkpoint
from robotmdm.learn.diffusion.finetune import (
    anchor_column_mask,
    critic_gradient_columns,
    finetune,
    finetune_loss,
    teacher_anchor,
)
from robotmdm.learn.diffusion.mdm import MDM
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
from robotmdm.learn.diffusion.train_mdm import load_mdm, training_loss
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, pad_motions


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return tiny_setup(tmp_path_factory.mktemp("fta"))


def batch():
    x, mask = pad_motions([c.features for c in synthetic_clips()])
    return (
        torch.from_numpy(x),
        torch.from_numpy(mask),
        torch.randn(4, EMBED_DIM, generator=torch.Generator().manual_seed(5)),
    )


def test_anchor_columns():
    upper = anchor_column_mask("upper")
    lower = critic_gradient_columns("lower")
    assert upper.shape == (FEATURE_DIM,) and bool((upper ^ lower).all())  # the two split the columns
    assert bool(anchor_column_mask("all").all())
    with pytest.raises(InputError, match="anchor_columns"):
        anchor_column_mask("arms")


def test_anchor_term_is_the_masked_distance_to_the_teacher():
    """The anchor is sum (x0_pred - q(x_t, t, c))^2 over valid frames and the anchored columns / their count, with the
    teacher at the student's noised input and caption drop; it enters the loss times its coefficient, sends gradient
    only into the anchored columns and none into the teacher."""
    torch.manual_seed(0)
    student, teacher = MDM(TINY), MDM(TINY)  # two different random MDMs (the default normaliser)
    sched = DiffusionScheduler(SchedulerConfig())
    x, mask, emb = batch()
    critic = velocity_critic()
    cols = anchor_column_mask("upper")
    g = lambda: torch.Generator().manual_seed(3)  # noqa: E731
    res = finetune_loss(
        student, sched, critic, x, emb, mask, 0.01, g(), teacher=teacher, anchor_coef=2.0, anchor_columns=cols
    )
    ref = training_loss(student, sched, x, emb, mask, g())
    with torch.no_grad():
        q = teacher.eval()(ref.x_t, ref.t, emb, mask, ref.keep_cond)
    m = mask.float()[..., None]
    want = (((ref.x0_pred - q) ** 2 * m)[..., cols]).sum() / (m.sum() * int(cols.sum()))
    torch.testing.assert_close(res.anchor, want)
    assert float(res.anchor.detach()) > 0
    torch.testing.assert_close(res.loss, res.l_mdm + 2.0 * res.anchor - 0.01 * res.critic_term)
    # Off: zero and the paper's loss.
    off = finetune_loss(student, sched, critic, x, emb, mask, 0.01, g())
    assert float(off.anchor) == 0.0
    torch.testing.assert_close(off.loss, off.l_mdm - 0.01 * off.critic_term)
    # Gradient only through the anchored columns of the prediction; the teacher gets none.
    student.zero_grad()
    out = training_loss(student, sched, x, emb, mask, g())
    a = teacher_anchor(teacher, out.x0_pred, out.x_t, out.t, emb, mask, out.keep_cond, cols)
    (grad,) = torch.autograd.grad(a, out.x0_pred)
    assert float(grad[..., ~cols].abs().max()) == 0.0 and float(grad[..., cols].abs().max()) > 0.0
    assert all(p.grad is None for p in teacher.parameters())


def test_anchor_to_itself_starts_at_zero():
    torch.manual_seed(1)
    student = MDM(TINY).eval()  # no dropout: the same network gives the same prediction
    teacher = copy.deepcopy(student)
    sched = DiffusionScheduler(SchedulerConfig())
    x, mask, emb = batch()
    res = finetune_loss(
        student, sched, velocity_critic(), x, emb, mask, 0.0, torch.Generator().manual_seed(2), teacher=teacher,
        anchor_coef=1.0, anchor_columns=anchor_column_mask("all"),
    )  # fmt: skip
    assert float(res.anchor.detach()) == 0.0


@torch.no_grad()
def upper_shift(path, base_path, clips, emb) -> float:
    """Mean squared distance, over the arm and neck columns, between two checkpoints' x_0 predictions at fixed
    noised inputs (all captions kept)."""
    a, sched, _ = load_mdm(path)
    b, _, _ = load_mdm(base_path)
    x, mask = pad_motions([c.features for c in clips])
    mask_t = torch.from_numpy(mask)
    x = a.normalizer.normalize(torch.from_numpy(x)) * mask_t[..., None]
    g = torch.Generator().manual_seed(0)
    t = torch.randint(0, sched.num_train_timesteps, (len(clips),), generator=g)
    noise = torch.randn(x.shape, generator=g)
    keep = torch.ones(len(clips), dtype=torch.bool)
    pa = training_loss(a, sched, x, emb, mask_t, t=t, noise=noise, keep_cond=keep).x0_pred
    pb = training_loss(b, sched, x, emb, mask_t, t=t, noise=noise, keep_cond=keep).x0_pred
    cols = anchor_column_mask("upper")
    return float(((pa - pb) ** 2)[..., cols][mask_t].mean())


def test_anchor_holds_the_arms_where_the_teacher_has_them(base, tmp_path):
    """A strong critic (it reads every joint velocity, arms included) moves the arms of the fine-tune's predictions;
    the anchor on the upper columns keeps them near the starting MDM. The card and the log record the anchor; a
    resume with another anchor is refused."""
    tmp, clips, b = base
    cache = EmbeddingCache(b.text_cache)
    emb = torch.from_numpy(np.stack([cache.get(c.captions[0]) for c in clips]))
    kw = dict(beta=0.05, max_steps=30)
    free = ft_config(tmp_path, b, tmp / "critic.pt", out=str(tmp_path / "free.pt"), **kw)
    held = ft_config(tmp_path, b, tmp / "critic.pt", out=str(tmp_path / "held.pt"), anchor_coef=20.0, **kw)
    finetune(free, clips=clips)
    finetune(held, clips=clips)
    s_free, s_held = upper_shift(free.out, b.out, clips, emb), upper_shift(held.out, b.out, clips, emb)
    assert s_free > 0 and s_held < 0.5 * s_free, (s_free, s_held)
    card = read_card(held.out)
    assert card["anchor"]["coef"] == 20.0 and card["anchor"]["columns"] == "upper"
    assert card["anchor"]["path"] == b.out and read_card(free.out)["anchor"] is None
    with open(held.out + ".csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 30 and all(float(r["anchor"]) >= 0 for r in rows) and float(rows[-1]["anchor"]) > 0
    # Resuming the anchored run without its anchor (or the free one with an anchor) is refused.
    with pytest.raises(InputError, match="teacher anchor"):
        finetune(ft_config(tmp_path, b, tmp / "critic.pt", out=held.out, beta=0.05, max_steps=31), clips=clips)


def test_bad_anchor_inputs(base, tmp_path):
    tmp, clips, b = base
    with pytest.raises(InputError, match="anchor_coef"):
        finetune(ft_config(tmp_path, b, tmp / "critic.pt", anchor_coef=-1.0), clips=clips)
    with pytest.raises(InputError, match="anchor_coef 0"):
        finetune(ft_config(tmp_path, b, tmp / "critic.pt", anchor=b.out), clips=clips)
    # A teacher with other data statistics: a noised motion would mean another motion to it.
    state, card = load_checkpoint(b.out, "mdm")
    state["ema"]["model"]["normalizer.std"] = state["ema"]["model"]["normalizer.std"] * 2.0
    save_checkpoint(tmp_path / "other.pt", "mdm", state, card)
    cfg = ft_config(tmp_path, b, tmp / "critic.pt", anchor=str(tmp_path / "other.pt"), anchor_coef=1.0)
    with pytest.raises(InputError, match="other.pt: the anchor's normaliser differs"):
        finetune(cfg, clips=clips)
