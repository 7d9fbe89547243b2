"""``robotmdm pipeline`` on the ``tiny`` preset: presets, kill -9 and resume, corrupt files, budgets.

Reliability (issue 7, item 6): an uninterrupted run and a run killed with SIGKILL in the middle of the
MDM stage (as soon as its first periodic checkpoint card appears) and restarted with ``--resume`` end
with bit-identical parameters of every final checkpoint: policy, critic, MDM (weights and EMA),
evaluator, RobotMDM (weights and EMA). This holds because the stages before the kill (dataset, PPO on
the CPU, critic, texts) are deterministic for a seed and the stages from the kill on resume exactly
(model, EMA, optimiser, step and RNG states in the checkpoint).

Not covered bit for bit, on purpose: a kill inside the *policy* or *critic* stage. Their networks,
optimiser, normaliser and RNG states resume exactly, but the simulator restarts its episodes by RSI
on resume (the environment has no state_dict), so the rollouts after the resume differ from an
uninterrupted run; the later stages then differ too. ``test_budget_partial_stage_resumes`` checks that
such a stage stops on its budget, refuses to continue without ``--resume`` and completes with it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import pytest
import torch

import cli
from robotmdm.learn.app.pipeline import STAGES, config_hash, full_config, preset, run_pipeline, tiny_config
from robotmdm.learn.app.pipeline.rundir import RunDir, open_run, strip_budgets
from robotmdm.robot.errors import InputError

REPO = Path(__file__).resolve().parents[1]


def _cmd(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-c", "import sys, cli; sys.exit(cli.main(sys.argv[1:]))", "pipeline", "--config",
            "tiny", "--out", str(out), *extra]  # fmt: skip


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}


def _run(out: Path, *extra: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(_cmd(out, *extra), cwd=REPO, env=_env(), capture_output=True, text=True, timeout=timeout)


PARAMS = {
    "policy.pt": [("alg", "model")],
    "critic.pt": [("model",)],
    "mdm.pt": [("model",), ("ema",)],
    "evaluator.pt": [("model",)],
    "robotmdm.pt": [("model",), ("ema",)],
    "robotmdm_refreshed.pt": [("model",), ("ema",)],
}


def _flatten(prefix: str, x, out: dict[str, torch.Tensor]) -> None:
    if isinstance(x, torch.Tensor):
        out[prefix] = x
    elif isinstance(x, dict):
        for k, v in x.items():
            _flatten(f"{prefix}.{k}", v, out)


def _params(path: Path) -> dict[str, torch.Tensor]:
    """Every parameter tensor of a final checkpoint (weights, and EMA weights where kept)."""
    state = torch.load(path, weights_only=True)["state"]
    out: dict[str, torch.Tensor] = {}
    for keys in PARAMS[path.name]:
        d = state
        for k in keys:
            d = d[k]
        _flatten("/".join(keys), d, out)
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipeline") / "run"
    r = _run(out)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def test_presets_are_typed_configs():
    tiny, full = tiny_config(), full_config()
    assert preset("tiny") == tiny and tiny.policy.device == "cpu" and tiny.mdm.device == "cpu"
    assert full.policy.worlds == 4096 and full.critic.worlds == 4096
    assert full.mdm.model.d_model == 256 and full.mdm.model.max_frames == 300
    # Each training stage's budget and the whole call fit one 10-minute GPU call.
    assert full.total_minutes is not None and full.total_minutes < 10
    for stage in (full.policy, full.critic, full.mdm, full.evaluator, full.finetune):
        assert stage.minutes is not None and stage.minutes <= full.total_minutes
    with pytest.raises(SystemExit) as err:
        cli.build_parser().parse_args(["pipeline", "--config", "nope"])
    assert err.value.code == 2


@pytest.mark.slow
def test_tiny_pipeline_end_to_end(uninterrupted):
    summary = json.loads((uninterrupted / "summary.json").read_text())
    assert summary["finished"] and [r["stage"] for r in summary["stages"]] == list(STAGES)
    assert all(r["status"] == "done" for r in summary["stages"])
    for name in ("fig3_realism.png", "table2.md", "table3.md"):
        assert (uninterrupted / "figures" / name).is_file()
    t3 = json.loads((uninterrupted / "eval" / "table3.json").read_text())
    assert set(t3["rows"]) == {"MDM", "RobotMDM", "RobotMDM+refresh"} and "lower_dof_deg" in t3["rows"]["MDM"]
    t2 = json.loads((uninterrupted / "eval" / "table2.json").read_text())
    assert list(t2["rows"]) == ["Dataset", "MDM", "PhysDiff", "RobotMDM", "RobotMDM+refresh"]
    # The refresh round: motions of both generators, a warm-started critic, a new fine-tune from MDM.
    rnd = uninterrupted / "refresh" / "round1"
    n = tiny_config().refresh.motions_per_model
    assert len(json.loads((rnd / "motions.json").read_text())["files"]) == 2 * n
    assert len(list((rnd / "motions").glob("*.npz"))) == 2 * n
    ccard = json.loads((uninterrupted / "critic_refreshed.pt.json").read_text())
    assert ccard["config"]["init"] == str(uninterrupted / "critic.pt") and ccard["config"]["extra_motions"]
    rcard = json.loads((uninterrupted / "robotmdm_refreshed.pt.json").read_text())
    assert rcard["steps"] == tiny_config().refresh.finetune_steps
    assert rcard["finetuned_from"]["path"] == str(uninterrupted / "mdm.pt")
    for stage in STAGES:
        assert json.loads((uninterrupted / "stages" / f"{stage}.json").read_text())["status"] == "done"
    # The export stage's slim checkpoints load with the ordinary loaders.
    from robotmdm.learn.diffusion.train_mdm import load_mdm

    ship = uninterrupted / "ship"
    names = ["critic.pt", "evaluator.pt", "mdm.pt", "policy.pt", "robotmdm.pt"]
    assert sorted(p.name for p in ship.glob("*.pt")) == names
    _, _, card = load_mdm(ship / "robotmdm.pt")
    assert card["slim"] and card["steps"] == rcard["steps"]  # the export ships the refreshed RobotMDM
    # ... and the MDM's caption index, which generate reads for both models (checkpoints/ layout).
    from robotmdm.learn.diffusion.caption_index import CaptionIndex

    assert (ship / "captions.npz").read_bytes() == (uninterrupted / "mdm.pt.captions.npz").read_bytes()
    assert len(CaptionIndex.load(str(ship / "captions.npz")).texts) > 0
    # A second call skips every stage.
    r = _run(uninterrupted, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    again = json.loads((uninterrupted / "summary.json").read_text())
    assert all(row["status"] == "skipped" for row in again["stages"])


@pytest.mark.slow
def test_kill_during_mdm_and_resume_equals_uninterrupted(uninterrupted, tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cmd(out), cwd=REPO, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    card = out / "mdm.pt.json"
    deadline = time.monotonic() + 300
    try:
        while not card.is_file():
            assert proc.poll() is None, "the pipeline ended before the MDM stage's first checkpoint"
            assert time.monotonic() < deadline, "no MDM checkpoint within 300 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "stages" / "mdm.json").exists(), "killed after the MDM stage finished: not mid-stage"
    assert json.loads((out / "stages" / "texts.json").read_text())["status"] == "done"

    r = _run(out)  # without --resume a started stage is an error
    assert r.returncode == 2 and "--resume" in r.stderr and len(r.stderr.strip().splitlines()) == 1

    r = _run(out, "--resume")
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    status = {row["stage"]: row["status"] for row in summary["stages"]}
    assert summary["finished"]
    assert all(status[s] == "skipped" for s in ("dataset", "policy", "critic", "texts"))
    later = ("mdm", "evaluator", "robotmdm", "refresh", "table2", "table3", "figures", "export")
    assert all(status[s] == "done" for s in later)
    steps = json.loads((out / "mdm.pt.json").read_text())["steps"]
    assert steps == tiny_config().mdm.max_steps
    for name in PARAMS:
        a, b = _params(uninterrupted / name), _params(out / name)
        assert a.keys() == b.keys() and a, name
        for k in a:
            assert torch.equal(a[k], b[k]), f"{name}: {k} differs after kill -9 and resume"


@pytest.mark.slow
def test_corrupt_or_truncated_checkpoint_is_detected(uninterrupted, tmp_path, capsys):
    # A finished stage's output that no longer matches its marker.
    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    data = (run / "robotmdm.pt").read_bytes()
    (run / "robotmdm.pt").write_bytes(data[: len(data) // 2])
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(run), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "robotmdm.pt" in err[0] and "corrupt or truncated" in err[0]

    # A partial stage's checkpoint (no marker yet) that does not match its card.
    (run / "robotmdm.pt").write_bytes(data)
    (run / "stages" / "mdm.json").unlink()
    mdm = (run / "mdm.pt").read_bytes()
    (run / "mdm.pt").write_bytes(mdm[:-100] + bytes(100))
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(run), "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mdm.pt" in err[0] and "corrupt or truncated" in err[0]


def test_stage_subsets_need_their_inputs(tmp_path, capsys):
    """--stages runs a subset; a stage whose inputs are neither in it nor done is one clear error."""
    out = tmp_path / "run"
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(out), "--stages", "mdm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'mdm' needs stage 'dataset'" in err[0]
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(out), "--stages", "dataset,bogus"]) == 2
    assert "bogus" in capsys.readouterr().err
    s = run_pipeline(tiny_config(), out, stages=("dataset",), echo=lambda _: None)
    status = {r["stage"]: r["status"] for r in s["stages"]}
    assert status["dataset"] == "done" and status["policy"] == "not run" and not s["finished"]


def test_adopt_existing_checkpoints(tmp_path, capsys):
    """--adopt copies a checkpoint in as a finished stage; later stages see it; errors are one line."""
    from robotmdm.learn.checkpoint import shipped

    out = tmp_path / "run"
    argv = ["pipeline", "--config", "tiny", "--out", str(out), "--stages", "dataset"]
    assert cli.main(argv + ["--adopt", f"policy={shipped('policy.pt')},critic={shipped('critic.pt')}"]) == 0
    assert "adopted: policy, critic" in capsys.readouterr().out
    marker = json.loads((out / "stages" / "critic.json").read_text())
    assert marker["status"] == "done" and "adopted" in marker["metric"]
    assert (out / "critic.pt").read_bytes() == open(shipped("critic.pt"), "rb").read()
    assert cli.main(argv + ["--adopt", f"policy={shipped('policy.pt')}"]) == 2
    assert "already done" in capsys.readouterr().err
    assert cli.main(argv + ["--adopt", "table2=x.pt"]) == 2
    assert "only policy" in capsys.readouterr().err
    assert cli.main(argv + ["--adopt", "mdm"]) == 2
    assert "STAGE=FILE" in capsys.readouterr().err
    # A dataset folder is linked in as the dataset stage; a folder without a manifest is refused.
    other = ["pipeline", "--config", "tiny", "--out", str(tmp_path / "other"), "--stages", "dataset"]
    assert cli.main(other + ["--adopt", f"dataset={out / 'dataset'}"]) == 0
    assert "adopted: dataset" in capsys.readouterr().out and (tmp_path / "other" / "dataset").is_symlink()
    assert cli.main(other[:-2] + ["--stages", "texts", "--adopt", f"texts={tmp_path}"]) == 2
    assert "file not found" in capsys.readouterr().err
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(tmp_path / "third"), "--stages", "dataset",
                     "--adopt", f"dataset={tmp_path}"]) == 2  # fmt: skip
    assert "no manifest.json" in capsys.readouterr().err


def test_budget_partial_stage_resumes(tmp_path, capsys):
    """A stage out of budget stops the pipeline with a --resume message; without --resume a started stage
    is an error (exit 2); with it the stage completes (dataset and policy stages only, to stay fast)."""
    cfg, out = tiny_config(), tmp_path / "run"
    lines: list[str] = []
    s = run_pipeline(cfg, out, minutes_per_stage=1e-4, stages=("dataset", "policy"), echo=lines.append)
    assert not s["finished"] and [r["status"] for r in s["stages"]][:3] == ["done", "partial", "not run"]
    assert "--resume" in lines[-1] and "policy" in lines[-1]
    assert json.loads((out / "summary.json").read_text())["stages"][1]["status"] == "partial"
    assert not (out / "stages" / "policy.json").exists() and list((out / "policy").glob("model_*.pt"))
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err
    s = run_pipeline(cfg, out, resume=True, stages=("dataset", "policy"), echo=lines.append)
    assert [r["status"] for r in s["stages"]][:3] == ["skipped", "done", "not run"]
    card = json.loads((out / "policy.pt.json").read_text())
    assert card["iterations"] == cfg.policy.max_iterations


def test_other_config_in_run_dir_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "pipeline.json").write_text(json.dumps({"preset": "full", "config_sha256": "x"}))
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another configuration" in err[0]
    # A run folder that stored its config: the message names the settings that differ.
    cfg = asdict(tiny_config())
    cfg["finetune"]["beta"] = 0.5
    (out / "pipeline.json").write_text(json.dumps({"preset": "tiny", "config_sha256": "x", "config": cfg}))
    assert cli.main(["pipeline", "--config", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "(differs in finetune.beta)" in err[0]


def test_run_folder_of_an_older_version_resumes(tmp_path):
    """A run folder whose stored config predates fields that say how a stage runs (the CUDA-graph flags, stripped from
    the hash) or that were added at a neutral default (train-critic --extra-repeat), under another stored hash, is
    the same configuration: it resumes. A real change is still refused, naming the setting."""
    cfg = full_config()
    old = json.loads(json.dumps(asdict(cfg), default=str))
    for key in ("cuda_graph_update", "cuda_graph_act", "cuda_graph_store"):
        del old["policy"][key], old["policy"]["runner"]["ppo"][key]
    del old["critic"]["extra_repeat"]
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    (run.root / "pipeline.json").write_text(json.dumps({"preset": "full", "config_sha256": "old", "config": old}))
    assert open_run(cfg, run) == config_hash(cfg)
    cfg.policy.cuda_graph_act = False  # how it runs, not what: the same configuration
    assert open_run(cfg, run) == config_hash(cfg)
    cfg.critic.extra_repeat = (2,)
    with pytest.raises(InputError, match=r"differs in critic\.extra_repeat"):
        open_run(cfg, run)


def test_later_fields_at_their_defaults_keep_the_hash():
    """A field added to a stage config later (finetune and train-mdm --data-filter) leaves the hash of a config at
    its default unchanged, so run folders made before it still resume; any other value is another configuration."""
    cfg = full_config()
    before = strip_budgets(asdict(cfg))
    for key in (
        "data_filter",
        "data_keep_fraction",
        "policy",
        "critic_columns",
        "anchor_coef",
        "anchor",
        "anchor_columns",
    ):
        del before["finetune"][key]  # the config as the code wrote it before the fields existed
    del before["mdm"]["data_filter"]  # train-mdm --data-filter (session 20)
    del before["mdm"]["lr_decay"], before["mdm"]["lr_final_fraction"]  # train-mdm --lr-decay (session 38)
    del before["critic"]["extra_repeat"]  # train-critic --extra-repeat (session 32)
    # Nested a level or two down (session 33): the task's wide rotation reward, the task a policy card records.
    for section in (before["policy"]["task"], before["critic"]["task"], before["evaluation"]["tracking"]["task"]):
        del section["rot_reward_wide"]
    del before["policy"]["runner"]["task"]
    old_hash = hashlib.sha256(json.dumps(before, sort_keys=True, default=str).encode()).hexdigest()
    assert config_hash(cfg) == old_hash
    cfg.policy.task.rot_reward_wide = 0.5  # train-policy --rot-reward-wide
    assert config_hash(cfg) != old_hash
    cfg.policy.task.rot_reward_wide = 0.0
    cfg.finetune.data_filter = "clean"
    assert config_hash(cfg) != old_hash
    cfg.finetune.data_filter = "all"
    cfg.mdm.data_filter = "clean"
    assert config_hash(cfg) != old_hash
    cfg.mdm.data_filter = "all"
    cfg.finetune.critic_columns = "lower"  # finetune --critic-columns (session 21)
    assert config_hash(cfg) != old_hash
    cfg.finetune.critic_columns = "all"
    cfg.finetune.anchor_coef = 1.0  # finetune --anchor-coef (session 22)
    assert config_hash(cfg) != old_hash


@pytest.mark.slow
def test_refresh_with_the_generator_in_the_loop(uninterrupted, tmp_path):
    """Issue #16 scope 3 on the tiny run: two in-the-loop rounds continue one fine-tune from MDM, sample
    from the current generator only, and the critic's data grows by each round's motions."""
    import dataclasses
    import shutil

    from robotmdm.learn.app.pipeline.rundir import RunDir
    from robotmdm.learn.app.pipeline.stages import refresh

    run = tmp_path / "run"
    shutil.copytree(uninterrupted, run)
    shutil.rmtree(run / "refresh")
    cfg = tiny_config()
    cfg = dataclasses.replace(cfg, refresh=dataclasses.replace(cfg.refresh, in_the_loop=True, rounds=2,
                                                               finetune_steps=4, critic_iterations=1))  # fmt: skip
    outcome = refresh.run(cfg, RunDir(run), None)
    assert not outcome.partial and "in the loop" in outcome.metric
    log = json.loads((run / "refresh" / "loop.json").read_text())["rounds"]
    n = cfg.refresh.motions_per_model
    assert [r["round"] for r in log] == [1, 2] and all(r["motions"] == n for r in log)
    for r in log:
        assert 0.0 <= r["fall_rate"] <= 1.0 and r["l_mdm"] is not None and "critic_auc_fell" in r
    r1, r2 = (json.loads((run / "refresh" / f"round{k}" / "motions.json").read_text()) for k in (1, 2))
    assert r1["generator"] == "mdm.pt" and r2["generator"] == "refresh/round1/robotmdm.pt"
    assert len(r1["files"]) == n and len(r2["files"]) == 2 * n  # round 2's critic data: both rounds' motions
    card = json.loads((run / "refresh" / "round2" / "robotmdm.pt.json").read_text())
    assert card["finetuned_from"]["path"] == str(run / "refresh" / "round1" / "robotmdm.pt")
