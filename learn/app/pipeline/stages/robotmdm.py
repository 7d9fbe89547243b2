"""Pipeline stage ``robotmdm``: RobotMDM, Eq. 7 (learn.diffusion.finetune.finetune) -> robotmdm.pt (+
robotmdm.pt.texts.npz)."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import (
    RunDir,
    StageOutcome,
    copy_file,
    fmt,
    steps_outcome,
    verify_checkpoint_file,
)


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.diffusion.finetune import finetune

    if run.robotmdm.is_file():
        verify_checkpoint_file(run.robotmdm)
    c = dataclasses.replace(
        cfg.finetune, mdm=str(run.mdm), critic=str(run.critic), dataset=str(run.dataset), out=str(run.robotmdm),
        text_cache=str(run.texts), allow_encoder=False, seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = finetune(c)
    shipped = copy_file(run.texts, run.root / "robotmdm.pt.texts.npz")
    m = res["metrics"]
    metric = f"L_MDM {fmt(m.get('l_mdm'))}, realism {fmt(m.get('realism'))}, {res['steps']} steps"
    return steps_outcome(cfg, res, c.max_steps, run.robotmdm, {"robotmdm": run.robotmdm, "texts": shipped}, metric)
