"""MDM's held-out loss (Eq. 6 with fixed draws) on a dataset's val split, split by defect label (issue 16).

Is a clean-data continuation (`train-mdm --data-filter clean`) overfitting, or forgetting the defective variants it
no longer trains on? For each model: learn/diffusion/train_mdm.py ``held_out_loss`` over the val clips with captions,
over those without a defect label and over those with one (the same draws per clip set for every model).

    python bench/held_out_loss.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \
        --models MDM=checkpoints/mdm.pt,clean=runs/gpu21/mdm_clean56k.pt --out docs/bench/held_out_loss_cpu.json
"""

from __future__ import annotations

import argparse

from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.diffusion.train_mdm import clean_clips, clips_from_dataset, held_out_loss, load_mdm
from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--models", default="MDM=checkpoints/mdm.pt", help="NAME=CHECKPOINT,...")
    p.add_argument("--text-cache", default=None, help="caption embedding cache (.npz); no encoder is loaded")
    p.add_argument("--split", default="val", choices=("val", "test"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="docs/bench/held_out_loss_cpu.json")
    args = p.parse_args(argv)
    clips, data_hash = clips_from_dataset(args.dataset, args.split)
    clips = [c for c in clips if c.captions]
    if not clips:
        raise InputError(f"{args.dataset}: no {args.split} clips with captions")
    models = name_value_pairs(args.models.split(","), "--models")
    sets = {"all": clips, "clean": clean_clips(clips), "defective": [c for c in clips if c.defects]}
    embedder = TextEmbedder(args.text_cache, allow_encoder=False)
    rows: dict[str, dict] = {}
    print(f"{'model':<24}" + "".join(f"{k} ({len(v)})".rjust(18) for k, v in sets.items()))
    for name, path in models.items():
        model, scheduler, card = load_mdm(path)
        rows[name] = {"checkpoint": path, "steps": card.get("steps")}
        for k, v in sets.items():
            rows[name][k] = held_out_loss(model, scheduler, v, embedder, seed=args.seed) if v else None
        print(
            f"{name:<24}" + "".join(f"{rows[name][k]:18.4f}" if rows[name][k] is not None else " " * 18 for k in sets)
        )
    write_benchmark_json(
        args.out,
        "bench/held_out_loss.py",
        {
            "dataset": args.dataset,
            "dataset_hash": data_hash,
            "split": args.split,
            "clips": {k: len(v) for k, v in sets.items()},
            "seed": args.seed,
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "held_out_loss"))
