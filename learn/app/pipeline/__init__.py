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
    export      slim exports to ship (learn/app/export.py)    -> ship/{policy,critic,mdm,robotmdm,evaluator}.pt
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

from robotmdm.learn.app.pipeline.config import (
    BUDGETED,
    PRESETS,
    REQUIRES,
    STAGES,
    EvaluationStageConfig,
    PipelineConfig,
    RefreshStageConfig,
    TextStageConfig,
    full_config,
    preset,
    tiny_config,
)  # fmt: skip
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, config_hash, verify_checkpoint_file
from robotmdm.learn.app.pipeline.runner import ADOPTABLE, adopt_checkpoints, run_pipeline, summary_text

__all__ = [
    "ADOPTABLE", "BUDGETED", "PRESETS", "REQUIRES", "STAGES", "EvaluationStageConfig", "PipelineConfig",
    "RefreshStageConfig", "RunDir", "StageOutcome", "TextStageConfig", "adopt_checkpoints", "config_hash",
    "full_config", "preset", "run_pipeline", "summary_text", "tiny_config", "verify_checkpoint_file",
]  # fmt: skip
