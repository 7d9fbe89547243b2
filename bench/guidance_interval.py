"""Where along the reverse chain the guidance matters: Table 2's metrics of one generated set per (model, setting).

A setting is ``S`` (guidance scale S at every step) or ``S@LO:HI`` (scale S only at the steps whose noise fraction
(t + 1) / T lies in (LO, HI], the conditional prediction elsewhere: ``generate --guidance-interval LO HI``;
Kynkaanniemi et al. 2024). For each model and setting: one motion per test clip (the first ``--max-motions`` test
clips with captions, each clip's caption drawn once with ``--seed`` and kept for every setting; the clip's length;
the same sampling seed for every setting), embedded by the evaluator: R-precision top 1-3, FID against the clips,
MultiModal distance, Diversity (learn/evaluation/metrics.py ``protocol_metrics``, one replication), and the
sampling time. Rows are written as they finish; a second run with the same --out and protocol skips the rows it
holds (--budget-min stops between rows). ``--project-limits`` scores the same samples a second time projected onto
the joint limits (rows ``NAME SETTING+limits``, ``generate --project-limits``); every row records its joint-limit
frames.

    python bench/guidance_interval.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \\
        --models MDM=checkpoints/mdm.pt --settings 2.5 2.5@0.5:1 --max-motions 256 \\
        --out docs/bench/guidance_interval_cpu.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.learn.diffusion.generate import (
    fast_matmul,
    joint_limit_violation,
    project_onto_limits_many,
    sample_motions,
    sampling_generator,
)
from robotmdm.learn.diffusion.scheduler import check_guidance_interval, guidance_at
from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.learn.evaluation import metrics
from robotmdm.learn.evaluation.evaluator import load_evaluator
from robotmdm.learn.evaluation.table2 import load_test_clips, sample_in_length_order
from robotmdm.robot.description import load_robot
from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json

SAMPLING_SEED = 1234
"""Seed of every setting's sampling noise (the same draws for each setting of a model)."""


