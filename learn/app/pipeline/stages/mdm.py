"""Pipeline stage ``mdm``: the motion diffusion model (learn.diffusion.train_mdm.train_mdm) -> mdm.pt (+
mdm.pt.texts.npz)."""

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
    from robotmdm.learn.diffusion.train_mdm import train_mdm

    if run.mdm.is_file():
        verify_checkpoint_file(run.mdm)
    c = dataclasses.replace(
        cfg.mdm, dataset=str(run.dataset), out=str(run.mdm), text_cache=str(run.texts), allow_encoder=False,
        seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_mdm(c)
    shipped = copy_file(run.texts, run.root / "mdm.pt.texts.npz")  # generate's default cache
    return steps_outcome(
        cfg, res, c.max_steps, run.mdm, {"mdm": run.mdm, "texts": shipped},
        f"loss {fmt(res['loss'])}, {res['steps']} steps",
    )  # fmt: skip
