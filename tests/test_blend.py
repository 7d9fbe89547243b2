"""Weight-space blends of an MDM and its fine-tune (learn/diffusion/blend.py, `robotmdm blend-models`): the end
points are the two models, the midpoint is the mean of their weights, the denoiser's output moves along the line,
and mismatched inputs are refused with one line. Composites (`robotmdm compose-models`, SwitchedMDM): each step goes
to the base or the refiner by its t, and they are refused where a plain MDM is needed."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from test_finetune import TINY, ft_config, mdm_and_finetune, synthetic_clips

import cli
from robotmdm.learn.app.export import export_slim
from robotmdm.learn.checkpoint import load_checkpoint, save_checkpoint
from robotmdm.learn.diffusion.blend import blend_mdm, compose_mdm
from robotmdm.learn.diffusion.finetune import finetune
from robotmdm.learn.diffusion.mdm import SwitchedMDM
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import sha256_file
from robotmdm.robot.motion import feature_columns


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A tiny MDM and a 6-step fine-tune of it against the velocity critic."""
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("blend")
    _, base, ft = mdm_and_finetune(tmp, base_steps=20, ft_steps=6)
    return tmp, base.out, ft.out


def _ema(path):
    return load_checkpoint(path, "mdm")[0]["ema"]["model"]


def _denoise(path):
    model = load_mdm(path)[0]
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 30, model.config.feature_dim, generator=g)
    text = torch.randn(2, model.config.text_dim, generator=g)
    with torch.no_grad():
        return model.guided_x0(x, torch.tensor([3, 17]), text, torch.ones(2, 30, dtype=torch.bool), 2.5)


def test_end_points_and_midpoint(pair, tmp_path):
    _, base, tuned = pair
    w0, w1 = _ema(base), _ema(tuned)
    moved = [k for k in w0 if w0[k].is_floating_point() and not torch.equal(w0[k], w1[k])]
    assert moved, "the fine-tune changed no weight: the test would not see a blend"
    for alpha, ref in ((0.0, w0), (1.0, w1)):
        w = _ema(blend_mdm(base, tuned, alpha, tmp_path / f"b{alpha}.pt"))
        for k in w0:  # float16 storage: within its rounding of the end point
            torch.testing.assert_close(w[k].float(), ref[k].float(), rtol=2e-3, atol=1e-4)
    wm = _ema(blend_mdm(base, tuned, 0.5, tmp_path / "mid.pt"))
    for k in moved:
        torch.testing.assert_close(wm[k].float(), 0.5 * (w0[k].float() + w1[k].float()), rtol=2e-3, atol=1e-4)
    # The normaliser is a buffer: copied bit for bit.
    assert torch.equal(wm["normalizer.std"], w0["normalizer.std"])
    # The denoiser's output at the midpoint lies between the two models' (first order in the weights).
    y0, y1, ym = _denoise(base), _denoise(tuned), _denoise(tmp_path / "mid.pt")
    assert (y1 - y0).abs().max() > 1e-4
    lin = 0.5 * (y0 + y1)
    assert (ym - lin).abs().max() < 0.25 * (y1 - y0).abs().max()


def test_card_records_sources_and_loads_like_any_mdm(pair, tmp_path):
    _, base, tuned = pair
    out = blend_mdm(base, tuned, 0.85, tmp_path / "b.pt")
    _, card = load_checkpoint(out, "mdm")
    assert card["blend"]["alpha"] == 0.85
    assert card["blend"]["base"]["sha256"] == sha256_file(base)
    assert card["blend"]["tuned"]["sha256"] == sha256_file(tuned)
    assert card["blend"]["tuned_card"]["finetuned_from"]["sha256"] == sha256_file(base)  # the recipe travels
    assert card["blend"]["tuned_card"]["config"]["beta"] == 0.005
    assert card["slim"] and card["parameter_dtype"] == "float16"
    model, sched, _ = load_mdm(out)
    assert model.config == TINY and sched.config.num_train_timesteps == 50


