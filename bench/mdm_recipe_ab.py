"""A cheap CPU proxy for MDM training-recipe questions: a tiny denoiser trained on the real dataset under several
recipes (batch size x steps), a few seeds each, compared by held-out loss (the val split, fixed draws).

Made for issue 18's "which batch for the next GPU call" (session 36): on the H100 a batch of 512 gives 1.28x the
motions per second of 256 but 0.64x the steps, so the proxy compares batch 32 x 1,500 steps with batch 64 x 960
steps (1.28x the motions). A tiny model in a short run is not the shipped one late in training; a recipe that loses
here is only a hint for the card, not a verdict.

    python bench/mdm_recipe_ab.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \\
        --arms 32:1500 64:960 --seeds 0 1 2 --out docs/bench/mdm_recipe_ab_batch_cpu.json

Every run is one torch thread; ``--parallel`` runs that many at once (processes).
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]


def parse_arm(text: str) -> tuple[int, int]:
    try:
        batch, steps = (int(v) for v in text.split(":"))
    except ValueError:
        raise InputError(f"--arms {text!r}: give BATCH:STEPS, e.g. 32:1500") from None
    if batch < 1 or steps < 1:
        raise InputError(f"--arms {text!r}: batch and steps must be >= 1")
    return batch, steps


def run_one(job: dict) -> dict:
    import torch

    from robotmdm.learn.diffusion.mdm import MDMConfig
    from robotmdm.learn.diffusion.train_mdm import TrainMDMConfig, train_mdm

    torch.set_num_threads(1)
    cfg = TrainMDMConfig(
        out=str(Path(job["work"]) / f"s{job['seed']}_b{job['batch']}_n{job['steps']}.pt"),
        dataset=job["dataset"], text_cache=job["text_cache"], allow_encoder=False, minutes=None,
        max_steps=job["steps"], batch_size=job["batch"], lr=job["lr"], ema_decay=job["ema_decay"], seed=job["seed"],
        resume=False, checkpoint_minutes=1e6, device="cpu",
        model=MDMConfig(d_model=64, num_layers=2, num_heads=4, ff_dim=128, max_frames=120),
    )  # fmt: skip
    t0 = time.perf_counter()
    res = train_mdm(cfg)
    return {
        "seed": job["seed"], "batch": job["batch"], "steps": job["steps"], "motions": job["batch"] * job["steps"],
        "val_loss": res.get("val_loss"), "train_loss_last100": res["loss"], "wall_s": time.perf_counter() - t0,
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (with a val split)")
    ap.add_argument("--text-cache", required=True, help="caption embedding cache of its captions (.npz)")
    ap.add_argument("--arms", nargs="+", default=["32:1500", "64:960"], help="recipes as BATCH:STEPS")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--ema-decay", type=float, default=0.99)
    ap.add_argument("--parallel", type=int, default=2, help="runs at once")
    ap.add_argument("--work", default="/tmp/mdm_recipe_ab", help="folder for the runs' checkpoints")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "mdm_recipe_ab_cpu.json")
    args = ap.parse_args(argv)
    arms = [parse_arm(a) for a in args.arms]
    for name in ("dataset", "text_cache"):
        if not Path(getattr(args, name)).exists():
            raise InputError(f"--{name.replace('_', '-')} {getattr(args, name)}: not found")
    Path(args.work).mkdir(parents=True, exist_ok=True)
    jobs = [
        dict(seed=s, batch=b, steps=n, lr=args.lr, ema_decay=args.ema_decay, dataset=args.dataset,
             text_cache=args.text_cache, work=args.work)
        for s in args.seeds for b, n in arms
    ]  # fmt: skip
    with ProcessPoolExecutor(max_workers=max(1, args.parallel)) as pool:
        rows = list(pool.map(run_one, jobs))
    summary = []
    print(f"{'batch':>6} {'steps':>6} {'motions':>8}  held-out loss per seed  mean")
    for b, n in arms:
        vals = [r["val_loss"] for r in rows if (r["batch"], r["steps"]) == (b, n)]
        summary.append({"batch": b, "steps": n, "val_loss_mean": float(np.mean(vals)), "val_loss": vals})
        print(f"{b:>6} {n:>6} {b * n:>8}  " + " ".join(f"{v:.4f}" for v in vals) + f"  {np.mean(vals):.4f}")
    out = {
        "benchmark": "bench/mdm_recipe_ab.py", "command": " ".join(["python", "bench/mdm_recipe_ab.py", *sys.argv[1:]]),
        "model": "MDM 2 x 64, ff 128, 4 heads, max 120 frames", "lr": args.lr, "ema_decay": args.ema_decay,
        "torch_threads_per_run": 1, "rows": rows, "summary": summary,
    }  # fmt: skip
    print(f"wrote {atomic_write_json(args.out, out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "mdm_recipe_ab"))
