"""Pipeline stage ``figures``: Fig. 3 and the tables as markdown (render.figures.make_figures) -> figures/."""

from __future__ import annotations

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, rel


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.render.figures import make_figures

    paths = make_figures(
        run.figures,
        realism=run.eval_dir / "realism.json",
        table2=run.eval_dir / "table2.json",
        table3=run.eval_dir / "table3.json",
    )
    return StageOutcome({p.name: p for p in paths}, f"{len(paths)} files in {rel(run, run.figures)}/")
