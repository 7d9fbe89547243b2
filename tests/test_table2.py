"""Table 2 (Dataset / MDM / PhysDiff / RobotMDM) and the PhysDiff sampler on a tiny CPU configuration:
tiny MDM, tiny fine-tuned RobotMDM, tiny evaluator and a hand-made velocity critic, R = 2."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from test_finetune import (
    CAPTIONS,
    fake_cache,
    ft_config,
    save_critic,
    synthetic_clips,
    train_base,
    velocity_critic,
)

import cli
from robotmdm.learn.critic import load_critic, realism_per_motion
from robotmdm.learn.evaluator import EvaluatorConfig, TrainEvaluatorConfig, train_evaluator
from robotmdm.learn.finetune import finetune
from robotmdm.learn.generate import sample_motions
from robotmdm.learn.physdiff import sample_physdiff
from robotmdm.learn.table2 import COLUMNS, NOT_RUN, EvalClip, Table2Config, evaluate_table2
from robotmdm.learn.train_mdm import load_mdm
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_VEL


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("t2")
    clips = synthetic_clips()
    fake_cache(tmp / "texts.npz", CAPTIONS)
    base = train_base(tmp, clips, steps=60)
    save_critic(tmp / "critic.pt", velocity_critic())
    ft = ft_config(tmp, base, tmp / "critic.pt", max_steps=10)
    finetune(ft, clips=clips)
    ev = TrainEvaluatorConfig(
        out=str(tmp / "evaluator.pt"),
        text_cache=base.text_cache,
        allow_encoder=False,
        minutes=None,
        max_steps=10,
        batch_size=8,
        lr=1e-3,
        model=EvaluatorConfig(hidden=16, embed_dim=8, max_frames=90),
    )
    train_evaluator(ev, clips=clips)
    test = [EvalClip(c.features, c.captions) for c in synthetic_clips(34, n_frames=(30, 36), seed=2)]
    return tmp, base, ft, ev, test


def _config(tmp, base, ft, ev, **kw) -> Table2Config:
    d = dict(
        mdm=base.out,
        robotmdm=ft.out,
        critic=str(tmp / "critic.pt"),
        evaluator=ev.out,
        out=str(tmp / "table2"),
        text_cache=base.text_cache,
        allow_encoder=False,
        replications=2,
        mm_texts=2,
        mm_generations=10,
        steps=5,
        batch_size=64,
        progress=False,
    )
    d.update(kw)
    return Table2Config(**d)


def _still(features: np.ndarray) -> np.ndarray:
    """Stand-in projection: the 'simulated' motion keeps the poses but its joints never move."""
    out = np.array(features, copy=True)
    out[..., JOINT_VEL] = 0.0
    return out


def test_table2_without_policy_marks_physdiff_not_run(models):
    tmp, base, ft, ev, test = models
    res = evaluate_table2(_config(tmp, base, ft, ev), clips=test)
    json_path, md_path = res["paths"]
    doc = json.loads(json_path.read_text())
    assert list(doc["rows"]) == ["Dataset", "MDM", "PhysDiff", "RobotMDM"]
    assert doc["rows"]["PhysDiff"] == NOT_RUN and "no tracking policy" in doc["note"]
    for name in ("MDM", "RobotMDM"):
        for k in COLUMNS:
            cell = doc["rows"][name][k]
            assert np.isfinite(cell["mean"]) and cell["ci95"] >= 0, (name, k)
    ds = doc["rows"]["Dataset"]
    assert ds["fid"]["mean"] == pytest.approx(0.0, abs=1e-6) and ds["multimodality"] is None
    assert 0.0 <= ds["r_precision_top3"]["mean"] <= 1.0
    assert doc["details"]["MDM"]["r_precision_top1"]["mean"] <= doc["rows"]["MDM"]["r_precision_top3"]["mean"]
    md = md_path.read_text()
    assert "| PhysDiff | not run" in md and "| RobotMDM |" in md and "±" in md
    figures = pytest.importorskip("robotmdm.render.figures", reason="render/figures.py not available")
    assert "RobotMDM" in figures.table2_markdown(json_path)  # the shared JSON schema


def test_table2_with_stand_in_projection(models):
    tmp, base, ft, ev, test = models
    calls = []

    def project(x):
        calls.append(x.shape)
        return _still(x)

    res = evaluate_table2(
        _config(tmp, base, ft, ev, out=str(tmp / "t2b"), replications=1, physdiff_timestep=12),
        clips=test,
        projection=project,
    )
    assert res["rows"]["PhysDiff"] != NOT_RUN and calls
    assert all(s[-1] == FEATURE_DIM for s in calls)
    assert np.isfinite(res["rows"]["PhysDiff"]["realism"]["mean"])


def test_table2_bad_inputs(models):
    tmp, base, ft, ev, test = models
    with pytest.raises(InputError, match="R-precision needs at least 32"):
        evaluate_table2(_config(tmp, base, ft, ev), clips=test[:10])
    with pytest.raises(InputError, match="replications"):
        evaluate_table2(_config(tmp, base, ft, ev, replications=0), clips=test)
    with pytest.raises(InputError, match="evaluator"):
        evaluate_table2(_config(tmp, base, ft, ev, evaluator=""), clips=test)


def test_physdiff_sampler(models):
    tmp, base, *_ = models
    model, sched, _ = load_mdm(base.out)
    emb = torch.randn(3, 384)
    a = sample_motions(model, sched, emb, 30, 2.5, torch.Generator().manual_seed(4), steps=5)
    b = sample_physdiff(model, sched, emb, 30, _still, (), 2.5, torch.Generator().manual_seed(4), steps=5)
    torch.testing.assert_close(a, b, rtol=0, atol=0)  # no projection: plain MDM sampling
    calls = []

    def project(x):
        calls.append(x.copy())
        return _still(x)

    c = sample_physdiff(model, sched, emb, 30, project, (0,), 2.5, torch.Generator().manual_seed(4), steps=5)
    assert len(calls) == 1 and calls[0].shape == (3, 30, FEATURE_DIM)
    # Projecting at the last step returns the projected motion itself.
    torch.testing.assert_close(c[..., JOINT_VEL], torch.zeros_like(c[..., JOINT_VEL]), atol=1e-5, rtol=0)
    critic = load_critic(tmp / "critic.pt")
    d = sample_physdiff(model, sched, emb, 30, _still, (12,), 2.5, torch.Generator().manual_seed(4), steps=5)
    assert float(realism_per_motion(critic, d).mean()) > float(realism_per_motion(critic, a).mean())
    with pytest.raises(InputError, match="not in the sampling schedule"):
        sample_physdiff(model, sched, emb, 30, _still, (7,), steps=5)
    with pytest.raises(InputError, match="shape"):
        sample_physdiff(model, sched, emb, 30, lambda x: x[:, :10], (0,), steps=5)


def test_physdiff_with_real_simulator(models):
    track = pytest.importorskip("robotmdm.learn.track", reason="learn/track.py (simulate_tracking) not available")
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.physdiff import policy_projection
    from robotmdm.learn.ppo.networks import ActorCritic, PolicyConfig

    tmp, base, *_ = models
    torch.manual_seed(0)
    # A random-init policy: it tracks badly, but the projection's plumbing is what is tested here.
    ac = ActorCritic(TrackingConfig().obs_dim, 20, PolicyConfig(actor_hidden=(16,), critic_hidden=(16,))).eval()
    project = policy_projection(ac, 30.0, track.TrackConfig(device="cpu", randomize=False))
    model, sched, _ = load_mdm(base.out)
    out = sample_physdiff(
        model, sched, torch.randn(2, 384), 20, project, (0,), 2.5, torch.Generator().manual_seed(0), steps=5
    )
    assert out.shape == (2, 20, FEATURE_DIM) and torch.isfinite(out).all()
    plain = sample_motions(model, sched, torch.randn(2, 384), 20, 2.5, torch.Generator().manual_seed(0), steps=5)
    assert not torch.allclose(out, plain)  # the simulated motion replaced the prediction


def test_cli_evaluate_table2(models, tmp_path, capsys):
    from test_finetune import _write_dataset

    tmp, base, ft, ev, test = models
    data = _write_dataset(tmp_path / "ds", synthetic_clips(136, n_frames=(30, 36), seed=3))  # 34 test clips
    args = ["evaluate", "table2", "--dataset", str(data), "--mdm", base.out, "--robotmdm", ft.out]
    args += ["--critic", str(tmp / "critic.pt"), "--evaluator", ev.out, "--out", str(tmp_path / "t2")]
    args += ["--text-cache", base.text_cache, "--no-encoder", "--replications", "2", "--mm-texts", "2"]
    args += ["--mm-generations", "10", "--steps", "5"]
    assert cli.main(args) == 0
    assert "t2.json" in capsys.readouterr().out
    doc = json.loads((tmp_path / "t2.json").read_text())
    assert doc["rows"]["PhysDiff"] == NOT_RUN and doc["n_motions"] == 34
    assert (tmp_path / "t2.md").is_file()
    bad = list(args)
    bad[bad.index("--evaluator") + 1] = str(tmp_path / "missing.pt")
    assert cli.main(bad) == 2
    err = capsys.readouterr().err
    assert "not found" in err and len(err.strip().splitlines()) == 1