def parse_setting(text: str) -> tuple[float, tuple[float, float] | None]:
    """'2.5' -> (2.5, None); '2.5@0.5:1' -> (2.5, (0.5, 1.0))."""
    scale, _, interval = text.partition("@")
    try:
        s = float(scale)
        lo_hi = tuple(float(v) for v in interval.split(":")) if interval else None
    except ValueError:
        raise InputError(f"--settings: {text!r} is not S or S@LO:HI (e.g. 2.5 or 2.5@0.5:1)") from None
    if not np.isfinite(s):
        raise InputError(f"--settings: {text!r}: the scale must be finite")
    return s, check_guidance_interval(lo_hi, f"--settings {text!r}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True, help="dataset folder (its test split)")
    p.add_argument("--models", nargs="+", default=["MDM=checkpoints/mdm.pt"], help="NAME=CHECKPOINT ...")
    p.add_argument("--settings", nargs="+", default=["2.5", "2.5@0.5:1"], help="S or S@LO:HI ...")
    p.add_argument("--evaluator", default="checkpoints/evaluator.pt")
    p.add_argument("--text-cache", required=True, help="caption embedding cache (.npz); no encoder is loaded")
    p.add_argument("--max-motions", type=int, default=256, help="first N test clips with captions")
    p.add_argument("--batch-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=0, help="seed of the caption draw and the metrics' random pairs")
    p.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    p.add_argument("--budget-min", type=float, default=None, help="stop between rows after this many minutes")
    p.add_argument(
        "--project-limits", action="store_true",
        help="also score each row's motions projected onto the joint limits (rows 'NAME SETTING+limits': generate "
        "--project-limits), from the same samples",
    )  # fmt: skip
    p.add_argument("--out", default="docs/bench/guidance_interval_cpu.json")
    args = p.parse_args(argv)
    if args.max_motions < metrics.R_PRECISION_BATCH:
        raise InputError(f"--max-motions: R-precision needs at least {metrics.R_PRECISION_BATCH}")
    settings = {s: parse_setting(s) for s in args.settings}
    models = name_value_pairs(args.models, "--models", "NAME=CHECKPOINT")
    dev = torch.device(args.device)
    evaluator, _ = load_evaluator(args.evaluator, dev)
    clips = load_test_clips(args.dataset)[: args.max_motions]
    if len(clips) < metrics.R_PRECISION_BATCH:
        raise InputError(f"{args.dataset}: {len(clips)} test clips with captions; R-precision needs 32")
    rng = np.random.default_rng(args.seed)
    captions = [c.captions[rng.integers(len(c.captions))] for c in clips]
    emb = TextEmbedder(args.text_cache, allow_encoder=False).embed(captions, "caption")
    text_eval = evaluator.embed_texts(emb)
    protocol = {"dataset": args.dataset, "max_motions": len(clips), "seed": args.seed, "evaluator": args.evaluator}
    out = Path(args.out)
    rows: dict[str, dict] = {}
    if out.is_file():
        old = json.loads(out.read_text())
        if old.get("protocol") == protocol:
            rows = old.get("rows", {})
    t_start = time.monotonic()
    wanted = ("", "+limits") if args.project_limits else ("",)
    todo = [(m, s) for m in models for s in settings if any(f"{m} {s}{v}" not in rows for v in wanted)]
    joint_range = load_robot().joint_range
    loaded: dict[str, tuple] = {}  # model name -> (model, scheduler, clip lengths, reference embeddings)
    bar = tqdm(todo, desc="guidance settings", unit="row")
    for done, (name, setting) in enumerate(bar):
        if args.budget_min is not None and time.monotonic() - t_start > 60 * args.budget_min:
            print(f"budget of {args.budget_min} min spent; {len(todo) - done} row(s) left for the next run")
            break
        bar.set_postfix_str(f"{name} {setting}")
        if name not in loaded:
            model, sched, _ = load_mdm(models[name], dev)
            mf = min(evaluator.config.max_frames, model.config.max_frames)
            feats = [c.features[:mf] for c in clips]
            loaded = {name: (model, sched, np.array([f.shape[0] for f in feats]), evaluator.embed_motions(feats))}
        model, sched, lengths, ref = loaded[name]
        scale, interval = settings[setting]
        sched.set_timesteps(None)
        T = sched.config.num_train_timesteps
        guided = sum(guidance_at(t, T, scale, interval) != 1.0 for t in sched.timesteps.tolist())
        t0 = time.perf_counter()

        def sampler(e, f, g, ln, model=model, sched=sched, scale=scale, interval=interval):
            return sample_motions(model, sched, e, f, scale, g, lengths=ln, guidance_interval=interval)

        with fast_matmul(dev):
            text, g = torch.from_numpy(emb).to(dev), sampling_generator(SAMPLING_SEED, dev)
            motions = sample_in_length_order(sampler, text, lengths, args.batch_size, g)
        sample_s = time.perf_counter() - t0
        variants = {"": motions}
        if args.project_limits:  # the same samples projected onto the joint limits (generate --project-limits)
            fps = model.config.fps
            variants["+limits"] = [f for f, _ in project_onto_limits_many(motions, fps)]
        for tag, fs in variants.items():
            rng_metrics = np.random.default_rng(args.seed)
            res = metrics.protocol_metrics(text_eval, evaluator.embed_motions(fs), ref, rng_metrics)
            rows[f"{name} {setting}{tag}"] = {
                "model": name, "checkpoint": models[name], "setting": setting + tag, "guidance": scale,
                "guidance_interval": list(interval) if interval else None, "guided_steps": int(guided),
                "steps": len(sched.timesteps), "sample_s": sample_s, "projected": bool(tag),
                "joint_limit_frames_mean": float(np.mean([joint_limit_violation(f, joint_range) for f in fs])), **res,
            }  # fmt: skip
        write_benchmark_json(out, "bench/guidance_interval.py", {"protocol": protocol, "rows": rows})
    print(f"{'model':<12}{'setting':<14}{'guided':>7}{'R top-3':>9}{'FID':>8}{'MM dist':>9}{'Divers.':>9}{'time':>9}")
    for r in rows.values():
        full = rows.get(f"{r['model']} {r['guidance']:g}")
        speed = f" ({full['sample_s'] / r['sample_s']:.2f}x)" if full and r is not full else ""
        print(
            f"{r['model']:<12}{r['setting']:<14}{r['guided_steps']:>4}/{r['steps']:<2}{r['r_precision_top3']:>9.3f}"
            f"{r['fid']:>8.3f}{r['multimodal_dist']:>9.3f}{r['diversity']:>9.2f}{r['sample_s']:>8.0f}s{speed}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "guidance_interval"))
