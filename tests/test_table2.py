"""Table 2 (Dataset / MDM / PhysDiff / RobotMDM) and the PhysDiff sampler on a tiny CPU configuration:
tiny MDM, tiny fine-tuned RobotMDM, tiny evaluator and a hand-made velocity critic, R = 2."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_finetune import mdm_and_finetune, synthetic_clips

import cli
from robotmdm.learn.diffusion.generate import sample_motions
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.physdiff import sample_physdiff
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.learn.evaluation import metrics
from robotmdm.learn.evaluation import table2 as table2_module
from robotmdm.learn.evaluation.evaluator import EvaluatorConfig, TrainEvaluatorConfig, train_evaluator
from robotmdm.learn.evaluation.table2 import (
    COLUMNS,
    NOT_RUN,
    PENDING,
    EvalClip,
    Table2Config,
    evaluate_table2,
    sample_in_length_order,
)
from robotmdm.learn.rl.critic import load_critic, realism_per_motion
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    torch.set_num_threads(1)
    tmp = tmp_path_factory.mktemp("t2")
    clips, base, ft = mdm_and_finetune(tmp, base_steps=60, ft_steps=10)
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


def _still(motions: list[np.ndarray]) -> list[np.ndarray]:
    """Stand-in projection: the 'simulated' motions keep the poses but their joints never move."""
    out = [np.array(m, copy=True) for m in motions]
    for m in out:
        m[:, JOINT_VEL] = 0.0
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

    def project(motions):
        calls.append([m.shape for m in motions])
        return _still(motions)

    res = evaluate_table2(
        _config(tmp, base, ft, ev, out=str(tmp / "t2b"), replications=1, physdiff_timestep=12),
        clips=test,
        projection=project,
    )
    assert res["rows"]["PhysDiff"] != NOT_RUN and calls
    # Each motion reaches the projection cropped to its own clip's length.
    assert all(s[-1] == FEATURE_DIM for c in calls for s in c)
    assert {s[0] for c in calls for s in c} <= {c.features.shape[0] for c in test}
    assert np.isfinite(res["rows"]["PhysDiff"]["realism"]["mean"])


def test_table2_extra_row_is_sampled_like_robotmdm(models):
    """An extra row with RobotMDM's own checkpoint gets RobotMDM's numbers exactly (same caption draws
    and noise per replication for every row), after the paper's rows."""
    tmp, base, ft, ev, test = models
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2x"), replications=1, extra_models={"RobotMDM copy": ft.out})
    res = evaluate_table2(cfg, clips=test)
    doc = json.loads(res["paths"][0].read_text())
    assert list(doc["rows"]) == ["Dataset", "MDM", "PhysDiff", "RobotMDM", "RobotMDM copy"]
    assert doc["rows"]["RobotMDM copy"] == doc["rows"]["RobotMDM"]
    assert doc["checkpoints"]["RobotMDM copy"]["path"] == ft.out
    assert "| RobotMDM copy |" in res["paths"][1].read_text()
    with pytest.raises(InputError, match="one of the paper's rows"):
        evaluate_table2(_config(tmp, base, ft, ev, extra_models={"MDM": ft.out}), clips=test)


def test_table2_saved_embeddings_reproduce_the_fid_column(models):
    """--save-embeddings: the reference and each generated row's first-replication embeddings, with the clips'
    families; at R = 1 the FID of the saved arrays is the row's FID."""
    tmp, base, ft, ev, test = models
    test = [EvalClip(c.features, c.captions, f"fam{i % 3}") for i, c in enumerate(test)]
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2e"), replications=1, save_embeddings=True)
    res = evaluate_table2(cfg, clips=test)
    with np.load(tmp / "t2e.embeddings.npz") as z:
        assert sorted(z.files) == ["family", "motions/MDM", "motions/RobotMDM", "reference"]
        assert list(z["family"]) == [c.family for c in test]
        for row in ("MDM", "RobotMDM"):
            assert z[f"motions/{row}"].shape == z["reference"].shape
            saved_fid = metrics.fid(z[f"motions/{row}"], z["reference"])
            assert saved_fid == pytest.approx(res["details"][row]["fid"]["mean"], rel=1e-4, abs=1e-6)


