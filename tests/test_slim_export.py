"""Slim exports (learn/app/export.py) of MDM, RobotMDM, the evaluator and the critic: smaller, load with the same
loaders, give the same outputs to float16 rounding, and refuse to be resumed."""

from __future__ import annotations

import pytest
import torch
from test_critic import synthetic
from test_finetune import mdm_and_finetune

import cli
from robotmdm.learn.app.export import export_slim
from robotmdm.learn.checkpoint import (
    INT8_MIN_NUMEL,
    dequantize_int8,
    load_checkpoint,
    quantize_int8,
    read_card,
    save_checkpoint,
)
from robotmdm.learn.diffusion.train_mdm import load_mdm, train_mdm
from robotmdm.learn.evaluation.evaluator import EvaluatorConfig, TrainEvaluatorConfig, load_evaluator, train_evaluator
from robotmdm.learn.rl.critic import CriticConfig, load_critic, train_critic
from robotmdm.robot.errors import InputError


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("slim")
    clips, base, ft = mdm_and_finetune(tmp, base_steps=20, ft_steps=4)
    ev = TrainEvaluatorConfig(
        out=str(tmp / "evaluator.pt"), text_cache=base.text_cache, allow_encoder=False, minutes=None, max_steps=4,
        batch_size=8, lr=1e-3, model=EvaluatorConfig(hidden=16, embed_dim=8, max_frames=90),
    )  # fmt: skip
    train_evaluator(ev, clips=clips)
    return tmp, clips, base, ft, ev


