"""Tables 2 and 3 and Fig. 3 on the CPU for any set of checkpoints, through the pipeline's own stages.

The pipeline's ``table2``, ``table3`` and ``figures`` stages read a run folder; this script adopts the
given files into one (``--run``, ``learn.app.pipeline.adopt_checkpoints``) and runs those stages there with
a CPU-sized evaluation config:

    python bench/cpu_evaluation.py --run runs/cpu_eval --dataset runs/dataset --texts runs/texts.npz \\
        --mdm runs/cpu/mdm.pt --robotmdm runs/cpu/robotmdm.pt --evaluator runs/cpu/evaluator.pt \\
        --replications 5 --motions 256 --episodes 256

Defaults: the shipped policy and critic. Results land in ``RUN/eval`` (table2.json|md, table3.json,
realism.json) and ``RUN/figures`` (fig3_realism.png, table2.md, table3.md); a summary table is
printed. Use it when no GPU is at hand; the full protocol (R = 20, 10,000 motions, 2048 episodes)
is ``robotmdm pipeline --config full``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.app.pipeline import (
        EvaluationStageConfig,
        RefreshStageConfig,
        RunDir,
        adopt_checkpoints,
        run_pipeline,
        tiny_config,
    )
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.evaluation.table2 import Table2Config
    from robotmdm.learn.rl.track import EvaluateTrackingConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="run folder to create (links to the inputs, results)")
    ap.add_argument("--dataset", required=True, help="dataset folder (its test split)")
    ap.add_argument("--texts", required=True, help="text-embedding cache with every test caption")
    ap.add_argument("--mdm", required=True)
    ap.add_argument("--robotmdm", required=True)
    ap.add_argument("--evaluator", required=True)
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--critic", default=shipped("critic.pt"))
    ap.add_argument("--replications", type=int, default=5, help="Table 2 replications R")
    ap.add_argument("--mm-texts", type=int, default=100, help="MultiModality texts per replication")
    ap.add_argument("--mm-generations", type=int, default=10, help="MultiModality generations per text")
    ap.add_argument("--motions", type=int, default=256, help="generated motions per model for Table 3 / Fig. 3")
    ap.add_argument("--seconds", type=float, default=10.0, help="length of each generated motion [s]")
    ap.add_argument("--episodes", type=int, default=256, help="Table 3 episodes (30 s each)")
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--stages", default="table2,table3,figures", help="'refresh' is added where table3 needs it")
    ap.add_argument("--refresh-rounds", type=int, default=0, help="critic refresh rounds (0: no RobotMDM+refresh row)")
    ap.add_argument("--refresh-motions", type=int, default=256, help="generated motions per model and round")
    ap.add_argument("--refresh-worlds", type=int, default=256, help="simulated worlds of the critic's rollouts")
    ap.add_argument("--refresh-critic-minutes", type=float, default=10.0)
    ap.add_argument("--refresh-finetune-minutes", type=float, default=12.0)
    ap.add_argument("--refresh-batch-size", type=int, default=32, help="fine-tuning batch (motions)")
    args = ap.parse_args(argv)

    run = RunDir(Path(args.run))
    base = tiny_config()
    # PhysDiff projects at the second-to-last step of the sampling schedule (learn/diffusion/physdiff.py).
    from robotmdm.learn.diffusion.scheduler import DiffusionScheduler
    from robotmdm.learn.diffusion.train_mdm import load_mdm

    sched = DiffusionScheduler(load_mdm(args.mdm)[1].config)
    schedule = sched.set_timesteps(args.steps).tolist()
    physdiff_t = schedule[-2] if len(schedule) > 1 else schedule[-1]
    ev = EvaluationStageConfig(
        table2=Table2Config(
            replications=args.replications, mm_texts=args.mm_texts, mm_generations=args.mm_generations,
            batch_size=128, steps=args.steps, physdiff_timestep=physdiff_t, device="cpu",
        ),
        motions_per_model=args.motions,
        seconds=args.seconds,
        steps=args.steps,
        batch_size=128,
        device="cpu",
        tracking=EvaluateTrackingConfig(episodes=args.episodes, episode_seconds=30.0, device="cpu"),
    )  # fmt: skip
    # The refresh round on the CPU: fewer worlds and a smaller fine-tuning batch at a higher rate (the
    # settings of docs/RESULTS.md's CPU experiment), iterations bounded by the budgets.
    refresh = RefreshStageConfig(
        rounds=args.refresh_rounds, motions_per_model=args.refresh_motions, seconds=args.seconds,
        critic_minutes=args.refresh_critic_minutes, critic_iterations=100_000,
        finetune_minutes=args.refresh_finetune_minutes, finetune_steps=None,
    )  # fmt: skip
    critic = dataclasses.replace(
        base.critic, worlds=args.refresh_worlds, rollout_steps=64, max_clips=None, validate_clips=540
    )
    finetune = dataclasses.replace(
        base.finetune, batch_size=args.refresh_batch_size, lr=1e-4, ema_decay=0.9999, checkpoint_minutes=2.0,
        max_steps=None, minutes=args.refresh_finetune_minutes,
    )  # fmt: skip
    cfg = dataclasses.replace(
        base, name="cpu-evaluation", evaluation=ev, refresh=refresh, critic=critic, finetune=finetune,
        torch_threads=os.cpu_count(), finish_on_budget=True,
    )  # fmt: skip
    # The inputs are made elsewhere: adopt them as finished stages (once; a rerun keeps them).
    inputs = {
        "dataset": args.dataset, "texts": args.texts, "policy": args.policy, "critic": args.critic,
        "mdm": args.mdm, "evaluator": args.evaluator, "robotmdm": args.robotmdm,
    }  # fmt: skip
    adopt_checkpoints(cfg, run.root, {k: v for k, v in inputs.items() if not run.marker(k).is_file()})
    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    if "table3" in stages and "refresh" not in stages:
        stages = ("refresh", *stages)  # with --refresh-rounds 0 it finishes at once
    summary = run_pipeline(cfg, run.root, resume=True, stages=stages)
    return 0 if summary["stopped"] is None else 1


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    from robotmdm.robot.errors import run_reporting_user_errors

    raise SystemExit(run_reporting_user_errors(main, "cpu_evaluation"))