def test_table2_cut_off_run_keeps_its_finished_rows(models, monkeypatch):
    """The files are rewritten after every replication: a run killed during RobotMDM leaves Dataset and MDM on disk."""
    tmp, base, ft, ev, test = models
    real = table2_module.metrics.replication_runs
    calls = []

    def replication_runs(fn, r, seed, done, on_run):
        calls.append(1)
        if len(calls) == 3:  # Dataset, MDM, then RobotMDM (PhysDiff is not run)
            raise KeyboardInterrupt
        return real(fn, r, seed, done, on_run)

    monkeypatch.setattr(table2_module.metrics, "replication_runs", replication_runs)
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2cut"), replications=1)
    with pytest.raises(KeyboardInterrupt):
        evaluate_table2(cfg, clips=test)
    doc = json.loads((tmp / "t2cut.json").read_text())
    assert doc["complete"] is False and doc["rows"]["RobotMDM"] == PENDING and doc["rows"]["PhysDiff"] == NOT_RUN
    assert np.isfinite(doc["rows"]["MDM"]["fid"]["mean"]) and "Dataset" in doc["details"]
    assert "| RobotMDM | pending" in (tmp / "t2cut.md").read_text()
    monkeypatch.setattr(table2_module.metrics, "replication_runs", real)
    assert json.loads(evaluate_table2(cfg, clips=test)["paths"][0].read_text())["complete"] is True


def _cut_after(monkeypatch, n: int) -> None:
    """Make the n-th replication checkpoint of the run raise KeyboardInterrupt right after it is written."""
    real = table2_module.metrics.replication_runs
    count = [0]

    def replication_runs(fn, r, seed, done, on_run):
        def on(i, result):
            on_run(i, result)
            count[0] += 1
            if count[0] == n:
                raise KeyboardInterrupt

        return real(fn, r, seed, done, on)

    monkeypatch.setattr(table2_module.metrics, "replication_runs", replication_runs)


def test_table2_resume_continues_a_cut_off_run_to_the_uninterrupted_result(models, monkeypatch):
    """Cut off after RobotMDM's first of two replications, --resume runs only its second: the rows equal those of
    a run never cut off (CPU sampling is deterministic), and the replications kept are named in the note."""
    tmp, base, ft, ev, test = models
    ref = evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2ref")), clips=test)
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2res"))
    _cut_after(monkeypatch, 5)  # Dataset 2, MDM 2, RobotMDM 1
    with pytest.raises(KeyboardInterrupt):
        evaluate_table2(cfg, clips=test)
    doc = json.loads((tmp / "t2res.json").read_text())
    assert doc["rows"]["RobotMDM"] == PENDING and len(doc["replicates"]["RobotMDM"]) == 1
    assert len(doc["replicates"]["MDM"]) == 2
    monkeypatch.undo()
    ran = []
    real = table2_module.metrics.replication_runs
    monkeypatch.setattr(
        table2_module.metrics,
        "replication_runs",
        lambda fn, r, seed, done, on_run: real(fn, r, seed, done, lambda i, m: (ran.append(i), on_run(i, m))),
    )
    res = evaluate_table2(dataclasses.replace(cfg, resume=True), clips=test)
    assert ran == [1]  # RobotMDM's second replication only
    assert res["details"] == ref["details"]
    assert "RobotMDM 1 of 2" in res["note"] and "MDM 2 of 2" in res["note"]


