"""Pipeline stage ``evaluator``: the text/motion evaluator of Table 2 (learn.evaluation.evaluator.train_evaluator) ->
evaluator.pt."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, fmt, steps_outcome, verify_checkpoint_file


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.evaluation.evaluator import train_evaluator

    if run.evaluator.is_file():
        verify_checkpoint_file(run.evaluator)
    c = dataclasses.replace(
        cfg.evaluator, dataset=str(run.dataset), out=str(run.evaluator), text_cache=str(run.texts),
        allow_encoder=False, seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_evaluator(c)
    return steps_outcome(
        cfg, res, c.max_steps, run.evaluator, {"evaluator": run.evaluator},
        f"loss {fmt(res['loss'])}, {res['steps']} steps",
    )  # fmt: skip
