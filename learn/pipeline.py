"""``robotmdm pipeline``: every stage of RobotMDM in order, into one run folder, resumable.

Stages (each reads the files of the ones before it and writes its own under ``RUN_DIR``)::

    dataset     robot/dataset.build_dataset              -> dataset/
    policy      learn/train_policy.train_policy           -> policy/model_*.pt, policy.pt (slim export)
    critic      learn/train_policy.train_motion_critic    -> critic/critic_*.pt, critic.pt (copy of the last)
    texts       learn/text_encoder.precompute_embeddings  -> texts.npz (every caption + the demo prompt)
    mdm         learn/train_mdm.train_mdm                 -> mdm.pt (+ mdm.pt.texts.npz)
    evaluator   learn/evaluator.train_evaluator           -> evaluator.pt
    robotmdm    learn/finetune.finetune                   -> robotmdm.pt (+ robotmdm.pt.texts.npz)
    refresh     critic refresh rounds (RefreshStageConfig) -> refresh/round*/, critic_refreshed.pt,
                                                             robotmdm_refreshed.pt (+ .texts.npz)
    table2      learn/table2.evaluate_table2              -> eval/table2.json|md
    table3      Table 3 on generated motions (learn/track.evaluate_tracking) and their Realism (Fig. 3)
                                                          -> eval/table3.json, eval/realism.json
    figures     render/figures.make_figures               -> figures/fig3_realism.png, table2.md, table3.md
    export      slim exports to ship (learn/export.py)    -> ship/{policy,critic,mdm,robotmdm,evaluator}.pt
                                                             (robotmdm: the refreshed one unless rounds = 0)

``--stages`` runs a subset (in this order); every stage it names needs the stages of
:data:`REQUIRES` either in the subset or already done in the run folder. Disjoint subsets can run
at the same time in one run folder (e.g. ``policy,critic`` beside ``mdm`` and ``evaluator`` on one
GPU: the simulator leaves most of the card idle); each call writes its own markers and
``summary.json`` holds the last call's view of every stage.

Bookkeeping: ``RUN_DIR/pipeline.json`` holds the preset and its config (a run folder belongs to one
config; budgets may change between calls). After a stage finishes, ``RUN_DIR/stages/<stage>.json``
(the stage-done marker) is written atomically with its outputs and their SHA-256; a stage whose marker
is present and whose outputs still hash to it is skipped; an output whose hash differs (or a checkpoint
whose hash differs from its card) stops the pipeline with one line naming the file (exit 2), never
reused. A stage without a marker but with files is partial: ``--resume`` continues it with the stage's
own resume (same output paths, ``resume=True``). With a wall-clock budget (``--minutes-per-stage``,
and the preset's ``total_minutes`` for the whole call) a stage that runs out of time keeps its
checkpoint and the pipeline stops, saying that ``--resume`` continues; ``full`` is meant to be run
as a series of such calls (one per 10-minute GPU session).

At the end (also when stopped early) a summary table (stage, status, wall time, key metric) is
printed and written atomically to ``RUN_DIR/summary.json``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from robotmdm.learn.checkpoint import shipped
from robotmdm.learn.demo import DEMO_PROMPT
from robotmdm.learn.evaluator import EvaluatorConfig, TrainEvaluatorConfig
from robotmdm.learn.finetune import FinetuneConfig
from robotmdm.learn.mdm import MDMConfig
from robotmdm.learn.table2 import Table2Config
from robotmdm.learn.track import EvaluateTrackingConfig
from robotmdm.learn.train_mdm import TrainMDMConfig
from robotmdm.learn.train_policy import TrainCriticConfig, TrainPolicyConfig
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json, sha256_file
from robotmdm.robot.library import LibraryConfig

STAGES = (
    "dataset", "policy", "critic", "texts", "mdm", "evaluator", "robotmdm", "refresh", "table2", "table3", "figures",
    "export",
)  # fmt: skip
"""Stage names in the order they run."""

REQUIRES: dict[str, tuple[str, ...]] = {
    "dataset": (),
    "policy": ("dataset",),
    "critic": ("dataset", "policy"),
    "texts": ("dataset",),
    "mdm": ("dataset", "texts"),
    "evaluator": ("dataset", "texts"),
    "robotmdm": ("dataset", "texts", "mdm", "critic"),
    "refresh": ("dataset", "texts", "policy", "critic", "mdm", "robotmdm"),
    "table2": ("dataset", "texts", "policy", "critic", "mdm", "evaluator", "robotmdm", "refresh"),
    "table3": ("dataset", "texts", "policy", "critic", "mdm", "robotmdm", "refresh"),
    "figures": ("table2", "table3"),
    "export": ("policy", "critic", "mdm", "evaluator", "robotmdm", "refresh"),
}
"""The stages whose outputs each stage reads."""

DATASET_FILES = ("motions.npz", "clips.json", "manifest.json")
"""The files of a dataset folder that its stage marker records."""

PIPELINE_FORMAT = 1


@dataclass
class TextStageConfig:
    """The text-embedding stage."""

    cache: str | None = None
    """Existing embedding cache (.npz) read first (a machine without the encoder needs every caption in it)."""
    allow_encoder: bool = True
    """Run the sentence encoder for texts missing from ``cache``."""
    extra_prompts: tuple[str, ...] = (DEMO_PROMPT,)
    """Prompts embedded besides the dataset's captions (the demo's default prompt)."""


@dataclass
class RefreshStageConfig:
    """Critic refresh, beyond the paper: further rounds of Alg. 1 on the generator's own output.

    Fine-tuning against a frozen critic (Eq. 7) steers the generator toward motions the critic
    over-rates because its rollouts never contained them (docs/RESULTS.md, "Why RobotMDM falls
    more": crouches with a shank on the ground, ranked *above* motions that track). Each round

    1. samples ``motions_per_model`` motions of ``seconds`` from train captions with MDM and with the
       current RobotMDM (the previous round's, or the robotmdm stage's);
    2. trains the critic further (warm start from the current critic, same policy and task) on
       rollouts of the dataset clips plus those motions, so the over-rated motions now carry the
       rewards the controller really gets on them;
    3. fine-tunes MDM again, from the pre-trained MDM, against the refreshed critic (Eq. 7, the
       ``finetune`` settings).

    The result is the ``RobotMDM+refresh`` row of Table 3 and the RobotMDM the export stage ships;
    the Realism columns keep using the first critic, so that the rows are scored alike.
    """

    rounds: int = 1
    """Rounds of (generate, refresh critic, fine-tune); 0 turns the stage off (no extra row, the robotmdm
    stage's model is shipped)."""
    motions_per_model: int = 512
    """Motions generated per model (MDM and the current RobotMDM) in each round, from train captions."""
    seconds: float = 10.0
    """Length of each generated motion [s] (capped at the model's max_frames)."""
    critic_minutes: float | None = 1.0
    """Critic budget per round [min] (scaled down with the rest when the call's budget is smaller)."""
    critic_iterations: int = 40
    """Critic iterations per round (each a fresh rollout of the policy's worlds), on top of the warm start
    (40 x 4096 x 64 = 10.5 M samples, about 30 s on an H100)."""
    finetune_minutes: float | None = 1.5
    """Fine-tuning budget per round [min] (about 900 steps of 256 on an H100)."""
    finetune_steps: int | None = None
    """Fine-tuning steps per round (None: the budget only)."""


@dataclass
class EvaluationStageConfig:
    """Table 2, Table 3 on generated motions, and the Realism of generated motions (Fig. 3)."""

    table2: Table2Config = field(default_factory=Table2Config)
    """Table 2 settings; dataset, checkpoints, policy, out and text cache are set by the pipeline."""
    motions_per_model: int = 10000
    """Generated motions per model for Table 3 and Fig. 3 (paper: 10,000 of 10 s), from test captions."""
    seconds: float = 10.0
    """Length of each generated motion [s] (capped at the model's max_frames)."""
    guidance: float = 2.5
    """Classifier-free guidance scale."""
    steps: int | None = None
    """Sampling steps (None: all diffusion steps)."""
    batch_size: int = 64
    """Motions per generation batch (and per critic batch)."""
    device: str = "cpu"
    """Torch device of the diffusion models and the critic."""
    tracking: EvaluateTrackingConfig = field(default_factory=EvaluateTrackingConfig)
    """Table 3 protocol (paper: 2048 episodes of 30 s)."""


@dataclass
class PipelineConfig:
    """One preset of ``robotmdm pipeline``: every stage's own config, nested.

    The pipeline sets each stage's paths (dataset, out, policy, critic, mdm, text cache), its seed
    (``seed``), ``resume=True`` and its budget (``minutes``, from ``--minutes-per-stage`` or the stage's
    own value, capped by what is left of ``total_minutes``); every other field is used as given.
    """

    name: str = "tiny"
    """Preset name (recorded in pipeline.json)."""
    seed: int = 0
    """Seed of every stage."""
    total_minutes: float | None = None
    """Wall-clock budget of one call of the whole pipeline [min]; None: none."""
    finish_on_budget: bool = False
    """A training stage stopped by its budget is finished with what it has (its outputs are written and
    later stages run) instead of partial; ``--finish-on-budget``. Not part of the run's identity."""
    torch_threads: int | None = None
    """torch.set_num_threads for this process (None: torch's default)."""
    dataset: LibraryConfig = field(default_factory=LibraryConfig)
    """Procedural motion library (robot/library)."""
    policy: TrainPolicyConfig = field(default_factory=TrainPolicyConfig)
    """PPO tracking controller."""
    critic: TrainCriticConfig = field(default_factory=TrainCriticConfig)
    """Motion critic v(m) (Alg. 1)."""
    texts: TextStageConfig = field(default_factory=TextStageConfig)
    """Caption embeddings."""
    mdm: TrainMDMConfig = field(default_factory=TrainMDMConfig)
    """Motion diffusion model."""
    evaluator: TrainEvaluatorConfig = field(default_factory=TrainEvaluatorConfig)
    """Text/motion evaluator of Table 2."""
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    """RobotMDM fine-tuning (Eq. 7)."""
    refresh: RefreshStageConfig = field(default_factory=RefreshStageConfig)
    """Critic refresh rounds after the fine-tuning (beyond the paper)."""
    evaluation: EvaluationStageConfig = field(default_factory=EvaluationStageConfig)
    """Tables 2 and 3 and Fig. 3."""


# ----------------------------------------------------------------------------------------------
# Presets
# ----------------------------------------------------------------------------------------------
def tiny_config() -> PipelineConfig:
    """Everything on the CPU in a few minutes on 2 cores: 240 library clips (Table 2's R-precision
    needs 32 test clips; the simulated stages use only the first 32 train clips), tiny networks,
    a few iterations each. Numbers are smoke-test numbers, not results."""
    from robotmdm.learn.diffusion import SchedulerConfig
    from robotmdm.learn.ppo.networks import PolicyConfig
    from robotmdm.learn.ppo.runner import RunnerConfig

    tiny_mdm = MDMConfig(d_model=32, num_layers=1, num_heads=2, ff_dim=64, dropout=0.0, max_frames=60)
    runner = RunnerConfig(
        num_steps_per_env=16,
        save_interval=1,
        tensorboard=False,
        policy=PolicyConfig(
            actor_hidden=(64, 64),
            critic_hidden=(64, 64),
            motion_encoder_start=66,
            motion_encoder_hidden=(32,),
            motion_latent_dim=16,
        ),
    )
    return PipelineConfig(
        name="tiny",
        torch_threads=1,
        dataset=LibraryConfig(n_clips=240, max_duration=6.0, workers=2),
        policy=TrainPolicyConfig(worlds=8, device="cpu", minutes=None, max_iterations=16, max_clips=32, runner=runner),
        critic=TrainCriticConfig(
            worlds=8, rollout_steps=16, device="cpu", minutes=None, max_iterations=3, max_clips=32, validate_clips=8
        ),
        mdm=TrainMDMConfig(
            minutes=None,
            max_steps=2000,
            batch_size=16,
            lr=1e-3,
            ema_decay=0.99,
            checkpoint_minutes=0.05,
            model=tiny_mdm,
            diffusion=SchedulerConfig(num_train_timesteps=10),
        ),
        evaluator=TrainEvaluatorConfig(
            minutes=None,
            max_steps=200,
            batch_size=16,
            lr=1e-3,
            checkpoint_minutes=0.05,
            model=EvaluatorConfig(hidden=32, embed_dim=32, max_frames=60),
        ),
        finetune=FinetuneConfig(
            minutes=None, max_steps=100, lr=1e-4, batch_size=8, ema_decay=0.99, checkpoint_minutes=0.05, progress=False
        ),
        refresh=RefreshStageConfig(
            motions_per_model=4,
            seconds=2.0,
            critic_minutes=None,
            critic_iterations=2,
            finetune_minutes=None,
            finetune_steps=20,
        ),  # fmt: skip
        evaluation=EvaluationStageConfig(
            table2=Table2Config(replications=2, mm_texts=4, mm_generations=10, batch_size=64, progress=False),
            motions_per_model=8,
            seconds=2.0,
            tracking=EvaluateTrackingConfig(episodes=8, episode_seconds=2.0, device="cpu", progress=False),
        ),
    )


def full_config() -> PipelineConfig:
    """The GPU configuration of the shipped checkpoints: 3,600 clips, 4096 worlds, full-size models.

    Every training stage has an 8-minute budget and the whole call 9 minutes, so each call fits a
    10-minute GPU session; run ``robotmdm pipeline --config full --resume`` until it reports done
    (or give each call a ``--stages`` subset, ``--minutes-per-stage`` and ``--finish-on-budget``, as
    bench/gpu_pipeline.sh does). The policy warm-starts from the shipped one (``policy.init``; it was
    trained from scratch for 812 PPO iterations); set ``init=None`` to start from scratch.
    The GPU machine has no sentence encoder: put the cache made here (``robotmdm embed-texts``) at
    ``texts.cache`` (default ``checkpoints/texts.npz``) before the texts stage.
    """
    cuda = "cuda:0"
    return PipelineConfig(
        name="full",
        total_minutes=9.0,
        dataset=LibraryConfig(n_clips=3600, workers=8),
        policy=TrainPolicyConfig(worlds=4096, device=cuda, minutes=8.0, max_iterations=3000, init=shipped("policy.pt")),
        critic=TrainCriticConfig(worlds=4096, rollout_steps=64, device=cuda, minutes=8.0, max_iterations=300),
        texts=TextStageConfig(cache="checkpoints/texts.npz", allow_encoder=True),
        mdm=TrainMDMConfig(minutes=8.0, max_steps=200_000, batch_size=256, device="cuda", checkpoint_minutes=2.0),
        evaluator=TrainEvaluatorConfig(minutes=8.0, max_steps=20_000, batch_size=256, device="cuda"),
        finetune=FinetuneConfig(
            minutes=8.0, max_steps=50_000, lr=3e-5, batch_size=256, device="cuda", checkpoint_minutes=2.0
        ),  # lr: 3x the default, for runs of minutes
        evaluation=EvaluationStageConfig(
            table2=Table2Config(replications=20, mm_generations=10, batch_size=1024, device="cuda"),
            motions_per_model=10_000,
            seconds=10.0,
            batch_size=1024,
            device="cuda",
            tracking=EvaluateTrackingConfig(episodes=2048, episode_seconds=30.0, device=cuda),
        ),
    )


PRESETS: dict[str, Callable[[], PipelineConfig]] = {"tiny": tiny_config, "full": full_config}


def preset(name: str) -> PipelineConfig:
    if name not in PRESETS:
        raise InputError(f"--config {name}: unknown preset; presets: {', '.join(PRESETS)}")
    return PRESETS[name]()


# ----------------------------------------------------------------------------------------------
# Run folder bookkeeping
# ----------------------------------------------------------------------------------------------
def _strip_budgets(obj: Any) -> Any:
    """The config without its budget fields (those may change between the calls of one run)."""
    if isinstance(obj, dict):
        skip = {"minutes", "total_minutes", "progress", "torch_threads", "finish_on_budget"}
        return {k: _strip_budgets(v) for k, v in obj.items() if k not in skip}
    if isinstance(obj, list | tuple):
        return [_strip_budgets(v) for v in obj]
    return obj


def config_hash(config: PipelineConfig) -> str:
    text = json.dumps(_strip_budgets(asdict(config)), sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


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


def _rel(run: RunDir, p: Path) -> str:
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


def _check_marker(run: RunDir, stage: str) -> dict | None:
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


def _write_marker(run: RunDir, stage: str, outcome: StageOutcome, wall_s: float, chash: str) -> None:
    outputs = {}
    for p in outcome.outputs.values():
        verify_checkpoint_file(p)
        outputs[_rel(run, p)] = sha256_file(p)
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


def _copy_checkpoint(src: Path, dst: Path) -> Path:
    """Copy a checkpoint and its card atomically (file first, card last)."""
    from robotmdm.learn.checkpoint import card_path

    verify_checkpoint_file(src)
    atomic_write_bytes(dst, Path(src).read_bytes())
    atomic_write_bytes(card_path(dst), card_path(src).read_bytes())
    return dst


def _copy_file(src: Path, dst: Path) -> Path:
    return atomic_write_bytes(dst, Path(src).read_bytes())


# ----------------------------------------------------------------------------------------------
# Stages
# ----------------------------------------------------------------------------------------------
def _fmt(x: Any, digits: int = 3) -> str:
    try:
        return f"{float(x):.{digits}g}"
    except (TypeError, ValueError):
        return "n/a"


def _stage_dataset(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.robot.dataset import build_dataset, read_manifest

    lib = dataclasses.replace(cfg.dataset, seed=cfg.seed)
    out, _, _ = build_dataset(run.dataset, lib, progress=False)
    m = read_manifest(out)
    files = {name: out / name for name in DATASET_FILES}
    return StageOutcome(files, f"{m['n_clips']} clips, {m['hours']:.2f} h")


def _stage_policy(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.ppo.runner import export_policy, latest_checkpoint
    from robotmdm.learn.train_policy import train_policy

    for p in run.partial_files("policy"):
        verify_checkpoint_file(p)
    c = dataclasses.replace(
        cfg.policy, dataset=str(run.dataset), out=str(run.policy_dir), seed=cfg.seed, minutes=minutes, resume=True
    )
    res = train_policy(c)
    metric = f"mean return {_fmt(res['metrics'].get('mean_return'))}, {res['iterations']} it"
    if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
        return StageOutcome(
            {}, metric, True, f"iteration {res['iterations']}/{c.max_iterations}, checkpoint {res['checkpoint']}"
        )
    last = latest_checkpoint(run.policy_dir)
    assert last is not None
    export_policy(last, run.policy)
    return StageOutcome({"policy": run.policy}, metric)


def _stage_critic(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.ppo.runner import latest_checkpoint
    from robotmdm.learn.train_policy import train_motion_critic

    for p in run.partial_files("critic"):
        verify_checkpoint_file(p)
    c = dataclasses.replace(
        cfg.critic, policy=str(run.policy), dataset=str(run.dataset), out=str(run.critic_dir), seed=cfg.seed,
        minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_motion_critic(c)
    val = res.get("validation") or {}
    metric = f"explained var {_fmt(res.get('explained_variance'))}, spearman {_fmt(val.get('spearman'))}"
    if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
        return StageOutcome(
            {}, metric, True, f"iteration {res['iterations']}/{c.max_iterations}, checkpoint {res['checkpoint']}"
        )
    last = latest_checkpoint(run.critic_dir, prefix="critic_")
    assert last is not None
    _copy_checkpoint(last, run.critic)
    return StageOutcome({"critic": run.critic}, metric)


def _stage_texts(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.text_encoder import TextEmbedder, check_texts
    from robotmdm.robot.dataset import load_dataset

    texts = list(dict.fromkeys(load_dataset(run.dataset).captions() + list(cfg.texts.extra_prompts)))
    texts = list(dict.fromkeys(check_texts(texts, "caption")))
    source = cfg.texts.cache
    if source is not None and not Path(source).is_file():
        if not cfg.texts.allow_encoder:
            raise InputError(f"{source}: text-embedding cache not found (and the encoder is disabled)")
        source = None
    # Read the source cache into memory (it is never written), embed the rest, export exactly these texts.
    embedder = TextEmbedder(None, allow_encoder=cfg.texts.allow_encoder)
    if source is not None:
        embedder.cache.merge_file(source)
    embedder.embed(texts, "caption")
    embedder.cache.export(run.texts, texts)
    return StageOutcome({"texts": run.texts}, f"{len(texts)} texts")


def _steps_outcome(
    cfg: PipelineConfig, res: dict, max_steps: int | None, out: Path, outputs: dict[str, Path], metric: str
) -> StageOutcome:
    if max_steps is not None and res["steps"] < max_steps and not cfg.finish_on_budget:
        return StageOutcome({}, metric, True, f"step {res['steps']}/{max_steps}, checkpoint {out}")
    return StageOutcome(outputs, metric)


def _stage_mdm(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.train_mdm import train_mdm

    if run.mdm.is_file():
        verify_checkpoint_file(run.mdm)
    c = dataclasses.replace(
        cfg.mdm, dataset=str(run.dataset), out=str(run.mdm), text_cache=str(run.texts), allow_encoder=False,
        seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_mdm(c)
    shipped = _copy_file(run.texts, run.root / "mdm.pt.texts.npz")  # generate's default cache
    return _steps_outcome(
        cfg, res, c.max_steps, run.mdm, {"mdm": run.mdm, "texts": shipped},
        f"loss {_fmt(res['loss'])}, {res['steps']} steps",
    )  # fmt: skip


def _stage_evaluator(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.evaluator import train_evaluator

    if run.evaluator.is_file():
        verify_checkpoint_file(run.evaluator)
    c = dataclasses.replace(
        cfg.evaluator, dataset=str(run.dataset), out=str(run.evaluator), text_cache=str(run.texts),
        allow_encoder=False, seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = train_evaluator(c)
    return _steps_outcome(
        cfg, res, c.max_steps, run.evaluator, {"evaluator": run.evaluator},
        f"loss {_fmt(res['loss'])}, {res['steps']} steps",
    )  # fmt: skip


def _stage_robotmdm(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.finetune import finetune

    if run.robotmdm.is_file():
        verify_checkpoint_file(run.robotmdm)
    c = dataclasses.replace(
        cfg.finetune, mdm=str(run.mdm), critic=str(run.critic), dataset=str(run.dataset), out=str(run.robotmdm),
        text_cache=str(run.texts), allow_encoder=False, seed=cfg.seed, minutes=minutes, resume=True,
    )  # fmt: skip
    res = finetune(c)
    shipped = _copy_file(run.texts, run.root / "robotmdm.pt.texts.npz")
    m = res["metrics"]
    metric = f"L_MDM {_fmt(m.get('l_mdm'))}, realism {_fmt(m.get('realism'))}, {res['steps']} steps"
    return _steps_outcome(cfg, res, c.max_steps, run.robotmdm, {"robotmdm": run.robotmdm, "texts": shipped}, metric)


def _stage_refresh(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    """Critic refresh rounds (:class:`RefreshStageConfig`). Each sub-step is resumable: a round's
    motions are done when ``motions.json`` lists them, its critic when ``critic.pt`` exists, its
    fine-tune when ``round.json`` exists; a budget stop inside a sub-step leaves the stage partial."""
    import numpy as np

    from robotmdm.learn.finetune import finetune
    from robotmdm.learn.ppo.runner import latest_checkpoint
    from robotmdm.learn.train_policy import train_motion_critic
    from robotmdm.robot.dataset import load_dataset

    r = cfg.refresh
    if r.rounds < 0 or r.motions_per_model < 1:
        raise InputError(
            f"refresh: rounds must be >= 0 and motions_per_model >= 1, got {r.rounds}, {r.motions_per_model}"
        )
    if r.rounds == 0:
        return StageOutcome({}, "off (rounds = 0)")
    total_own = _stage_minutes(cfg, "refresh")
    scale = None if minutes is None or total_own is None or minutes >= total_own else minutes / total_own
    t0 = time.monotonic()

    def left(own_min: float | None) -> float | None:
        """This sub-step's budget: its own (scaled to fit the call), never past the stage's budget."""
        budget = own_min if scale is None or own_min is None else own_min * scale
        if minutes is None:
            return budget
        rest = max(minutes - (time.monotonic() - t0) / 60.0, 1e-3)
        return rest if budget is None else min(budget, rest)

    captions = [c.captions[0] for c in load_dataset(run.dataset).split("train") if c.captions]
    if not captions:
        raise InputError(f"{run.dataset}: the train split has no captions")
    generator, critic = run.robotmdm, run.critic
    metric = ""
    for k in range(1, r.rounds + 1):
        rdir = run.refresh_round(k)
        done = rdir / "round.json"
        if done.is_file():
            generator, critic = rdir / "robotmdm.pt", rdir / "critic.pt"
            metric = json.loads(done.read_text()).get("metric", "")
            continue
        # 1. Motions from train captions (a seeded draw per round), MDM's and the current RobotMDM's.
        listing = rdir / "motions.json"
        if not listing.is_file():
            rng = np.random.default_rng(cfg.seed + k)
            prompts = [captions[i] for i in rng.integers(len(captions), size=r.motions_per_model)]
            e = cfg.evaluation
            files = []
            for name, ckpt in (("mdm", run.mdm), ("robotmdm", generator)):
                seconds = _capped_seconds(ckpt, r.seconds)
                for j, m in enumerate(generate_for_prompts(ckpt, prompts, seconds, e, cfg.seed + k, run.texts)):
                    files.append(m.save(rdir / "motions" / f"{name}_{j:05d}.npz").name)
            atomic_write_json(listing, {"round": k, "files": files, "generator": _rel(run, generator)})
        # 2. The critic, warm-started, on rollouts of the clips plus those motions.
        critic_out = rdir / "critic.pt"
        if not critic_out.is_file():
            for p in sorted((rdir / "critic").glob("critic_*.pt")):
                verify_checkpoint_file(p)
            c = dataclasses.replace(
                cfg.critic, policy=str(run.policy), dataset=str(run.dataset), out=str(rdir / "critic"),
                seed=cfg.seed + k, minutes=left(r.critic_minutes), resume=True, init=str(critic),
                extra_motions=str(rdir / "motions"), max_iterations=r.critic_iterations,
            )  # fmt: skip
            res = train_motion_critic(c)
            val = res.get("validation") or {}
            metric = f"round {k}: critic spearman {_fmt(val.get('spearman'))}"
            if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
                where = f"round {k} critic iteration {res['iterations']}/{c.max_iterations}"
                return StageOutcome({}, metric, True, where)
            last = latest_checkpoint(rdir / "critic", prefix="critic_")
            assert last is not None
            _copy_checkpoint(last, critic_out)
        # 3. Eq. 7 again, from the pre-trained MDM, against the refreshed critic.
        f = dataclasses.replace(
            cfg.finetune, mdm=str(run.mdm), critic=str(critic_out), dataset=str(run.dataset),
            out=str(rdir / "robotmdm.pt"), text_cache=str(run.texts), allow_encoder=False, seed=cfg.seed + k,
            minutes=left(r.finetune_minutes), max_steps=r.finetune_steps, resume=True,
        )  # fmt: skip
        if Path(f.out).is_file():
            verify_checkpoint_file(Path(f.out))
        res = finetune(f)
        m = res["metrics"]
        metric = f"round {k}: L_MDM {_fmt(m.get('l_mdm'))}, realism {_fmt(m.get('realism'))}, {res['steps']} steps"
        outcome = _steps_outcome(cfg, res, f.max_steps, Path(f.out), {}, metric)
        if outcome.partial:
            return outcome
        atomic_write_json(done, {"round": k, "metric": metric, "steps": res["steps"]})
        generator, critic = Path(f.out), critic_out
    outputs = {
        "robotmdm_refreshed": _copy_checkpoint(generator, run.robotmdm_refreshed),
        "critic_refreshed": _copy_checkpoint(critic, run.critic_refreshed),
        "texts": _copy_file(run.texts, run.root / "robotmdm_refreshed.pt.texts.npz"),
    }
    return StageOutcome(outputs, metric)


def _stage_table2(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.table2 import evaluate_table2

    run.eval_dir.mkdir(parents=True, exist_ok=True)
    refreshed = _refreshed_robotmdm(cfg, run)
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
        return _fmt(v.get("mean") if isinstance(v, dict) else v)

    metric = (
        f"R@3 MDM {cell('MDM', 'r_precision_top3')} / RobotMDM {cell('RobotMDM', 'r_precision_top3')}; "
        f"FID {cell('MDM', 'fid')} / {cell('RobotMDM', 'fid')}; "
        f"Realism {cell('MDM', 'realism')} / {cell('RobotMDM', 'realism')}"
    )
    paths = {p.suffix.lstrip("."): p for p in table2["paths"]}
    return StageOutcome({"table2_json": paths["json"], "table2_md": paths["md"]}, metric)


def _capped_seconds(ckpt: Path, seconds: float) -> float:
    """``seconds`` [s], capped at the longest motion the diffusion checkpoint generates (max_frames / fps)."""
    from robotmdm.learn.train_mdm import load_mdm

    model, _, _ = load_mdm(ckpt, "cpu")
    return min(seconds, model.config.max_frames / model.config.fps)


def _refreshed_robotmdm(cfg: PipelineConfig, run: RunDir) -> Path | None:
    """The refresh stage's RobotMDM (row ``RobotMDM+refresh``, the one shipped), or None when it is off."""
    return run.robotmdm_refreshed if cfg.refresh.rounds > 0 else None


def generate_for_prompts(
    ckpt: Path, prompts: list[str], seconds: float, e: EvaluationStageConfig, seed: int, texts: Path
) -> list:
    """One motion per entry of ``prompts`` (repeats allowed), in that order, sampled in large batches.

    One :func:`learn.generate.generate` call over the distinct prompts, each with as many samples as
    the most repeated prompt has entries (surplus samples are dropped), so the device sees batches
    of ``e.batch_size`` motions instead of one small batch per prompt.
    """
    from robotmdm.learn.generate import generate

    unique = list(dict.fromkeys(prompts))
    row = {p: k for k, p in enumerate(unique)}
    counts = {p: 0 for p in unique}
    for p in prompts:
        counts[p] += 1
    per = max(counts.values())
    motions = generate(
        ckpt, unique, seconds=seconds, samples=per, seed=seed, guidance=e.guidance, device=e.device,
        text_cache=texts, steps=e.steps, allow_encoder=False, batch_size=e.batch_size,
    )  # fmt: skip
    used = dict.fromkeys(unique, 0)
    out = []
    for p in prompts:  # motions[k * per + j] is sample j of unique[k] (prompt-major)
        out.append(motions[row[p] * per + used[p]])
        used[p] += 1
    return out


def _stage_table3(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    import numpy as np

    from robotmdm.kernels.tracking import ERROR_TERMS
    from robotmdm.learn.critic import load_critic, realism_of_motions
    from robotmdm.learn.track import evaluate_tracking
    from robotmdm.robot.dataset import load_dataset

    e = cfg.evaluation
    run.eval_dir.mkdir(parents=True, exist_ok=True)
    # Table 3 and Fig. 3: motions generated from test captions (cycled), tracked in simulation.
    test = load_dataset(run.dataset).split("test")
    captions = [c.captions[0] for c in test if c.captions]
    if not captions:
        raise InputError(f"{run.dataset}: the test split has no captions")
    prompts = [captions[k % len(captions)] for k in range(e.motions_per_model)]
    critic = load_critic(run.critic, e.device)
    rows, sets, causes = {}, {}, {}
    seconds = e.seconds
    refreshed = _refreshed_robotmdm(cfg, run)
    models = [("MDM", run.mdm), ("RobotMDM", run.robotmdm)] + ([("RobotMDM+refresh", refreshed)] if refreshed else [])
    timings = {}
    for name, ckpt in models:
        # One part file per model: a call cut short keeps the models it finished (a rerun skips them).
        part = run.eval_dir / "table3_parts" / f"{name.replace('+', '_')}.json"
        digest = sha256_file(ckpt)
        if part.is_file():
            done = json.loads(part.read_text())
            if done.get("checkpoint_sha256") == digest and done.get("motions") == e.motions_per_model:
                rows[name], causes[name], sets[name] = done["row"], done["causes"], done["realism"]
                seconds, timings[name] = done["seconds"], done["timing_s"]
                continue
        seconds = _capped_seconds(ckpt, e.seconds)
        t0 = time.monotonic()
        motions = generate_for_prompts(ckpt, prompts, seconds, e, cfg.seed, run.texts)
        feats = [m.features for m in motions]
        r = realism_of_motions(critic, feats, e.batch_size)
        sets[name] = [float(v) for v in r if np.isfinite(v)]
        t1 = time.monotonic()
        track = dataclasses.replace(e.tracking, seed=cfg.seed)
        res = evaluate_tracking(run.policy, feats, motions[0].fps, track)
        rows[name] = {k: res[k] for k in (*ERROR_TERMS, "fall_rate")}
        causes[name] = res["fall_rate_by_cause"]
        timings[name] = {"generate_and_realism": t1 - t0, "track": time.monotonic() - t1}
        print(
            f"table3: {name}: {len(feats)} motions generated and scored in {t1 - t0:.1f} s, "
            f"tracked in {timings[name]['track']:.1f} s, falls {rows[name]['fall_rate']['mean']:.4f}",
            flush=True,
        )
        atomic_write_json(
            part,
            {"checkpoint_sha256": digest, "motions": e.motions_per_model, "seconds": seconds, "row": rows[name],
             "causes": causes[name], "realism": sets[name], "timing_s": timings[name]},
        )  # fmt: skip
    note = (
        f"{e.motions_per_model} generated motions of {seconds:g} s per model from test captions, "
        f"{e.tracking.episodes} episodes of {e.tracking.episode_seconds:g} s"
        + (", randomised" if e.tracking.randomize else "")
    )
    table3 = atomic_write_json(
        run.eval_dir / "table3.json",
        {"rows": rows, "fall_rate_by_cause": causes, "note": note, "policy": str(run.policy), "timing_s": timings},
    )
    realism = atomic_write_json(run.eval_dir / "realism.json", {"sets": sets})
    names = [n for n, _ in models]
    metric = (
        f"Realism {' / '.join(names)} {' / '.join(_fmt(np.mean(sets[n])) for n in names)}; "
        f"falls {' / '.join(_fmt(rows[n]['fall_rate']['mean'], 2) for n in names)}"
    )
    return StageOutcome({"table3": table3, "realism": realism}, metric)


def _stage_export(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    """Slim copies of the five models in ``ship/``: what ``checkpoints/`` holds (copy them there)."""
    from robotmdm.learn.export import export_slim

    run.ship.mkdir(parents=True, exist_ok=True)
    outputs = {
        "policy": _copy_checkpoint(run.policy, run.ship / "policy.pt"),  # the policy stage already exported it
        "critic": _copy_checkpoint(run.critic, run.ship / "critic.pt"),
        "mdm": export_slim(run.mdm, run.ship / "mdm.pt"),
        "robotmdm": export_slim(_refreshed_robotmdm(cfg, run) or run.robotmdm, run.ship / "robotmdm.pt"),
        "evaluator": export_slim(run.evaluator, run.ship / "evaluator.pt"),
    }
    total = sum(p.stat().st_size for p in outputs.values())
    return StageOutcome(outputs, f"{len(outputs)} checkpoints, {total / 1e6:.1f} MB in {_rel(run, run.ship)}/")


def _stage_figures(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.render.figures import make_figures

    paths = make_figures(
        run.figures,
        realism=run.eval_dir / "realism.json",
        table2=run.eval_dir / "table2.json",
        table3=run.eval_dir / "table3.json",
    )
    return StageOutcome({p.name: p for p in paths}, f"{len(paths)} files in {_rel(run, run.figures)}/")


STAGE_FUNCTIONS: dict[str, Callable[[PipelineConfig, RunDir, float | None], StageOutcome]] = {
    "dataset": _stage_dataset,
    "policy": _stage_policy,
    "critic": _stage_critic,
    "texts": _stage_texts,
    "mdm": _stage_mdm,
    "evaluator": _stage_evaluator,
    "robotmdm": _stage_robotmdm,
    "refresh": _stage_refresh,
    "table2": _stage_table2,
    "table3": _stage_table3,
    "figures": _stage_figures,
    "export": _stage_export,
}
BUDGETED = {"policy", "critic", "mdm", "evaluator", "robotmdm", "refresh"}
"""Stages with a wall-clock budget and their own resume."""


def _stage_minutes(cfg: PipelineConfig, stage: str) -> float | None:
    own = {"policy": cfg.policy, "critic": cfg.critic, "mdm": cfg.mdm, "evaluator": cfg.evaluator}
    if stage == "robotmdm":
        return cfg.finetune.minutes
    if stage == "refresh":
        r = cfg.refresh
        if r.critic_minutes is None or r.finetune_minutes is None:
            return None
        return r.rounds * (r.critic_minutes + r.finetune_minutes)
    return own[stage].minutes if stage in own else None


# ----------------------------------------------------------------------------------------------
# The pipeline
# ----------------------------------------------------------------------------------------------
def _open_run(cfg: PipelineConfig, run: RunDir) -> str:
    """Create or check RUN_DIR/pipeline.json; returns the config hash."""
    chash = config_hash(cfg)
    meta_path = run.root / "pipeline.json"
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{meta_path}: not valid JSON; choose a new --out") from None
        if meta.get("config_sha256") != chash:
            raise InputError(
                f"{run.root}: holds a run of another configuration (preset {meta.get('preset')!r}); "
                f"choose a new --out for preset {cfg.name!r}"
            )
    else:
        run.root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(
            meta_path,
            {"format": PIPELINE_FORMAT, "preset": cfg.name, "config_sha256": chash, "config": asdict(cfg)},
        )
    return chash


ADOPTABLE = ("policy", "critic", "mdm", "evaluator", "robotmdm", "dataset", "texts")
"""Stages whose output may be brought in from elsewhere (``--adopt``): a checkpoint, the text cache
(a file) or a dataset folder (linked, not copied)."""


def adopt_checkpoints(config: PipelineConfig, out: str | Path, adopt: dict[str, str]) -> list[str]:
    """Bring existing outputs into a run folder as finished stages, e.g. the shipped policy and
    critic (``--adopt policy=checkpoints/policy.pt,critic=checkpoints/critic.pt``), so that later
    stages use them. Checkpoints are copied and checked against their cards, a text cache is copied,
    a dataset folder is linked; an already finished stage is an error."""
    run = RunDir(Path(out))
    chash = _open_run(config, run)
    dst_of = {"policy": run.policy, "critic": run.critic, "mdm": run.mdm, "evaluator": run.evaluator,
              "robotmdm": run.robotmdm}  # fmt: skip
    done = []
    for stage, src in adopt.items():
        if stage not in ADOPTABLE:
            raise InputError(f"--adopt {stage}=...: only {', '.join(ADOPTABLE)} can be adopted")
        found = Path(src).is_dir() if stage == "dataset" else Path(src).is_file()
        if not found:
            raise InputError(f"--adopt {stage}={src}: {'folder' if stage == 'dataset' else 'file'} not found")
        if _check_marker(run, stage) is not None:
            raise InputError(f"--adopt {stage}: stage {stage!r} is already done in {run.root}")
        if stage == "dataset":
            if not (Path(src) / "manifest.json").is_file():
                raise InputError(f"--adopt dataset={src}: not a dataset folder (no manifest.json)")
            if run.dataset.is_symlink() or run.dataset.exists():
                raise InputError(f"--adopt dataset: {run.dataset} exists; choose a new --out")
            run.dataset.symlink_to(Path(src).resolve(), target_is_directory=True)
            outputs = {name: run.dataset / name for name in DATASET_FILES}
        elif stage == "texts":
            outputs = {"texts": _copy_file(Path(src), run.texts)}
        else:
            outputs = {stage: _copy_checkpoint(Path(src), dst_of[stage])}
        _write_marker(run, stage, StageOutcome(outputs, f"adopted {src}"), 0.0, chash)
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
    chash = _open_run(cfg, run)
    for stage in stages:
        for req in REQUIRES[stage]:
            if req not in stages and _check_marker(run, req) is None:
                raise InputError(
                    f"stage {stage!r} needs stage {req!r}, which is not done in {run.root}; add it to --stages"
                )
    t_start = time.monotonic()
    rows: list[dict[str, Any]] = []
    stopped: str | None = None
    for stage in STAGES:
        if stage not in stages:
            continue
        marker = _check_marker(run, stage)
        if marker is not None:
            rows.append({"stage": stage, "status": "skipped", "wall_time_s": 0.0, "metric": marker.get("metric", "")})
            continue
        if stage in BUDGETED and not resume:
            started = run.partial_files(stage)
            if started:
                raise InputError(
                    f"{started[-1]}: stage {stage!r} was started and not finished; pass --resume to continue it"
                )
        minutes = minutes_per_stage if minutes_per_stage is not None else _stage_minutes(cfg, stage)
        if cfg.total_minutes is not None:
            left = cfg.total_minutes - (time.monotonic() - t_start) / 60.0
            if left < 0.25:
                stopped = f"the call's budget of {cfg.total_minutes:g} min is spent before stage {stage!r}"
                break
            if stage in BUDGETED:
                minutes = left if minutes is None else min(minutes, left)
        echo(f"pipeline: stage {stage} ...")
        t0 = time.monotonic()
        outcome = STAGE_FUNCTIONS[stage](cfg, run, minutes if stage in BUDGETED else None)
        wall = time.monotonic() - t0
        if outcome.partial:
            rows.append({"stage": stage, "status": "partial", "wall_time_s": wall, "metric": outcome.metric})
            stopped = f"stage {stage!r} ran out of its budget at {outcome.message}"
            break
        _write_marker(run, stage, outcome, wall, chash)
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