def test_refuses_mismatched_inputs(pair, tmp_path):
    _, base, tuned = pair
    with pytest.raises(InputError, match="alpha"):
        blend_mdm(base, tuned, 1.5, tmp_path / "x.pt")
    with pytest.raises(InputError, match="differ from both"):
        blend_mdm(base, tuned, 0.5, tuned)
    state, card = load_checkpoint(tuned, "mdm")
    # Another model configuration.
    other = {**state, "model_config": {**state["model_config"], "dropout": 0.5}}
    save_checkpoint(tmp_path / "other.pt", "mdm", other, {"config": card["config"]})
    with pytest.raises(InputError, match="model_config"):
        blend_mdm(base, tmp_path / "other.pt", 0.5, tmp_path / "x.pt")
    # Same shape, another normalisation: not a fine-tune of the base.
    state["ema"]["model"]["normalizer.std"] = state["ema"]["model"]["normalizer.std"] * 2
    save_checkpoint(tmp_path / "renorm.pt", "mdm", state, {k: card[k] for k in ("config",)})
    with pytest.raises(InputError, match="normalizer.std"):
        blend_mdm(base, tmp_path / "renorm.pt", 0.5, tmp_path / "x.pt")


def test_cli_one_line_errors(pair, tmp_path, capsys):
    _, base, tuned = pair
    assert cli.main(["blend-models", base, tuned, "--alpha", "0.5", "--out", str(tmp_path / "ok.pt")]) == 0
    assert "alpha 0.5" in capsys.readouterr().out
    assert cli.main(["blend-models", base, tuned, "--alpha", "-0.1", "--out", str(tmp_path / "no.pt")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--alpha" in err[0]
    assert cli.main(["blend-models", base, str(tmp_path / "missing.pt"), "--alpha", "0.5", "--out",
                     str(tmp_path / "no.pt")]) != 0  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.pt" in err[0]
    assert not (tmp_path / "no.pt").exists()


def _denoise_at(model, t: list[int]):
    g = torch.Generator().manual_seed(1)
    B = len(t)
    x = torch.randn(B, 30, model.config.feature_dim, generator=g)
    text = torch.randn(B, model.config.text_dim, generator=g)
    with torch.no_grad():
        return model.guided_x0(x, torch.tensor(t), text, torch.ones(B, 30, dtype=torch.bool), 2.5)


def test_composite_routes_each_step_to_its_model(pair, tmp_path):
    _, base, tuned = pair
    out = compose_mdm(base, tuned, 0.2, tmp_path / "sw.pt")  # T = 50: the refiner at t < 10
    sw, sched, card = load_mdm(out)
    assert isinstance(sw, SwitchedMDM) and sw.switch_step == 10
    assert card["composite"]["switch_step"] == 10 and card["composite"]["tuned"]["sha256"] == sha256_file(tuned)
    m0, m1 = load_mdm(base)[0], load_mdm(tuned)[0]
    t = [0, 9, 10, 49]  # a mixed batch: each sample by its own t
    y, y0, y1 = _denoise_at(sw, t), _denoise_at(m0, t), _denoise_at(m1, t)
    assert (y0 - y1).abs().max() > 1e-4, "base and fine-tune agree: the test would not see the routing"
    scale = y0.abs().max()
    for b, step in enumerate(t):  # float16 storage of both parts: within its rounding
        ref = y1[b] if step < 10 else y0[b]
        assert (y[b] - ref).abs().max() < 5e-3 * scale, step
    # Sampling runs through it like any MDM, and differs from the base's chain only through the clean steps.
    from robotmdm.learn.diffusion.generate import sample_motions

    text = torch.randn(2, sw.config.text_dim, generator=torch.Generator().manual_seed(2))
    a = sample_motions(sw, sched, text, 30, generator=torch.Generator().manual_seed(3))
    b = sample_motions(m0, sched, text, 30, generator=torch.Generator().manual_seed(3))
    assert a.shape == b.shape and torch.isfinite(a).all() and not torch.allclose(a, b)


def test_composite_split_by_columns(pair, tmp_path):
    """--columns lower over the whole chain: the fine-tune's prediction on the root and leg columns, the base's on the
    arm and neck columns, at every step; the card and the CLI carry the split."""
    _, base, tuned = pair
    out = compose_mdm(base, tuned, 1.0, tmp_path / "cols.pt", columns="lower")
    sw, _, card = load_mdm(out)
    assert sw.switch_step == 50 and sw.columns == "lower" and card["composite"]["columns"] == "lower"
    lower = torch.from_numpy(feature_columns("lower"))
    m0, m1 = load_mdm(base)[0], load_mdm(tuned)[0]
    t = [0, 25, 49]
    y, y0, y1 = _denoise_at(sw, t), _denoise_at(m0, t), _denoise_at(m1, t)
    assert (y0 - y1)[..., lower].abs().max() > 1e-4 and (y0 - y1)[..., ~lower].abs().max() > 1e-4
    tol = 5e-3 * y0.abs().max()  # float16 storage of both parts
    assert (y - y1)[..., lower].abs().max() < tol and (y - y0)[..., ~lower].abs().max() < tol
    # Below a switch fraction the base predicts every column.
    half = load_mdm(compose_mdm(base, tuned, 0.5, tmp_path / "half.pt", columns="lower"))[0]
    y = _denoise_at(half, [49])
    assert (y - _denoise_at(m0, [49])).abs().max() < tol
    with pytest.raises(InputError, match="--columns"):
        compose_mdm(base, tuned, 1.0, tmp_path / "x.pt", columns="arms")
    args = ["compose-models", base, tuned, "--switch-fraction", "1", "--columns", "upper", "--out"]
    assert cli.main([*args, str(tmp_path / "u.pt")]) == 0
    assert load_mdm(tmp_path / "u.pt")[0].columns == "upper"


def test_composite_with_the_base_by_reference(pair, tmp_path, capsys):
    """--base-by-reference: the base's weights come from its own file (the same predictions as the base itself on the
    base's columns), the file is about half the embedded composite's size, and a moved or changed base is refused."""
    import shutil

    _, base, tuned = pair
    slim_base, slim_tuned = export_slim(base, tmp_path / "mdm.pt"), export_slim(tuned, tmp_path / "ft.pt")
    emb = compose_mdm(slim_base, slim_tuned, 1.0, tmp_path / "emb.pt", columns="lower")
    ref = compose_mdm(slim_base, slim_tuned, 1.0, tmp_path / "ref.pt", columns="lower", base_by_reference=True)
    assert ref.stat().st_size < 0.6 * emb.stat().st_size
    sw, _, card = load_mdm(ref)
    assert card["composite"]["base_by_reference"]
    assert load_checkpoint(ref, "mdm")[0]["base_reference"]["file"] == "mdm.pt"
    t = [0, 25, 49]
    torch.testing.assert_close(_denoise_at(sw, t), _denoise_at(load_mdm(emb)[0], t), rtol=0, atol=0)
    lower = torch.from_numpy(feature_columns("lower"))
    y, y0 = _denoise_at(sw, t), _denoise_at(load_mdm(slim_base)[0], t)
    torch.testing.assert_close(y[..., ~lower], y0[..., ~lower], rtol=0, atol=0)
    # Moved away from its base, or beside a base that changed: one line each, through the CLI too.
    (tmp_path / "away").mkdir()
    shutil.copy(ref, tmp_path / "away" / "ref.pt")
    shutil.copy(str(ref) + ".json", tmp_path / "away" / "ref.pt.json")
    with pytest.raises(InputError, match="is not beside it"):
        load_mdm(tmp_path / "away" / "ref.pt")
    export_slim(tuned, tmp_path / "mdm.pt")  # another model where the base was
    with pytest.raises(InputError, match="has changed since it was composed"):
        load_mdm(ref)
    gen = ["generate", "--checkpoint", str(ref), "--prompt", "a robot waves", "--seconds", "0.5", "--no-encoder"]
    code = cli.main([*gen, "--text-cache", str(tmp_path / "none.npz"), "--out", str(tmp_path / "g")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "has changed since it was composed" in err and len(err.splitlines()) == 1
    args = ["compose-models", base, tuned, "--switch-fraction", "1", "--base-by-reference", "--out"]
    assert cli.main([*args, str(tmp_path / "cli.pt")]) == 0
    assert load_checkpoint(tmp_path / "cli.pt", "mdm")[0]["base_reference"]["sha256"] == sha256_file(base)


def test_composite_refusals(pair, tmp_path):
    _, base, tuned = pair
    with pytest.raises(InputError, match="switch-fraction"):
        compose_mdm(base, tuned, 0.0, tmp_path / "x.pt")
    sw = compose_mdm(base, tuned, 0.5, tmp_path / "sw.pt")
    with pytest.raises(InputError, match="composed checkpoint"):
        blend_mdm(base, sw, 0.5, tmp_path / "x.pt")
    with pytest.raises(InputError, match="composed checkpoint"):
        export_slim(sw, tmp_path / "x.pt")
    assert cli.main(["compose-models", base, tuned, "--switch-fraction", "1.5", "--out", str(tmp_path / "y.pt")]) == 2
    assert cli.main(["compose-models", base, tuned, "--switch-fraction", "0.3", "--out", str(tmp_path / "z.pt")]) == 0
    assert load_mdm(tmp_path / "z.pt")[0].switch_step == 15


def test_finetune_refuses_a_composite(pair, tmp_path):
    tmp, base, tuned = pair
    sw = compose_mdm(base, tuned, 0.2, tmp_path / "sw.pt")
    start = SimpleNamespace(out=str(sw), text_cache=str(tmp / "texts.npz"))  # ft_config reads these two
    cfg = ft_config(tmp_path, start, tmp / "critic.pt", max_steps=1)
    with pytest.raises(InputError, match="composed checkpoint"):
        finetune(cfg, clips=synthetic_clips())


def test_raw_weights_are_refused_where_only_the_ema_is_stored(pair, tmp_path, capsys):
    """--no-ema asks for the raw training weights: a full checkpoint has them (and they differ from its EMA), a slim
    export, blend or composite (the base of --base-by-reference included) holds only the EMA, so one line refuses it
    instead of a KeyError or a silent swap for the EMA."""
    _, base, tuned = pair
    raw = load_mdm(base, use_ema=False)[0].state_dict()
    full = load_checkpoint(base, "mdm")[0]
    assert any(not torch.equal(raw[k], v) for k, v in full["ema"]["model"].items() if v.is_floating_point())
    slim = export_slim(base, tmp_path / "mdm.pt")
    made = [
        slim,
        blend_mdm(base, tuned, 0.5, tmp_path / "b.pt"),
        compose_mdm(base, tuned, 0.5, tmp_path / "c.pt"),
        compose_mdm(slim, export_slim(tuned, tmp_path / "ft.pt"), 0.5, tmp_path / "r.pt", base_by_reference=True),
    ]
    for path in made:
        load_mdm(path)  # the EMA loads
        with pytest.raises(InputError, match="holds only its EMA weights"):
            load_mdm(path, use_ema=False)
    gen = ["generate", "--checkpoint", str(made[-1]), "--prompt", "a robot waves", "--seconds", "0.5", "--no-ema"]
    code = cli.main([*gen, "--no-encoder", "--text-cache", str(tmp_path / "none.npz"), "--out", str(tmp_path / "g")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "--no-ema" in err and len(err.splitlines()) == 1