def test_table2_resume_extends_r_and_refuses_other_settings(models):
    """R = 1 resumed at R = 2 equals a direct R = 2 run; a file written with another guidance scale or checkpoint
    is refused with both named."""
    tmp, base, ft, ev, test = models
    ref = evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2r2")), clips=test)
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2ext"), replications=1)
    evaluate_table2(cfg, clips=test)
    res = evaluate_table2(dataclasses.replace(cfg, replications=2, resume=True), clips=test)
    assert res["details"] == ref["details"]
    with pytest.raises(InputError, match=r"t2ext.json: written with other inputs or settings \(guidance\)"):
        evaluate_table2(dataclasses.replace(cfg, guidance=4.0, resume=True), clips=test)
    with pytest.raises(InputError, match=r"\(checkpoints\)"):
        evaluate_table2(dataclasses.replace(cfg, robotmdm=base.out, resume=True), clips=test)
    (tmp / "t2bad.json").write_text("{not json")
    with pytest.raises(InputError, match="t2bad.json: cannot resume"):
        evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2bad"), resume=True), clips=test)
    # Without --resume the file is simply rewritten.
    assert evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2bad")), clips=test)["rows"]


def test_table2_bad_inputs(models):
    tmp, base, ft, ev, test = models
    with pytest.raises(InputError, match="R-precision needs at least 32"):
        evaluate_table2(_config(tmp, base, ft, ev), clips=test[:10])
    with pytest.raises(InputError, match="replications"):
        evaluate_table2(_config(tmp, base, ft, ev, replications=0), clips=test)
    with pytest.raises(InputError, match="evaluator"):
        evaluate_table2(_config(tmp, base, ft, ev, evaluator=""), clips=test)
    with pytest.raises(InputError, match="sampler"):
        evaluate_table2(_config(tmp, base, ft, ev, sampler="euler"), clips=test)


def test_table2_sampler_reaches_every_generated_row(models, monkeypatch):
    """--sampler ddim: the generated rows are sampled with DDIM (the Dataset row is unchanged)."""
    tmp, base, ft, ev, test = models
    seen = []
    real = table2_module.sample_motions
    monkeypatch.setattr(table2_module, "sample_motions", lambda *a, **kw: seen.append(a[7]) or real(*a, **kw))
    ddim = evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2d"), replications=1, sampler="ddim"), clips=test)
    assert seen and set(seen) == {"ddim"}
    seen.clear()
    ddpm = evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp / "t2p"), replications=1), clips=test)
    assert set(seen) == {None}
    assert ddim["rows"]["Dataset"] == ddpm["rows"]["Dataset"] and ddim["rows"]["MDM"] != ddpm["rows"]["MDM"]


def test_table2_guidance_interval_reaches_every_generated_row(models, monkeypatch):
    """--guidance-interval: every generated row's sampler gets it, the note names it, a bad one is refused."""
    tmp, base, ft, ev, test = models
    seen, seen_physdiff = [], []
    real, real_physdiff = table2_module.sample_motions, table2_module.sample_physdiff
    monkeypatch.setattr(
        table2_module, "sample_motions", lambda *a, **kw: seen.append(kw["guidance_interval"]) or real(*a, **kw)
    )
    monkeypatch.setattr(
        table2_module,
        "sample_physdiff",
        lambda *a, **kw: seen_physdiff.append(kw["guidance_interval"]) or real_physdiff(*a, **kw),
    )
    cfg = _config(tmp, base, ft, ev, out=str(tmp / "t2gi"), replications=1, guidance_interval=(0.2, 0.6))
    cfg.physdiff_timestep = 12  # on the 5-step schedule
    res = evaluate_table2(cfg, clips=test, projection=_still)
    assert seen and set(seen) == {(0.2, 0.6)}
    assert seen_physdiff and set(seen_physdiff) == {(0.2, 0.6)} and res["rows"]["PhysDiff"] != NOT_RUN
    assert "noise fractions (0.2, 0.6]" in res["note"]
    with pytest.raises(InputError, match="--guidance-interval"):
        evaluate_table2(_config(tmp, base, ft, ev, guidance_interval=(0.6, 0.2)), clips=test)


