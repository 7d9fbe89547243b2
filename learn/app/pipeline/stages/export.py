"""Pipeline stage ``export``: slim copies of the five models to ship (learn.app.export) ->
ship/{policy,critic,mdm,robotmdm,evaluator}.pt, and the MDM's training captions -> ship/captions.npz
(what ``generate`` reads to report a prompt's nearest captions; RobotMDM shares them)."""

from __future__ import annotations

from pathlib import Path

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import (
    RunDir,
    StageOutcome,
    copy_checkpoint,
    copy_file,
    refreshed_robotmdm,
    rel,
)


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    """Slim copies of the five models in ``ship/``: what ``checkpoints/`` holds (copy them there)."""
    from robotmdm.learn.app.export import export_slim

    run.ship.mkdir(parents=True, exist_ok=True)
    outputs = {
        "policy": copy_checkpoint(run.policy, run.ship / "policy.pt"),  # the policy stage already exported it
        "critic": copy_checkpoint(run.critic, run.ship / "critic.pt"),
        "mdm": export_slim(run.mdm, run.ship / "mdm.pt", captions=False),
        "robotmdm": export_slim(refreshed_robotmdm(cfg, run) or run.robotmdm, run.ship / "robotmdm.pt", captions=False),
        "evaluator": export_slim(run.evaluator, run.ship / "evaluator.pt", captions=False),
    }
    captions = Path(str(run.mdm) + ".captions.npz")  # written by train-mdm beside its checkpoint
    if captions.is_file():
        outputs["captions"] = copy_file(captions, run.ship / "captions.npz")
    total = sum(p.stat().st_size for p in outputs.values())
    return StageOutcome(outputs, f"{len(outputs)} files, {total / 1e6:.1f} MB in {rel(run, run.ship)}/")
