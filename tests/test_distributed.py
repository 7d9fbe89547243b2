"""Data-parallel training (learn/distributed.py) with real torch.distributed process groups: gloo on the
CPU, 2 processes started with torch.multiprocessing.spawn, against 1 plain process."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import load_checkpoint

TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(rank: int, world: int, port: int, job: str, args: tuple, out_dir: str) -> None:
    """One rank: torchrun's environment, one thread, run ``job``, save what it returns."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank)
    )
    torch.set_num_threads(1)
    try:
        result = JOBS[job](*args)
        torch.save(result, Path(out_dir) / f"rank{rank}.pt")
    finally:
        ddp.shutdown()


def run_ranks(world: int, job: str, *args, tmp: Path) -> list:
    """Run ``JOBS[job](*args)`` on ``world`` gloo ranks; their results in rank order."""
    out = tmp / f"results_{job}_{world}"
    out.mkdir(parents=True, exist_ok=True)
    mp.spawn(_worker, args=(world, _free_port(), job, args, str(out)), nprocs=world, join=True)
    return [torch.load(out / f"rank{r}.pt", weights_only=False) for r in range(world)]


def assert_same_state(a: dict, b: dict, atol: float = 1e-5, adam_bound: float | None = None) -> None:
    """Equal to ``atol``; with ``adam_bound`` (2 lr steps), a few elements may differ by up to it.

    Adam's first steps move every element by about lr sign(g), whatever |g|: where the true gradient is
    ~0 (the attention key bias, whose gradient softmax removes; dead units) its sign is rounding noise,
    and the order of the sums differs between 1 and 2 processes. All other elements agree to ``atol``."""
    assert a.keys() == b.keys()
    off = total = 0
    for k in a:
        d = (a[k].double() - b[k].double()).abs()
        total += d.numel()
        if adam_bound is None:
            torch.testing.assert_close(a[k].double(), b[k].double(), atol=atol, rtol=0, msg=k)
            continue
        assert float(d.max()) <= adam_bound, k
        off += int((d > atol).sum())
    assert off <= max(1, total // 500), f"{off} of {total} elements differ by more than {atol}"


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def test_single_process_is_a_no_op(monkeypatch):
    for k in TORCHRUN_VARS:
        monkeypatch.delenv(k, raising=False)
    ctx, device = ddp.init_distributed("cpu")
    assert (ctx.rank, ctx.world_size, ctx.enabled, ctx.is_main, device) == (0, 1, False, True, torch.device("cpu"))
    t = torch.tensor([1.0, 2.0])
    assert ddp.all_reduce_mean(t.clone()).tolist() == [1.0, 2.0] and ddp.agree(True)


def test_shards_partition_the_batch():
    for n, w in [(8, 2), (7, 2), (7, 3), (3, 3)]:
        rows = np.concatenate([ddp.shard_indices(n, r, w) for r in range(w)])
        assert sorted(rows.tolist()) == list(range(n))
        sizes = [len(ddp.shard_indices(n, r, w)) for r in range(w)]
        assert max(sizes) - min(sizes) <= 1
    # shard weights undo the per-shard normalisation: (1/W) sum_r W (c_r / c) (s_r / c_r) = sum s_r / c
    s, c = np.array([3.0, 5.0]), np.array([2.0, 6.0])
    assert np.mean([ddp.shard_weight(c[r], c.sum(), 2) * s[r] / c[r] for r in range(2)]) == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ddp.shard_indices(4, 2, 2)


# ---------------------------------------------------------------------------------------------
# train-mdm
# ---------------------------------------------------------------------------------------------
def _mdm_config(tmp: str, name: str, **kw):
    from test_mdm import tiny_config

    base = dict(out=str(Path(tmp) / name), batch_size=7, max_steps=3, velocity_weight=0.5, lr=3e-3)
    base.update(kw)
    return tiny_config(Path(tmp), **base)


def _mdm_job(tmp: str, name: str, kw: dict) -> dict:
    from test_mdm import synthetic_clips

    from robotmdm.learn.diffusion.train_mdm import train_mdm

    res = train_mdm(_mdm_config(tmp, name, **kw), clips=synthetic_clips())
    return {"losses": res["losses"], "steps": res["steps"]}


def test_mdm_two_ranks_equal_one_process_and_resume(tmp_path):
    from test_mdm import fake_cache, synthetic_clips

    from robotmdm.learn.diffusion.train_mdm import train_mdm

    fake_cache(tmp_path / "texts.npz")
    # 2 ranks x 3 steps (uneven shards of 7), then a 2-rank resume to 5 steps.
    r2 = run_ranks(2, "mdm", str(tmp_path), "ddp.pt", {"max_steps": 3}, tmp=tmp_path)
    r2b = run_ranks(2, "mdm", str(tmp_path), "ddp.pt", {"max_steps": 5}, tmp=tmp_path / "b")
    assert r2[0] == r2[1] and r2b[0]["steps"] == 5
    one = train_mdm(_mdm_config(str(tmp_path), "one.pt", max_steps=5), clips=synthetic_clips())
    np.testing.assert_allclose(r2[0]["losses"] + r2b[0]["losses"], one["losses"], rtol=1e-5, atol=1e-6)
    s2, card = load_checkpoint(tmp_path / "ddp.pt", "mdm")
    s1, _ = load_checkpoint(tmp_path / "one.pt", "mdm")
    assert card["steps"] == 5
    assert_same_state(s2["model"], s1["model"], adam_bound=2 * 3e-3 * 5)
    assert_same_state(s2["ema"]["model"], s1["ema"]["model"], adam_bound=2 * 3e-3 * 5)


# ---------------------------------------------------------------------------------------------
# finetune
# ---------------------------------------------------------------------------------------------
def _ft_job(tmp: str, name: str, kw: dict) -> dict:
    from test_finetune import TrainMDMConfig, ft_config, synthetic_clips

    from robotmdm.learn.diffusion.finetune import finetune

    base = TrainMDMConfig(out=str(Path(tmp) / "base.pt"), text_cache=str(Path(tmp) / "texts.npz"))
    cfg = ft_config(Path(tmp), base, Path(tmp) / "critic.pt", out=str(Path(tmp) / name), batch_size=7, **kw)
    res = finetune(cfg, clips=synthetic_clips())
    return {"log": [{k: v for k, v in r.items() if k != "wall_time_s"} for r in res["log"]]}


@pytest.mark.parametrize("conditional_only", [False, True])
def test_finetune_two_ranks_equal_one_process(tmp_path, conditional_only):
    from test_finetune import CAPTIONS, fake_cache, save_critic, synthetic_clips, train_base, velocity_critic

    fake_cache(tmp_path / "texts.npz", CAPTIONS)
    base = train_base(tmp_path, synthetic_clips(), steps=3)
    assert Path(base.out).name == "mdm.pt"
    Path(base.out).rename(tmp_path / "base.pt")
    Path(str(base.out) + ".json").rename(tmp_path / "base.pt.json")
    save_critic(tmp_path / "critic.pt", velocity_critic())
    kw = {"max_steps": 3, "lr": 3e-3, "conditional_only": conditional_only}
    two = run_ranks(2, "ft", str(tmp_path), "ddp.pt", kw, tmp=tmp_path)
    one = _ft_job(str(tmp_path), "one.pt", kw)
    assert two[0] == two[1]
    for a, b in zip(two[0]["log"], one["log"], strict=True):
        for k in a:
            assert a[k] == pytest.approx(b[k], rel=1e-5, abs=1e-6), k
    s2, _ = load_checkpoint(tmp_path / "ddp.pt", "mdm")
    s1, _ = load_checkpoint(tmp_path / "one.pt", "mdm")
    assert_same_state(s2["model"], s1["model"], adam_bound=2 * 3e-3 * 3)
    assert_same_state(s2["ema"]["model"], s1["ema"]["model"], adam_bound=2 * 3e-3 * 3)
    assert (tmp_path / "ddp.pt.csv").read_text().count("\n") == 4  # header + 3 steps, written once


# ---------------------------------------------------------------------------------------------
# train-evaluator
# ---------------------------------------------------------------------------------------------
def _ev_job(tmp: str, name: str, kw: dict) -> dict:
    from test_mdm import synthetic_clips

    from robotmdm.learn.evaluation.evaluator import EvaluatorConfig, TrainEvaluatorConfig, train_evaluator

    cfg = TrainEvaluatorConfig(
        out=str(Path(tmp) / name), text_cache=str(Path(tmp) / "texts.npz"), allow_encoder=False, minutes=None,
        batch_size=7, lr=3e-3, model=EvaluatorConfig(hidden=32, embed_dim=16, max_frames=90), **kw,
    )  # fmt: skip
    return {"losses": train_evaluator(cfg, clips=synthetic_clips())["losses"]}


def test_evaluator_two_ranks_equal_one_process(tmp_path):
    from test_mdm import fake_cache

    fake_cache(tmp_path / "texts.npz")
    two = run_ranks(2, "ev", str(tmp_path), "ddp.pt", {"max_steps": 4}, tmp=tmp_path)
    one = _ev_job(str(tmp_path), "one.pt", {"max_steps": 4})
    assert two[0] == two[1]
    np.testing.assert_allclose(two[0]["losses"], one["losses"], rtol=1e-5)
    s2, _ = load_checkpoint(tmp_path / "ddp.pt", "evaluator")
    s1, _ = load_checkpoint(tmp_path / "one.pt", "evaluator")
    assert_same_state(s2["model"], s1["model"], adam_bound=2 * 3e-3 * 4)


JOBS = {"mdm": _mdm_job, "ft": _ft_job, "ev": _ev_job}


# ---------------------------------------------------------------------------------------------
# PPO (train-policy's runner) on the point mass of test_ppo.py
# ---------------------------------------------------------------------------------------------
def _ppo_job(tmp: str, name: str, iterations: int, resume: bool = False) -> dict:
    from test_ppo import PointMass, _config

    from robotmdm.learn.rl.ppo import OnPolicyRunner, latest_checkpoint

    rank = ddp.init_distributed("cpu")[0].rank  # joins the group under torchrun's variables
    env = PointMass(64, seed=1 + rank)  # own worlds per rank
    runner = OnPolicyRunner(env, _config(Path(tmp) / name, max_iterations=iterations, save_interval=2))
    if resume:
        runner.load(latest_checkpoint(Path(tmp) / name))
    res = runner.learn()
    return {
        "state": runner.actor_critic.state_dict(),
        "lr": runner.alg.learning_rate,
        "reward": res["metrics"]["mean_step_reward"],
    }


def test_ppo_ranks_stay_identical_and_one_rank_equals_plain(tmp_path):
    two = run_ranks(2, "ppo", str(tmp_path), "ddp", 3, tmp=tmp_path)
    for k, v in two[0]["state"].items():
        assert torch.equal(v, two[1]["state"][k]), k  # parameters and normaliser statistics
    assert two[0]["lr"] == two[1]["lr"] and two[0]["reward"] != two[1]["reward"]  # same LR (mean KL), own worlds
    # The normaliser saw both ranks' observations: 2 ranks x 64 worlds x 16 steps x 3 iterations.
    assert float(two[0]["state"]["obs_normalizer.count"]) == 2 * 64 * 16 * 3
    # Rank 0 wrote the checkpoints (iterations 2 and 3); a 2-rank resume continues in step.
    assert sorted(p.name for p in (tmp_path / "ddp").glob("model_*.pt")) == ["model_000002.pt", "model_000003.pt"]
    more = run_ranks(2, "ppo", str(tmp_path), "ddp", 4, True, tmp=tmp_path / "b")
    for k, v in more[0]["state"].items():
        assert torch.equal(v, more[1]["state"][k]), k
    # A 1-rank process group is the plain run, bit for bit.
    one = run_ranks(1, "ppo", str(tmp_path), "one_ddp", 3, tmp=tmp_path)
    plain = _ppo_job(str(tmp_path), "plain", 3)
    for k, v in plain["state"].items():
        assert torch.equal(v, one[0]["state"][k]), k
    assert plain["lr"] == one[0]["lr"]


JOBS["ppo"] = _ppo_job
