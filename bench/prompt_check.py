"""One prompt, several models: what a user gets when they type it. For each model, N motions of the
prompt (seeds 0..N-1 of one batch, 50 steps, guidance 2.5), each scored by the evaluator's retrieval
(the library family whose training captions' mean embedding is nearest to the motion's: did the motion
do what was asked?) and by its joint-limit violations (fraction of frames with any joint outside its
range, as `generate` reports them in the motion's JSON). Issue 18's check: "a person claps twice
quickly" should give a clap, with joint-limit violations in < 5 % of frames.

    python bench/prompt_check.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \
        --prompt "a person claps twice quickly" --family clap --samples 8 \
        --models mdm=checkpoints/mdm.pt,robotmdm=checkpoints/robotmdm.pt

Prints one row per model and writes the JSON (--out) with every motion's family and rate.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np

from robotmdm.learn.diffusion.generate import generate
from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.evaluation.evaluator import load_evaluator
from robotmdm.learn.evaluation.paraphrases import RETRIEVAL_RULES, FamilyRetriever
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (its train captions define the families)")
    ap.add_argument("--prompt", required=True)
    ap.add_argument("--family", default=None, help="the family the prompt asks for (for the hit rate)")
    ap.add_argument("--models", default="mdm=checkpoints/mdm.pt,robotmdm=checkpoints/robotmdm.pt",
                    help="name=checkpoint,...")  # fmt: skip
    ap.add_argument("--evaluator", default=str(ROOT / "checkpoints" / "evaluator.pt"))
    ap.add_argument("--samples", type=int, default=8, help="motions per model")
    ap.add_argument("--seconds", type=float, default=10.0, help="motion length [s]")
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all 50)")
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    ap.add_argument("--text-cache", default=None, help="embedding cache (.npz)")
    ap.add_argument("--no-encoder", action="store_true", help="cache only")
    ap.add_argument("--retrieval", choices=RETRIEVAL_RULES, default="nearest", help="family rule (paraphrases.py)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "prompt_check_cpu.json"))
    args = ap.parse_args(argv)
    if args.samples < 1:
        raise InputError(f"--samples: {args.samples}, expected >= 1")

    ds = load_dataset(args.dataset)
    train = [c for c in ds.split("train") if c.captions and c.meta.get("family")]
    if not train:
        raise InputError(f"--dataset {args.dataset}: no training clips with captions and a family")
    families = sorted({c.meta["family"] for c in train})
    if args.family is not None and args.family not in families:
        raise InputError(f"--family {args.family!r}: not a family of {args.dataset} (e.g. {families[:4]})")
    cap_text = [t for c in train for t in c.captions]
    cap_family = [c.meta["family"] for c in train for _ in c.captions]
    embedder = TextEmbedder(args.text_cache, allow_encoder=not args.no_encoder)
    evaluator, _ = load_evaluator(args.evaluator, args.device)
    retrieve = FamilyRetriever(evaluator.embed_texts(embedder.embed(cap_text, "caption")), cap_family, args.retrieval)

    rows = {}
    for name, ckpt in name_value_pairs(args.models.split(","), "--models", "NAME=CHECKPOINT").items():
        t0 = time.perf_counter()
        motions = generate(
            ckpt, [args.prompt], seconds=args.seconds, samples=args.samples, seed=args.seed, guidance=args.guidance,
            device=args.device, text_cache=args.text_cache, steps=args.steps, allow_encoder=not args.no_encoder,
        )  # fmt: skip
        pred = retrieve(evaluator.embed_motions([m.features for m in motions]))
        jl = [float(m.meta["joint_limit_violation"]) for m in motions]
        rows[name] = {
            "checkpoint": ckpt,
            "guidance_interval_used": motions[0].meta["guidance_interval"],  # the model card's unless given
            "families": dict(Counter(pred).most_common()),
            "hit_rate": None if args.family is None else float(np.mean([p == args.family for p in pred])),
            "joint_limit_violation_mean": float(np.mean(jl)),
            "joint_limit_violation_max": float(np.max(jl)),
            "per_motion": [{"family": p, "joint_limit_violation": v} for p, v in zip(pred, jl)],
            "generation_s": round(time.perf_counter() - t0, 1),
        }

    hit = "hit rate" if args.family else ""
    print(f"{'model':<16}{hit:>9}{'joint-limit frames (mean, max)':>32}  families retrieved")
    for name, r in rows.items():
        h = f"{r['hit_rate']:.2f}" if r["hit_rate"] is not None else ""
        fams = ", ".join(f"{f} {n}" for f, n in r["families"].items())
        jl = f"{100 * r['joint_limit_violation_mean']:.1f} %, {100 * r['joint_limit_violation_max']:.1f} %"
        print(f"{name:<16}{h:>9}{jl:>32}  {fams}")
    write_benchmark_json(
        args.out,
        "bench/prompt_check.py",
        {
            "prompt": args.prompt,
            "family": args.family,
            "samples": args.samples,
            "seconds": args.seconds,
            "steps": args.steps or "all",
            "guidance": args.guidance,
            "seed": args.seed,
            "retrieval": args.retrieval,
            "device": args.device,
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "prompt_check"))
