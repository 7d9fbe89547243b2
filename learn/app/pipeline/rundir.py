"""A pipeline run folder: its paths, stage-done markers with output hashes, and checkpoint copies.

Every helper a stage module needs to read and write the run folder lives here, so that the stage
modules (``stages/``) and the runner share one bookkeeping.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import MISSING, asdict, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.robot.config_fields import HASH_NEUTRAL
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json, sha256_file

DATASET_FILES = ("motions.npz", "clips.json", "manifest.json")
"""The files of a dataset folder that its stage marker records."""

PIPELINE_FORMAT = 1


def strip_budgets(obj: Any) -> Any:
    """The config without its budget fields (those may change between the calls of one run), nor the fields that say
    how a stage runs rather than what it computes (progress bars, threads, CUDA graphs: a run folder made before
    one of them existed, or with another value, resumes)."""
    if isinstance(obj, dict):
        skip = {"minutes", "total_minutes", "progress", "torch_threads", "finish_on_budget"}
        skip |= {"cuda_graph_update", "cuda_graph_act", "cuda_graph_store"}
        return {k: strip_budgets(v) for k, v in obj.items() if k not in skip}
    if isinstance(obj, list | tuple):
        return [strip_budgets(v) for v in obj]
    return obj


def _neutral_fields(cls: type, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    """(path, default) of every field made with :func:`~robotmdm.robot.config_fields.added_later` in the dataclass
    ``cls`` and in the dataclasses its fields default to, at any depth (e.g. ('policy', 'task', 'rot_reward_wide'))."""
    out = []
    for g in fields(cls):
        if g.metadata.get(HASH_NEUTRAL):
            out.append(((*path, g.name), g.default))
        elif g.default_factory is not MISSING:
            value = g.default_factory()
            if is_dataclass(value):
                out += _neutral_fields(type(value), (*path, g.name))
    return out


def hashed_config(config: PipelineConfig | dict[str, Any]) -> dict[str, Any]:
    """The part of a config (or of its stored dict) that the hash covers: no budgets, no later field left at its
    neutral default."""
    d = strip_budgets(asdict(config) if isinstance(config, PipelineConfig) else config)
    for path, neutral in _neutral_fields(PipelineConfig):
        parent = d
        for key in path[:-1]:
            parent = parent.get(key) if isinstance(parent, dict) else None
        # strip_budgets writes tuples as lists: compare the neutral default the same way
        if isinstance(parent, dict) and path[-1] in parent and parent[path[-1]] == strip_budgets(neutral):
            del parent[path[-1]]
    return d


def config_hash(config: PipelineConfig) -> str:
    text = json.dumps(hashed_config(config), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _as_json(d: dict[str, Any]) -> Any:
    """``d`` as JSON would give it back (tuples as lists, paths as strings)."""
    return json.loads(json.dumps(d, default=str))


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    """Dotted names of the settings that differ between two hashed configs (a key in one only counts)."""
    if isinstance(old, dict) and isinstance(new, dict):
        out: list[str] = []
        for k in sorted(set(old) | set(new), key=str):
            out += _differences(old.get(k), new.get(k), f"{prefix}{k}.")
        return out
    return [] if old == new else [prefix.rstrip(".")]


@dataclass
class StageOutcome:
    """What a stage run returns to the pipeline."""

    outputs: dict[str, Path]
    """Files the later stages use (recorded with their SHA-256 in the marker)."""
    metric: str
    """One short line for the summary."""
    partial: bool = False
    """True when the stage stopped on its budget before its own end."""
    message: str = ""
    """For a partial stage: where it stopped."""


@dataclass
class RunDir:
    """Paths inside one run folder."""

    root: Path

    @property
    def dataset(self) -> Path:
        return self.root / "dataset"

    @property
    def policy_dir(self) -> Path:
        return self.root / "policy"

    @property
    def policy(self) -> Path:
        return self.root / "policy.pt"

    @property
    def critic_dir(self) -> Path:
        return self.root / "critic"

    @property
    def critic(self) -> Path:
        return self.root / "critic.pt"

    @property
    def texts(self) -> Path:
        return self.root / "texts.npz"

    @property
    def mdm(self) -> Path:
        return self.root / "mdm.pt"

    @property
    def evaluator(self) -> Path:
        return self.root / "evaluator.pt"

    @property
    def robotmdm(self) -> Path:
        return self.root / "robotmdm.pt"

    def refresh_round(self, k: int) -> Path:
        """Working folder of refresh round k (1-based): motions/, critic/, critic.pt, robotmdm.pt."""
        return self.root / "refresh" / f"round{k}"

    @property
    def robotmdm_refreshed(self) -> Path:
        return self.root / "robotmdm_refreshed.pt"

    @property
    def critic_refreshed(self) -> Path:
        return self.root / "critic_refreshed.pt"

    @property
    def eval_dir(self) -> Path:
        return self.root / "eval"

    @property
    def figures(self) -> Path:
        return self.root / "figures"

    @property
    def ship(self) -> Path:
        return self.root / "ship"

    def marker(self, stage: str) -> Path:
        return self.root / "stages" / f"{stage}.json"

    def partial_files(self, stage: str) -> list[Path]:
        """Files that show a stage was started (used to require --resume)."""
        globs = {
            "policy": [(self.policy_dir, "model_*.pt")],
            "critic": [(self.critic_dir, "critic_*.pt")],
            "mdm": [(self.root, "mdm.pt")],
            "evaluator": [(self.root, "evaluator.pt")],
            "robotmdm": [(self.root, "robotmdm.pt")],
            "refresh": [(self.root / "refresh", "round*/motions.json")],
        }.get(stage, [])
        return sorted(p for folder, pat in globs for p in folder.glob(pat))


def rel(run: RunDir, p: Path) -> str:
    """``p`` relative to the run folder (lexically: a linked input keeps its name inside the run), else absolute."""
    p_abs, root = Path(os.path.abspath(p)), Path(os.path.abspath(run.root))
    try:
        return str(p_abs.relative_to(root))
    except ValueError:
        return str(p_abs)


def verify_checkpoint_file(path: Path) -> None:
    """One InputError line if a checkpoint's file does not hash to its card (truncated or corrupt)."""
    from robotmdm.learn.checkpoint import card_path, read_card

    if not card_path(path).is_file():
        return  # not a checkpoint with a card (or one whose card was never written: ignored by its stage)
    card = read_card(path)
    if sha256_file(path) != card.get("sha256"):
        raise InputError(
            f"{path}: checkpoint is corrupt or truncated (SHA-256 does not match its card); "
            f"delete it (and {card_path(path).name}) to retrain that stage"
        )