def test_table2_rows_take_their_model_cards_guidance_interval(models, tmp_path):
    """Without --guidance-interval each row samples as generate would: with its card's recommendation; the JSON
    and the note say which rows took one; --guidance-interval overrides every card."""
    import shutil

    from robotmdm.learn.diffusion.generate import recommend_sampling

    tmp, base, ft, ev, test = models
    ft_rec = tmp_path / "robotmdm.pt"
    shutil.copy(ft.out, ft_rec)
    shutil.copy(ft.out + ".json", str(ft_rec) + ".json")
    recommend_sampling(ft_rec, (0.5, 1.0), "a test")
    kw = dict(replications=1, extra_models={"plain": ft.out})
    res = evaluate_table2(
        _config(tmp, base, ft, ev, robotmdm=str(ft_rec), out=str(tmp_path / "card"), **kw), clips=test
    )
    used = json.loads(Path(res["paths"][0]).read_text())["guidance_intervals"]
    assert used["RobotMDM"] == {"interval": [0.5, 1.0], "from": "model card"}
    assert used["MDM"] == used["plain"] == {"interval": None, "from": "default"}
    assert "from the model card: RobotMDM at noise fractions (0.5, 1]" in res["note"]
    explicit = dict(guidance_interval=(0.5, 1.0), extra_models={"plain": ft.out}, replications=1)
    ref = evaluate_table2(_config(tmp, base, ft, ev, out=str(tmp_path / "arg"), **explicit), clips=test)
    assert res["rows"]["RobotMDM"] == ref["rows"]["RobotMDM"]  # the card's interval is the argument's
    assert res["rows"]["plain"] != ref["rows"]["plain"]  # ... and a row without a card samples every step
    every = dict(guidance_interval=(0.0, 1.0), replications=1)
    over = evaluate_table2(
        _config(tmp, base, ft, ev, robotmdm=str(ft_rec), out=str(tmp_path / "over"), **every), clips=test
    )
    over_used = json.loads(Path(over["paths"][0]).read_text())["guidance_intervals"]
    assert over_used["RobotMDM"] == {"interval": [0.0, 1.0], "from": "argument"}
    assert over["rows"]["RobotMDM"] == res["rows"]["plain"]


def test_table2_rows_take_their_model_cards_projection(models, tmp_path, monkeypatch):
    """A card that recommends the joint-limit projection (recommend-sampling --project-limits) gets its row's motions
    projected, as generate returns them (every test motion and the MultiModality ones), the other rows not; the JSON
    and the note say so; project_limits=False / True override every card."""
    import shutil

    from robotmdm.learn.diffusion.generate import recommend_sampling

    tmp, base, ft, ev, test = models
    ft_rec = tmp_path / "robotmdm.pt"
    shutil.copy(ft.out, ft_rec)
    shutil.copy(ft.out + ".json", str(ft_rec) + ".json")
    recommend_sampling(ft_rec, project_limits=True)
    real = table2_module.finish_motions
    seen: list[int] = []
    monkeypatch.setattr(
        table2_module,
        "finish_motions",
        lambda ms, fps, *a, **kw: seen.extend(len(m) for m in ms) or real(ms, fps, *a, **kw),
    )

    def run(out: str, **kw):
        seen.clear()
        cfg = _config(tmp, base, ft, ev, robotmdm=str(ft_rec), out=str(tmp_path / out), replications=1, **kw)
        res = evaluate_table2(cfg, clips=test)
        return res, json.loads(Path(res["paths"][0]).read_text())["projected_onto_limits"], list(seen)

    res, used, calls = run("card")
    assert used["RobotMDM"] == {"on": True, "from": "model card"} and used["MDM"] == {"on": False, "from": "default"}
    assert len(calls) == len(test) + 2 * 10  # the test motions, then mm_texts x mm_generations
    assert sorted(calls[: len(test)]) == sorted(c.features.shape[0] for c in test)
    assert "Projected onto the joint limits (generate --project-limits): RobotMDM." in res["note"]
    # A card changed beside the same checkpoint is refused on resume: its rows would mix two samplers.
    recommend_sampling(ft_rec, project_limits=False)
    with pytest.raises(InputError, match=r"\(projected_onto_limits\)"):
        run("card", resume=True)
    recommend_sampling(ft_rec, project_limits=True)
    _, used, calls = run("off", project_limits=False)
    assert used["RobotMDM"] == {"on": False, "from": "argument"} and calls == []
    _, used, calls = run("on", project_limits=True)
    assert used["MDM"] == {"on": True, "from": "argument"} and len(calls) == 2 * (len(test) + 20)


