"""Pipeline stage ``table2``: Table 2 (learn.evaluation.table2.evaluate_table2) -> eval/table2.json|md."""

from __future__ import annotations

import dataclasses

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, fmt, refreshed_robotmdm


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.evaluation.table2 import evaluate_table2

    run.eval_dir.mkdir(parents=True, exist_ok=True)
    refreshed = refreshed_robotmdm(cfg, run)
    t2 = dataclasses.replace(
        cfg.evaluation.table2, dataset=str(run.dataset), mdm=str(run.mdm), robotmdm=str(run.robotmdm),
        critic=str(run.critic), evaluator=str(run.evaluator), policy=str(run.policy), out=str(run.eval_dir / "table2"),
        text_cache=str(run.texts), allow_encoder=False, seed=cfg.seed,
        extra_models={"RobotMDM+refresh": str(refreshed)} if refreshed else {},
    )  # fmt: skip
    table2 = evaluate_table2(t2)
    r2 = table2["rows"]

    def cell(row: str, col: str) -> str:
        v = r2.get(row, {})
        v = v.get(col) if isinstance(v, dict) else None
        return fmt(v.get("mean") if isinstance(v, dict) else v)

    metric = (
        f"R@3 MDM {cell('MDM', 'r_precision_top3')} / RobotMDM {cell('RobotMDM', 'r_precision_top3')}; "
        f"FID {cell('MDM', 'fid')} / {cell('RobotMDM', 'fid')}; "
        f"Realism {cell('MDM', 'realism')} / {cell('RobotMDM', 'realism')}"
    )
    paths = {p.suffix.lstrip("."): p for p in table2["paths"]}
    return StageOutcome({"table2_json": paths["json"], "table2_md": paths["md"]}, metric)
