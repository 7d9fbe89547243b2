"""Pipeline stage ``critic``: the motion critic v(m) of Alg. 1 (learn.rl.train_policy.train_motion_critic) ->
critic/critic_*.pt, critic.pt (a copy of the last)."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, copy_checkpoint, fmt, verify_checkpoint_file


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.rl.ppo.runner import latest_checkpoint
    from robotmdm.learn.rl.train_policy import train_motion_critic

    for p in run.partial_files("critic"):
        verify_checkpoint_file(p)
    c = dataclasses.replace(
        cfg.critic, policy=str(run.policy), dataset=str(run.dataset), out=str(run.critic_dir), seed=cfg.seed,
        minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_motion_critic(c)
    val = res.get("validation") or {}
    metric = f"explained var {fmt(res.get('explained_variance'))}, spearman {fmt(val.get('spearman'))}"
    if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
        return StageOutcome(
            {}, metric, True, f"iteration {res['iterations']}/{c.max_iterations}, checkpoint {res['checkpoint']}"
        )
    last = latest_checkpoint(run.critic_dir, prefix="critic_")
    assert last is not None
    copy_checkpoint(last, run.critic)
    return StageOutcome({"critic": run.critic}, metric)