def test_physdiff_sampler(models):
    tmp, base, *_ = models
    model, sched, _ = load_mdm(base.out)
    emb = torch.randn(3, 384)
    a = sample_motions(model, sched, emb, 30, 2.5, torch.Generator().manual_seed(4), steps=5)
    b = sample_physdiff(model, sched, emb, 30, _still, (), 2.5, torch.Generator().manual_seed(4), steps=5)
    torch.testing.assert_close(a, b, rtol=0, atol=0)  # no projection: plain MDM sampling
    gi = dict(steps=5, guidance_interval=(0.5, 1))
    a_i = sample_motions(model, sched, emb, 30, 2.5, torch.Generator().manual_seed(4), **gi)
    b_i = sample_physdiff(model, sched, emb, 30, _still, (), 2.5, torch.Generator().manual_seed(4), **gi)
    torch.testing.assert_close(a_i, b_i, rtol=0, atol=0)  # and with a guidance interval
    assert (a_i - a).abs().max() > 1e-4
    calls = []

    def project(motions):
        calls.append([m.shape for m in motions])
        return _still(motions)

    c = sample_physdiff(model, sched, emb, 30, project, (0,), 2.5, torch.Generator().manual_seed(4), steps=5)
    assert calls == [[(30, FEATURE_DIM)] * 3]
    # Projecting at the last step returns the projected motion itself.
    torch.testing.assert_close(c[..., JOINT_VEL], torch.zeros_like(c[..., JOINT_VEL]), atol=1e-5, rtol=0)
    critic = load_critic(tmp / "critic.pt")
    d = sample_physdiff(model, sched, emb, 30, _still, (12,), 2.5, torch.Generator().manual_seed(4), steps=5)
    assert float(realism_per_motion(critic, d).mean()) > float(realism_per_motion(critic, a).mean())
    with pytest.raises(InputError, match="not in the sampling schedule"):
        sample_physdiff(model, sched, emb, 30, _still, (7,), steps=5)
    with pytest.raises(InputError, match="shape"):
        sample_physdiff(model, sched, emb, 30, lambda ms: [m[:10] for m in ms], (0,), steps=5)
    with pytest.raises(InputError, match="2 motions, expected 3"):
        sample_physdiff(model, sched, emb, 30, lambda ms: ms[:2], (0,), steps=5)


def _tiny_mdm() -> tuple[MDM, DiffusionScheduler]:
    torch.manual_seed(0)
    config = MDMConfig(d_model=32, num_layers=1, num_heads=2, ff_dim=64, dropout=0.0, max_frames=40)
    return MDM(config).eval(), DiffusionScheduler(SchedulerConfig(num_train_timesteps=50))


