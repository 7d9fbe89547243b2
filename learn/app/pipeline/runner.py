"""The pipeline runner: stage order, requirements, markers, budgets and resume (see the package docstring)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from robotmdm.learn.app.pipeline import stages as stage_modules
from robotmdm.learn.app.pipeline.config import BUDGETED, REQUIRES, STAGES, PipelineConfig
from robotmdm.learn.app.pipeline.rundir import (
    DATASET_FILES,
    RunDir,
    StageOutcome,
    check_marker,
    copy_checkpoint,
    copy_file,
    open_run,
    write_marker,
)  # fmt: skip
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_json

ADOPTABLE = ("policy", "critic", "mdm", "evaluator", "robotmdm", "dataset", "texts")
"""Stages whose output may be brought in from elsewhere (``--adopt``): a checkpoint, the text cache
(a file) or a dataset folder (linked, not copied)."""


def adopt_checkpoints(config: PipelineConfig, out: str | Path, adopt: dict[str, str]) -> list[str]:
    """Bring existing outputs into a run folder as finished stages, e.g. the shipped policy and
    critic (``--adopt policy=checkpoints/policy.pt,critic=checkpoints/critic.pt``), so that later
    stages use them. Checkpoints are copied and checked against their cards, a text cache is copied,
    a dataset folder is linked; an already finished stage is an error."""
    run = RunDir(Path(out))
    chash = open_run(config, run)
    dst_of = {"policy": run.policy, "critic": run.critic, "mdm": run.mdm, "evaluator": run.evaluator,
              "robotmdm": run.robotmdm}  # fmt: skip
    done = []
    for stage, src in adopt.items():
        if stage not in ADOPTABLE:
            raise InputError(f"--adopt {stage}=...: only {', '.join(ADOPTABLE)} can be adopted")
        found = Path(src).is_dir() if stage == "dataset" else Path(src).is_file()
        if not found:
            raise InputError(f"--adopt {stage}={src}: {'folder' if stage == 'dataset' else 'file'} not found")
        if check_marker(run, stage) is not None:
            raise InputError(f"--adopt {stage}: stage {stage!r} is already done in {run.root}")
        if stage == "dataset":
            if not (Path(src) / "manifest.json").is_file():
                raise InputError(f"--adopt dataset={src}: not a dataset folder (no manifest.json)")
            if run.dataset.is_symlink() or run.dataset.exists():
                raise InputError(f"--adopt dataset: {run.dataset} exists; choose a new --out")
            run.dataset.symlink_to(Path(src).resolve(), target_is_directory=True)
            outputs = {name: run.dataset / name for name in DATASET_FILES}
        elif stage == "texts":
            outputs = {"texts": copy_file(Path(src), run.texts)}
        else:
            outputs = {stage: copy_checkpoint(Path(src), dst_of[stage])}
        write_marker(run, stage, StageOutcome(outputs, f"adopted {src}"), 0.0, chash)
        done.append(stage)
    return done


def run_pipeline(
    config: PipelineConfig,
    out: str | Path,
    minutes_per_stage: float | None = None,
    resume: bool = False,
    stages: tuple[str, ...] = STAGES,
    echo: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Run (or continue) the pipeline into ``out``; returns the summary written to ``out/summary.json``.

    ``minutes_per_stage`` replaces every budgeted stage's own ``minutes``; ``resume`` lets a stage
    with partial outputs continue (without it such a stage is an error); ``stages`` runs only the
    named ones (in pipeline order), each of whose :data:`REQUIRES` must be named too or be done.
    """
    cfg = config
    if minutes_per_stage is not None and not minutes_per_stage > 0:
        raise InputError(f"--minutes-per-stage: must be positive, got {minutes_per_stage}")
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
        raise InputError(f"unknown stage(s) {', '.join(unknown)}; stages: {', '.join(STAGES)}")
    if cfg.torch_threads is not None:
        import torch

        torch.set_num_threads(cfg.torch_threads)
    if not stages:
        raise InputError("--stages: name at least one stage")
    run = RunDir(Path(out))
    chash = open_run(cfg, run)
    for stage in stages:
        for req in REQUIRES[stage]:
            if req not in stages and check_marker(run, req) is None:
                raise InputError(
                    f"stage {stage!r} needs stage {req!r}, which is not done in {run.root}; add it to --stages"
                )
    t_start = time.monotonic()
    rows: list[dict[str, Any]] = []
    stopped: str | None = None
    for stage in STAGES:
        if stage not in stages:
            continue
        marker = check_marker(run, stage)
        if marker is not None:
            rows.append({"stage": stage, "status": "skipped", "wall_time_s": 0.0, "metric": marker.get("metric", "")})
            continue
        if stage in BUDGETED and not resume:
            started = run.partial_files(stage)
            if started:
                raise InputError(
                    f"{started[-1]}: stage {stage!r} was started and not finished; pass --resume to continue it"
                )
        minutes = minutes_per_stage if minutes_per_stage is not None else cfg.stage_minutes(stage)
        if cfg.total_minutes is not None:
            left = cfg.total_minutes - (time.monotonic() - t_start) / 60.0
            if left < 0.25:
                stopped = f"the call's budget of {cfg.total_minutes:g} min is spent before stage {stage!r}"
                break
            if stage in BUDGETED:
                minutes = left if minutes is None else min(minutes, left)
        echo(f"pipeline: stage {stage} ...")
        t0 = time.monotonic()
        outcome = stage_modules.RUN[stage](cfg, run, minutes if stage in BUDGETED else None)
        wall = time.monotonic() - t0
        if outcome.partial:
            rows.append({"stage": stage, "status": "partial", "wall_time_s": wall, "metric": outcome.metric})
            stopped = f"stage {stage!r} ran out of its budget at {outcome.message}"
            break
        write_marker(run, stage, outcome, wall, chash)
        rows.append({"stage": stage, "status": "done", "wall_time_s": wall, "metric": outcome.metric})
    ran = {r["stage"] for r in rows}
    for stage in STAGES:  # the other stages as the run folder has them (another call may be running them)
        if stage not in ran:
            done = run.marker(stage).is_file()
            metric = json.loads(run.marker(stage).read_text()).get("metric", "") if done else ""
            rows.append({"stage": stage, "status": "done" if done else "not run", "wall_time_s": 0.0, "metric": metric})
    rows.sort(key=lambda r: STAGES.index(r["stage"]))
    finished = stopped is None and all(r["status"] in ("done", "skipped") for r in rows)
    summary = {
        "preset": cfg.name,
        "run_dir": str(run.root),
        "finished": finished,
        "stopped": stopped,
        "wall_time_s": time.monotonic() - t_start,
        "stages": rows,
    }
    atomic_write_json(run.root / "summary.json", summary)
    echo(summary_text(summary))
    if stopped is not None:
        echo(f"pipeline: stopped: {stopped}; run again with --resume to continue")
    return summary


def summary_text(summary: dict[str, Any]) -> str:
    """The summary as a small fixed-width table."""
    lines = [f"{'stage':<11} {'status':<8} {'wall [s]':>9}  key metric"]
    for r in summary["stages"]:
        lines.append(f"{r['stage']:<11} {r['status']:<8} {r['wall_time_s']:>9.1f}  {r['metric']}")
    lines.append(f"{'total':<11} {'':<8} {summary['wall_time_s']:>9.1f}  {summary['run_dir']}")
    return "\n".join(lines)
