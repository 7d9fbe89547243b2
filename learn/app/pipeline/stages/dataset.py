"""Pipeline stage ``dataset``: the procedural motion library (robot/dataset.build_dataset) -> dataset/."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import DATASET_FILES, RunDir, StageOutcome


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.robot.dataset import build_dataset, read_manifest

    lib = dataclasses.replace(cfg.dataset, seed=cfg.seed)
    out, _, _ = build_dataset(run.dataset, lib, progress=False)
    m = read_manifest(out)
    files = {name: out / name for name in DATASET_FILES}
    return StageOutcome(files, f"{m['n_clips']} clips, {m['hours']:.2f} h")
