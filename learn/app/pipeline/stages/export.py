"""Pipeline stage ``export``: slim copies of the five models to ship (learn.app.export) ->
ship/{policy,critic,mdm,robotmdm,evaluator}.pt."""

from __future__ import annotations

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, copy_checkpoint, refreshed_robotmdm, rel


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    """Slim copies of the five models in ``ship/``: what ``checkpoints/`` holds (copy them there)."""
    from robotmdm.learn.app.export import export_slim

    run.ship.mkdir(parents=True, exist_ok=True)
    outputs = {
        "policy": copy_checkpoint(run.policy, run.ship / "policy.pt"),  # the policy stage already exported it
        "critic": copy_checkpoint(run.critic, run.ship / "critic.pt"),
        "mdm": export_slim(run.mdm, run.ship / "mdm.pt"),
        "robotmdm": export_slim(refreshed_robotmdm(cfg, run) or run.robotmdm, run.ship / "robotmdm.pt"),
        "evaluator": export_slim(run.evaluator, run.ship / "evaluator.pt"),
    }
    total = sum(p.stat().st_size for p in outputs.values())
    return StageOutcome(outputs, f"{len(outputs)} checkpoints, {total / 1e6:.1f} MB in {rel(run, run.ship)}/")