def test_physdiff_projects_each_motion_over_its_own_length():
    model, sched = _tiny_mdm()
    emb, lengths = torch.randn(3, 384), [25, 9, 16]
    g = lambda: torch.Generator().manual_seed(3)
    plain = sample_motions(model, sched, emb, 25, 2.5, g(), steps=4, lengths=lengths)
    same = sample_physdiff(model, sched, emb, 25, _still, (), 2.5, g(), steps=4, lengths=lengths)
    torch.testing.assert_close(same, plain, rtol=0, atol=0)  # no projection: plain MDM sampling
    calls = []

    def project(motions):
        calls.append([m.shape for m in motions])
        return _still(motions)

    out = sample_physdiff(model, sched, emb, 25, project, (0,), 2.5, g(), steps=4, lengths=lengths)
    assert calls == [[(n, FEATURE_DIM) for n in lengths]]
    for b, n in enumerate(lengths):
        # Projected at the last step: the result is the projection, the joints' poses kept, velocities zero.
        vel = out[b, :n, JOINT_VEL]
        torch.testing.assert_close(vel, torch.zeros_like(vel), atol=1e-5, rtol=0)
        torch.testing.assert_close(out[b, :n, JOINT_POS], plain[b, :n, JOINT_POS], atol=1e-5, rtol=1e-5)
        assert torch.all(out[b, n:] == 0)
    with pytest.raises(InputError, match=r"lengths must be in \[1, 25\]"):
        sample_physdiff(model, sched, emb, 25, _still, (0,), steps=4, lengths=[25, 26, 3])


def test_generate_chunks_padded_batches_in_input_order():
    calls = []

    def sampler(emb, n, g, lengths):
        calls.append((n, lengths.tolist()))
        out = torch.full((len(lengths), n, FEATURE_DIM), float("nan"))  # padding must be cropped away
        for b, n_b in enumerate(lengths):
            out[b, :n_b] = emb[b, 0]  # each motion carries its row's index
        return out

    lengths = np.array([30, 12, 30, 7, 21, 12, 9])
    emb = torch.arange(7.0)[:, None].repeat(1, 384)
    motions = sample_in_length_order(sampler, emb, lengths, 3, torch.Generator())
    assert [m.shape for m in motions] == [(n, FEATURE_DIM) for n in lengths]
    assert all(m.dtype == np.float32 and np.all(m == i) for i, m in enumerate(motions))
    # Sorted by length, chunks of 3, each padded to its longest motion.
    assert calls == [(12, [7, 9, 12]), (30, [12, 21, 30]), (30, [30])]


def test_physdiff_with_real_simulator(models):
    track = pytest.importorskip("robotmdm.learn.rl.track", reason="learn/rl/track.py (simulate_tracking) not available")
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.diffusion.physdiff import policy_projection
    from robotmdm.learn.rl.ppo.networks import ActorCritic, PolicyConfig

    tmp, base, *_ = models
    torch.manual_seed(0)
    # A random-init policy: it tracks badly, but the projection's plumbing is what is tested here.
    ac = ActorCritic(TrackingConfig().obs_dim, 20, PolicyConfig(actor_hidden=(16,), critic_hidden=(16,))).eval()
    project = policy_projection(ac, 30.0, track.TrackConfig(device="cpu", randomize=False))
    model, sched, _ = load_mdm(base.out)
    emb, g = torch.randn(2, 384), lambda: torch.Generator().manual_seed(0)
    out = sample_physdiff(model, sched, emb, 20, project, (0,), 2.5, g(), steps=5, lengths=[20, 12])
    assert out.shape == (2, 20, FEATURE_DIM) and torch.isfinite(out).all() and torch.all(out[1, 12:] == 0)
    plain = sample_motions(model, sched, emb, 20, 2.5, g(), steps=5, lengths=[20, 12])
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
    assert cli.main(args + ["--extra", "no-checkpoint"]) == 2
    assert "expected NAME=CHECKPOINT" in capsys.readouterr().err
    bad = list(args)
    bad[bad.index("--evaluator") + 1] = str(tmp_path / "missing.pt")
    assert cli.main(bad) == 2
    err = capsys.readouterr().err
    assert "not found" in err and len(err.strip().splitlines()) == 1