def check_marker(run: RunDir, stage: str) -> dict | None:
    """The stage-done marker if present and every output still hashes to it; None if absent."""
    mpath = run.marker(stage)
    if not mpath.is_file():
        return None
    try:
        marker = json.loads(mpath.read_text())
        outputs = marker["outputs"]
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        raise InputError(f"{mpath}: stage marker is not valid; delete it to rerun stage {stage!r}") from None
    for rel, digest in outputs.items():
        p = run.root / rel
        if not p.is_file():
            raise InputError(f"{p}: output of finished stage {stage!r} is missing; delete {mpath} to rerun the stage")
        if sha256_file(p) != digest:
            raise InputError(
                f"{p}: corrupt or truncated (SHA-256 differs from the one recorded when stage {stage!r} finished); "
                f"delete it and {mpath} to rerun the stage"
            )
    return marker


def write_marker(run: RunDir, stage: str, outcome: StageOutcome, wall_s: float, chash: str) -> None:
    outputs = {}
    for p in outcome.outputs.values():
        verify_checkpoint_file(p)
        outputs[rel(run, p)] = sha256_file(p)
    atomic_write_json(
        run.marker(stage),
        {
            "stage": stage,
            "status": "done",
            "outputs": outputs,
            "metric": outcome.metric,
            "wall_time_s": wall_s,
            "config_sha256": chash,
            "finished_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    )


def copy_checkpoint(src: Path, dst: Path) -> Path:
    """Copy a checkpoint and its card atomically (file first, card last)."""
    from robotmdm.learn.checkpoint import card_path

    verify_checkpoint_file(src)
    atomic_write_bytes(dst, Path(src).read_bytes())
    atomic_write_bytes(card_path(dst), card_path(src).read_bytes())
    return dst


def copy_file(src: Path, dst: Path) -> Path:
    return atomic_write_bytes(dst, Path(src).read_bytes())


def fmt(x: Any, digits: int = 3) -> str:
    try:
        return f"{float(x):.{digits}g}"
    except (TypeError, ValueError):
        return "n/a"


def steps_outcome(
    cfg: PipelineConfig, res: dict, max_steps: int | None, out: Path, outputs: dict[str, Path], metric: str
) -> StageOutcome:
    if max_steps is not None and res["steps"] < max_steps and not cfg.finish_on_budget:
        return StageOutcome({}, metric, True, f"step {res['steps']}/{max_steps}, checkpoint {out}")
    return StageOutcome(outputs, metric)


def capped_seconds(ckpt: Path, seconds: float) -> float:
    """``seconds`` [s], capped at the longest motion the diffusion checkpoint generates (max_frames / fps)."""
    from robotmdm.learn.diffusion.train_mdm import load_mdm

    model, _, _ = load_mdm(ckpt, "cpu")
    return min(seconds, model.config.max_frames / model.config.fps)


def refreshed_robotmdm(cfg: PipelineConfig, run: RunDir) -> Path | None:
    """The refresh stage's RobotMDM (row ``RobotMDM+refresh``, the one shipped), or None when it is off."""
    return run.robotmdm_refreshed if cfg.refresh.rounds > 0 else None


def open_run(cfg: PipelineConfig, run: RunDir) -> str:
    """Create or check RUN_DIR/pipeline.json; returns the config hash."""
    chash = config_hash(cfg)
    meta_path = run.root / "pipeline.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{meta_path}: not valid JSON; choose a new --out") from None
        stored = meta.get("config")
        if meta.get("config_sha256") != chash:
            # The stored config against this one as the code hashes configs now (fields made since with
            # added_later, or stripped since, drop out of both sides; JSON's lists and numbers as Python's): a folder
            # that differs in nothing resumes; without a stored config, the hashes decide.
            diff = (
                _differences(_as_json(hashed_config(stored)), _as_json(hashed_config(cfg)))
                if isinstance(stored, dict)
                else None
            )
            if diff is None or diff:
                where = f" (differs in {', '.join(diff[:4])}{', ...' if len(diff) > 4 else ''})" if diff else ""
                raise InputError(
                    f"{run.root}: holds a run of another configuration (preset {meta.get('preset')!r}){where}; "
                    f"choose a new --out for preset {cfg.name!r}"
                )
    else:
        run.root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            meta_path,
            {"format": PIPELINE_FORMAT, "preset": cfg.name, "config_sha256": chash, "config": asdict(cfg)},
        )
    return chash
