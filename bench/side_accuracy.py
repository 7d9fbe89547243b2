"""Does the generator do it with the side the prompt names? Left/right accuracy per library family (issue 18).

For every test clip of a family with a side (learn/evaluation/sides.py RULES) whose caption names the side ("left",
"right", "clockwise", ...; one-arm variants only where the family has a both-arms variant), each model generates one
motion from that caption; the motion's side is read off its features by the family's rule and compared with the side
the clip was built with (its meta 'params'). The same rule on the real test clips is the reference row (it should be
1.00: the rule reads the library's own sides; tests/test_sides.py). Chance is 0.50.

    python bench/side_accuracy.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \
        --models MDM=checkpoints/mdm.pt,RobotMDM=checkpoints/robotmdm.pt --per-family 8 --seconds 5

Prints a table (family x model) and writes the JSON (--out) with every prompt's expected and generated side.
"""

from __future__ import annotations

import argparse
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from robotmdm.learn.diffusion.generate import generate_for_prompts
from robotmdm.learn.evaluation.sides import RULES, side_named_in, side_of_motion
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json

ROOT = Path(__file__).resolve().parents[1]


def side_prompts(clips, per_family: int) -> list[dict]:
    """The first ``per_family`` clips of each side family whose first caption names a side (no both-arms variant):
    [{'family', 'prompt', 'side' (as built), 'read': {'real': the side read from the clip}}] in dataset order; the
    models' sides join 'read' under their names."""
    out, count = [], defaultdict(int)
    for c in clips:
        fam, params = c.meta.get("family"), c.meta.get("params", {})
        if fam not in RULES or params.get("both") or params.get("side") not in ("left", "right") or not c.captions:
            continue
        if side_named_in(c.captions[0]) is None or count[fam] >= per_family:
            continue
        count[fam] += 1
        out.append({"family": fam, "prompt": c.captions[0], "side": params["side"],
                    "read": {"real": side_of_motion(c.features, fam)}})  # fmt: skip
    return out


def per_family_accuracy(items: list[dict], row: str) -> dict[str, float]:
    """Per family: the share of ``items`` whose side read for ``row`` ('real' or a model) is the side as built."""
    hits = defaultdict(list)
    for it in items:
        hits[it["family"]].append(it["read"][row] == it["side"])
    return {f: float(np.mean(h)) for f, h in sorted(hits.items())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (its test split: captions, meta params)")
    ap.add_argument("--models", default="MDM=checkpoints/mdm.pt,RobotMDM=checkpoints/robotmdm.pt",
                    help="NAME=CHECKPOINT,...")  # fmt: skip
    ap.add_argument("--per-family", type=int, default=8, help="prompts per family (test clips in dataset order)")
    ap.add_argument("--seconds", type=float, default=5.0, help="motion length [s]")
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all 50)")
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    ap.add_argument("--text-cache", default=None, help="embedding cache (.npz)")
    ap.add_argument("--no-encoder", action="store_true", help="cache only")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "side_accuracy_cpu.json"))
    args = ap.parse_args(argv)
    if args.per_family < 1:
        raise InputError(f"--per-family: {args.per_family}, expected >= 1")
    if not args.seconds > 0:
        raise InputError(f"--seconds: {args.seconds}, expected > 0")
    models = name_value_pairs(args.models.split(","), "--models", "NAME=CHECKPOINT")
    ds = load_dataset(args.dataset)
    items = side_prompts(ds.split("test"), args.per_family)
    if not items:
        raise InputError(f"--dataset {args.dataset}: no test clip of a side family whose caption names its side")
    prompts = [it["prompt"] for it in items]
    times = {}
    for name, ckpt in models.items():
        t0 = time.perf_counter()
        motions = generate_for_prompts(ckpt, prompts, args.seconds, args.seed, guidance=args.guidance,
                                       steps=args.steps, device=args.device, text_cache=args.text_cache,
                                       allow_encoder=not args.no_encoder)  # fmt: skip
        for it, m in zip(items, motions):
            it["read"][name] = side_of_motion(m.features, it["family"])
        times[name] = round(time.perf_counter() - t0, 1)

    rows = {"real": per_family_accuracy(items, "real")} | {n: per_family_accuracy(items, n) for n in models}
    families = list(rows["real"])
    counts = {f: sum(it["family"] == f for it in items) for f in families}
    print(f"{'family':<24}{'n':>4}" + "".join(f"{n:>12}" for n in rows))
    for f in families:
        print(f"{f:<24}{counts[f]:>4}" + "".join(f"{rows[n][f]:>12.2f}" for n in rows))
    means = {n: float(np.mean(list(r.values()))) for n, r in rows.items()}
    print(f"{'mean over families':<28}" + "".join(f"{means[n]:>12.3f}" for n in rows))
    write_benchmark_json(
        args.out,
        "bench/side_accuracy.py",
        {
            "dataset": args.dataset,
            "dataset_hash": ds.data_hash,
            "seconds": args.seconds,
            "steps": args.steps or "all",
            "guidance": args.guidance,
            "seed": args.seed,
            "device": args.device,
            "prompts_per_family": counts,
            "accuracy": rows,
            "mean_over_families": means,
            "generation_s": times,
            "per_prompt": items,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "side_accuracy"))