def _denoise(model, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(2, 30, model.config.feature_dim, generator=g)
    text = torch.randn(2, model.config.text_dim, generator=g)
    mask = torch.ones(2, 30, dtype=torch.bool)
    with torch.no_grad():
        return model.guided_x0(x, torch.tensor([3, 17]), text, mask, 2.5)


@pytest.mark.parametrize("which", ["mdm", "robotmdm"])
def test_mdm_export_is_smaller_and_matches(trained, which):
    tmp, _, base, ft, _ = trained
    src = base.out if which == "mdm" else ft.out
    dst = tmp / f"{which}_slim.pt"
    export_slim(src, dst)
    assert dst.stat().st_size < 0.5 * (tmp / src.split("/")[-1]).stat().st_size
    full, _, card_full = load_mdm(src)
    slim, sched, card = load_mdm(dst)
    assert card["slim"] and card["parameter_dtype"] == "float16" and card["steps"] == card_full["steps"]
    # The normaliser's statistics are buffers: kept in float32, bit for bit.
    for (name, b_full), (_, b_slim) in zip(full.named_buffers(), slim.named_buffers(), strict=True):
        assert torch.equal(b_full, b_slim), name
    a, b = _denoise(full), _denoise(slim)
    err = (a - b).abs().max() / a.abs().max()
    assert 0 < err < 5e-3  # float16 weights: a small, non-zero difference
    assert sched.config == load_mdm(src)[1].config


def test_evaluator_export_matches(trained):
    tmp, clips, _, _, ev = trained
    dst = tmp / "evaluator_slim.pt"
    export_slim(ev.out, dst, dtype="float32")
    full, _ = load_evaluator(ev.out)
    slim, _ = load_evaluator(dst)
    feats = [c.features for c in clips]
    assert torch.allclose(torch.as_tensor(full.embed_motions(feats)), torch.as_tensor(slim.embed_motions(feats)))


def test_slim_refuses_resume_and_bad_inputs(trained, tmp_path):
    tmp, clips, base, _, ev = trained
    dst = tmp_path / "mdm.pt"
    export_slim(base.out, dst)
    cfg = type(base)(**{**base.__dict__, "out": str(dst), "max_steps": 30})
    with pytest.raises(InputError, match="slim export"):
        train_mdm(cfg, clips=clips)
    with pytest.raises(InputError, match="float16"):
        export_slim(base.out, tmp_path / "x.pt", dtype="int4")
    assert read_card(dst)["exported_from"]["file"] == "mdm.pt"
    save_checkpoint(tmp_path / "policy.pt", "ppo_policy", {"model": {}}, {})
    with pytest.raises(InputError, match="not 'ppo_policy'"):
        export_slim(tmp_path / "policy.pt", tmp_path / "y.pt")


def _small_critic(log_dir, **kw) -> CriticConfig:
    return CriticConfig(future_frames=1, hidden=(32, 32), batch_size=64, num_epochs=2, log_dir=str(log_dir),
                        progress=False, **kw)  # fmt: skip


def test_critic_export_is_smaller_matches_and_refuses_resume(tmp_path):
    """A trained critic (with Adam's moments) exports to about a third of its size; the export loads with
    load_critic and predicts the same returns to float16 rounding (float32: exactly), its normaliser kept bit for
    bit; train-critic refuses to resume from it and warm-starts from it."""
    torch.set_num_threads(1)
    cfg = _small_critic(tmp_path / "run", max_iterations=2)
    full_path = train_critic(cfg, synthetic(8, 16, 1, seed=0)).checkpoint
    windows = synthetic(4, 8, 1, seed=1).windows
    full = load_critic(full_path)
    for dtype, tol in (("float16", 5e-3), ("float32", 0.0)):
        dst = export_slim(full_path, tmp_path / f"critic_{dtype}.pt", dtype=dtype)
        assert dst.stat().st_size < 0.45 * full_path.stat().st_size
        card = read_card(dst)
        assert (
            card["slim"]
            and card["parameter_dtype"] == dtype
            and card["iterations"] == read_card(full_path)["iterations"]
        )
        slim = load_critic(dst)
        for (name, b_full), (_, b_slim) in zip(full.named_buffers(), slim.named_buffers(), strict=True):
            assert torch.equal(b_full, b_slim), name
        with torch.no_grad():
            a, b = full(windows), slim(windows)
        err = float((a - b).abs().max() / a.abs().max())
        assert err <= tol and (dtype == "float32" or err > 0), (dtype, err)
    with pytest.raises(InputError, match="slim export"):
        train_critic(_small_critic(tmp_path / "run", max_iterations=4), synthetic(8, 16, 1, seed=0), resume=dst)
    warm = train_critic(_small_critic(tmp_path / "warm", max_iterations=1, init=str(dst)), synthetic(8, 16, 1, seed=0))
    assert warm.checkpoint.is_file() and card["exported_from"]["file"] == full_path.name


def test_cli_export_model(trained, tmp_path, capsys):
    _, _, base, _, _ = trained
    out = tmp_path / "m.pt"
    assert cli.main(["export-model", base.out, "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out and out.is_file()
    # train-mdm's caption index travels with the export (generate's nearest-caption report reads it).
    assert (tmp_path / "m.pt.captions.npz").read_bytes() == open(base.out + ".captions.npz", "rb").read()
    assert cli.main(["export-model", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
    assert "missing.pt" in capsys.readouterr().err


def test_int8_rows_round_to_half_a_step_and_small_tensors_stay_float16():
    g = torch.Generator().manual_seed(0)
    w = {
        "big": torch.randn(64, 48, generator=g) * torch.logspace(-3, 1, 64)[:, None],  # rows of very different range
        "conv": torch.randn(16, 8, 12, generator=g),
        "small": torch.randn(8, 8, generator=g),
        "bias": torch.randn(64, generator=g),
        "buffer": torch.randn(64, 48, generator=g),
        "zero": torch.zeros(32, 40),
    }
    q, scales = quantize_int8(w, {"big", "conv", "small", "bias", "zero"})
    assert set(scales) == {"big", "conv", "zero"} and 8 * 8 < INT8_MIN_NUMEL
    assert q["big"].dtype == torch.int8 and q["small"].dtype == torch.float16 and q["bias"].dtype == torch.float16
    assert torch.equal(q["buffer"], w["buffer"])  # not a parameter: untouched
    back = dequantize_int8(q, scales)
    for k in ("big", "conv"):
        rows = w[k].reshape(w[k].shape[0], -1)
        err = (back[k] - w[k]).reshape_as(rows).abs()
        step = rows.abs().amax(1) / 127
        assert torch.all(err <= step[:, None] / 2 + 1e-7 * rows.abs().amax(1)[:, None])
        assert torch.all(err.amax(1) > 0)  # rounding happened in every row
        assert int(q[k].abs().max()) == 127  # each row's largest element maps to +-127
    assert torch.equal(back["zero"], w["zero"])


def test_int8_export_loads_with_the_same_loaders(trained, tmp_path):
    tmp, clips, base, _, ev = trained
    fp16, int8 = tmp_path / "mdm16.pt", tmp_path / "mdm8.pt"
    export_slim(base.out, fp16)
    export_slim(base.out, int8, dtype="int8")
    state, card = load_checkpoint(int8, "mdm")
    assert card["parameter_dtype"] == "int8" and state["int8_scales"]
    weights = state["ema"]["model"]
    assert not any(v.dtype == torch.int8 for v in weights.values())
    assert all(weights[k].dtype == torch.float32 for k in state["int8_scales"])
    assert int8.stat().st_size < 0.8 * fp16.stat().st_size
    a, b = _denoise(load_mdm(fp16)[0]), _denoise(load_mdm(int8)[0])
    err = (a - b).abs().max() / a.abs().max()
    assert 0 < err < 5e-2
    # A resumed or fine-tuned run starting from it is refused as from any slim export.
    cfg = type(base)(**{**base.__dict__, "out": str(int8), "max_steps": 30})
    with pytest.raises(InputError, match="slim export"):
        train_mdm(cfg, clips=clips)
    ev8 = tmp_path / "ev8.pt"
    export_slim(ev.out, ev8, dtype="int8")
    feats = [c.features for c in clips]
    e_full, e8 = load_evaluator(ev.out)[0].embed_motions(feats), load_evaluator(ev8)[0].embed_motions(feats)
    cos = (e_full * e8).sum(1) / (torch.as_tensor(e_full).norm(dim=1) * torch.as_tensor(e8).norm(dim=1)).numpy()
    assert cos.min() > 0.99
