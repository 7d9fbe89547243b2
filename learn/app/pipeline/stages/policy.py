"""Pipeline stage ``policy``: the PPO tracking controller (learn.rl.train_policy.train_policy) -> policy/model_*.pt,
policy.pt (slim export)."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, fmt, verify_checkpoint_file


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.rl.ppo.runner import export_policy, latest_checkpoint
    from robotmdm.learn.rl.train_policy import train_policy

    for p in run.partial_files("policy"):
        verify_checkpoint_file(p)
    c = dataclasses.replace(
        cfg.policy, dataset=str(run.dataset), out=str(run.policy_dir), seed=cfg.seed, minutes=minutes, resume=True
    )
    res = train_policy(c)
    metric = f"mean return {fmt(res['metrics'].get('mean_return'))}, {res['iterations']} it"
    if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
        return StageOutcome(
            {}, metric, True, f"iteration {res['iterations']}/{c.max_iterations}, checkpoint {res['checkpoint']}"
        )
    last = latest_checkpoint(run.policy_dir)
    assert last is not None
    export_policy(last, run.policy)
    return StageOutcome({"policy": run.policy}, metric)
