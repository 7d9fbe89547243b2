"""The pipeline's configuration: one nested config per stage, and the presets ``tiny`` and ``full``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotmdm.learn.app.demo import DEMO_PROMPT
from robotmdm.learn.checkpoint import shipped
from robotmdm.learn.diffusion.finetune import FinetuneConfig
from robotmdm.learn.diffusion.mdm import MDMConfig
from robotmdm.learn.diffusion.train_mdm import TrainMDMConfig
from robotmdm.learn.evaluation.evaluator import EvaluatorConfig, TrainEvaluatorConfig
from robotmdm.learn.evaluation.table2 import Table2Config
from robotmdm.learn.rl.track import EvaluateTrackingConfig
from robotmdm.learn.rl.train_policy import TrainCriticConfig, TrainPolicyConfig
from robotmdm.robot.errors import InputError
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


BUDGETED = {"policy", "critic", "mdm", "evaluator", "robotmdm", "refresh"}
"""Stages with a wall-clock budget and their own resume."""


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
    in_the_loop: bool = False
    """The generator in the loop (issue #16 scope 3): fine-tuning runs in ``rounds`` segments of
    ``finetune_steps`` that continue one another from the pre-trained MDM; before each, motions are
    sampled from the current generator only (the real sampler, as generate), tracked in the
    randomised simulator, and the critic keeps training (warm start) on the clips plus every round's
    motions so far. Each round logs the new motions' falls, the steering critic's AUC of ranking the
    fallen ones below the others, their Realism and L_MDM (refresh/loop.json). Off: the one-shot
    refresh above (every round's fine-tune starts again from the pre-trained MDM)."""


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

    def sampling(self, text_cache: str | Path) -> dict[str, Any]:
        """Keyword arguments of ``learn.diffusion.generate.generate_for_prompts`` for these settings."""
        return {"guidance": self.guidance, "steps": self.steps, "device": self.device,
                "batch_size": self.batch_size, "text_cache": text_cache}  # fmt: skip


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

    def stage_minutes(self, stage: str) -> float | None:
        """The stage's own wall-clock budget [min] from its config (None: none)."""
        cfg = self
        own = {"policy": cfg.policy, "critic": cfg.critic, "mdm": cfg.mdm, "evaluator": cfg.evaluator}
        if stage == "robotmdm":
            return cfg.finetune.minutes
        if stage == "refresh":
            r = cfg.refresh
            if r.critic_minutes is None or r.finetune_minutes is None:
                return None
            return r.rounds * (r.critic_minutes + r.finetune_minutes)
        return own[stage].minutes if stage in own else None


def tiny_config() -> PipelineConfig:
    """Everything on the CPU in a few minutes on 2 cores: 240 library clips (Table 2's R-precision
    needs 32 test clips; the simulated stages use only the first 32 train clips), tiny networks,
    a few iterations each. Numbers are smoke-test numbers, not results."""
    from robotmdm.learn.diffusion.scheduler import SchedulerConfig
    from robotmdm.learn.rl.ppo.networks import PolicyConfig
    from robotmdm.learn.rl.ppo.runner import RunnerConfig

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
    """The GPU configuration of the shipped checkpoints: 3,600 clips, 4096 worlds, full-size models. Its finetune
    stage is the paper's Eq. 7 on every clip; the shipped RobotMDM (session 21) came from a later two-stage recipe run
    by bench/gpu_generator.sh: MDM continued on the clean clips (``train-mdm --data-filter clean``), then variant
    clean20b5ql (``data_filter='clean'``, ``critic_max_step_fraction=0.2``, ``beta=5e-4``, ``value_cap='data:0.999'``,
    ``critic_columns='lower'``, 785 steps; docs/RESULTS.md "Session 21"), kept out of this preset so that its run
    folders keep their hash.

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
        # The shipped critic's recipe (session 6, docs/CRITIC.md): 8 minibatches per epoch and 3-step PGD
        # adversarial training at 0.1 std (nudge gain 0.107 against 0.682 without, same Spearman).
        critic=TrainCriticConfig(
            worlds=4096,
            rollout_steps=64,
            device=cuda,
            minutes=8.0,
            max_iterations=300,
            num_minibatches=8,
            adversarial_eps=0.1,
            adversarial_steps=3,
        ),  # fmt: skip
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
