"""Physics-verified generation speed (issue #16 scope 5), in the style of bench/generate.py: seconds of
``robotmdm generate --candidates N --verify`` for one prompt, split into sampling (N motions, guidance,
all steps unless ``--steps``), ranking by the critic and verification (the best k tracked in one batch
of simulated worlds). Targets: N = 16, a 10-s motion, one prompt, <= 15 s on the 2-core CPU and <= 1 s
on the GPU.

The shipped RobotMDM, critic and policy; one warm-up call first (model loading, the sentence encoder,
Warp's kernel compile), then ``--repeats`` timed calls (median).

    python bench/generate_verified.py --steps 50 10 --out docs/bench/generate_verified_cpu.json
    python bench/generate_verified.py --steps 50 10 --precisions fp32 bf16   # and generate --bf16
    python bench/generate_verified.py --device cuda --sim-device cuda:0 --texts .gpu/texts.npz --no-encoder \\
        --prompt "<a caption in the cache>" --out $OUT/generate_verified_gpu.json

Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.app.verified import VerifiedGenerateConfig, generate_verified
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=shipped("robotmdm.pt"))
    ap.add_argument("--prompt", default="a person walks forward")
    ap.add_argument("--prompt-from", default=None, help="dataset folder: use its first test caption as the prompt")
    ap.add_argument("--texts", default=None, help="text-embedding cache holding the prompt")
    ap.add_argument("--no-encoder", action="store_true", help="cache only (the GPU machine)")
    ap.add_argument("--candidates", type=int, default=16)
    ap.add_argument("--top-k", type=int, default=4, help="candidates tracked")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--steps", type=int, nargs="+", default=[50], help="sampling steps per case")
    ap.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    ap.add_argument("--sim-device", default="cpu")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--precisions", nargs="+", choices=["fp32", "bf16"], default=["fp32"],
        help="sampling precision per case (bf16: generate --bf16)",
    )  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "generate_verified_cpu.json"))
    args = ap.parse_args(argv)
    if args.prompt_from:
        from robotmdm.robot.dataset import load_dataset

        args.prompt = next(c.captions[0] for c in load_dataset(args.prompt_from).split("test") if c.captions)
    records = []
    for steps, precision in ((s, p) for s in args.steps for p in args.precisions):
        cfg = VerifiedGenerateConfig(
            checkpoint=args.checkpoint, prompts=[args.prompt], candidates=args.candidates, verify=True,
            top_k=args.top_k, seconds=args.seconds, steps=steps, device=args.device, sim_device=args.sim_device,
            text_cache=args.texts, allow_encoder=not args.no_encoder, bf16=precision == "bf16",
        )  # fmt: skip
        t = time.perf_counter()
        generate_verified(cfg)  # warm-up
        warm = time.perf_counter() - t
        runs = []
        for _ in range(args.repeats):
            res = generate_verified(cfg)
            runs.append(res.timings_s)
        runs.sort(key=lambda r: r["total_s"])
        med = runs[len(runs) // 2]
        cert = res.motions[0].meta["certificate"]
        records.append({
            "device": args.device, "sim_device": args.sim_device, "candidates": args.candidates,
            "top_k": args.top_k, "seconds_per_motion": args.seconds, "steps": steps, "precision": precision,
            "threads": torch.get_num_threads(),
            "card": torch.cuda.get_device_name(0) if args.device.startswith("cuda") else (platform.processor()
                                                                                        or platform.machine()),
            **med, "warmup_s": warm, "repeats": args.repeats, "passed": cert["passed"],
        })  # fmt: skip
    head = f"{'device':<8}{'steps':>6}{'prec':>6}{'N':>4}{'k':>3}"
    print(head + f"{'sample s':>10}{'rank s':>8}{'verify s':>10}{'total s':>9}")
    for r in records:
        print(f"{r['device']:<8}{r['steps']:>6}{r['precision']:>6}{r['candidates']:>4}{r['top_k']:>3}{r['sample_s']:>10.2f}"
              f"{r['rank_s']:>8.2f}{r['verify_s']:>10.2f}{r['total_s']:>9.2f}")  # fmt: skip
    doc = {
        "what": "generate --candidates N --verify for one prompt: sample, rank, verify [s]", "host": platform.node(),
        "torch": torch.__version__, "prompt": args.prompt, "checkpoint": args.checkpoint, "records": records,
    }  # fmt: skip
    print(f"wrote {atomic_write_json(Path(args.out), doc)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "generate_verified"))
