"""One module per pipeline stage; each has ``run(cfg, run_dir, minutes) -> StageOutcome``."""

from __future__ import annotations

from collections.abc import Callable

from robotmdm.learn.app.pipeline.stages import (
    critic,
    dataset,
    evaluator,
    export,
    figures,
    mdm,
    policy,
    refresh,
    robotmdm,
    table2,
    table3,
    texts,
)  # fmt: skip

RUN: dict[str, Callable] = {
    "dataset": dataset.run,
    "policy": policy.run,
    "critic": critic.run,
    "texts": texts.run,
    "mdm": mdm.run,
    "evaluator": evaluator.run,
    "robotmdm": robotmdm.run,
    "refresh": refresh.run,
    "table2": table2.run,
    "table3": table3.run,
    "figures": figures.run,
    "export": export.run,
}
"""Stage name -> its run function."""
