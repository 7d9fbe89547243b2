"""MDM's self-attention on the CPU under bfloat16 (issue #16 scope 5: verified generation's sampling): PyTorch's
fused ``scaled_dot_product_attention`` against :func:`robotmdm.learn.diffusion.mdm.blocked_attention` (two matmuls
per block of motions, float32 softmax), at the denoiser's shapes (classifier-free guidance doubles the batch), in
one run. Errors are against float32 SDPA on the same inputs.

    python bench/mdm_attention_cpu.py --out docs/bench/mdm_attention_cpu.json

Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def median_ms(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * sorted(times)[len(times) // 2]


def variants(q32, k32, v32, chunks, blocked_attention) -> dict:
    """name -> call of each variant on one (B, heads, L, d_h) input."""
    q, k, v = q32.bfloat16(), k32.bfloat16(), v32.bfloat16()
    cases = {"sdpa fp32": lambda: F.scaled_dot_product_attention(q32, k32, v32)}
    cases["sdpa bf16"] = lambda: F.scaled_dot_product_attention(q, k, v)
    for c in chunks:
        cases[f"blocked bf16 (chunk {c})"] = lambda c=c: blocked_attention(q, k, v, None, chunk=c)
    return cases


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.diffusion.mdm import blocked_attention
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 32], help="motions per call (32: 16 guided)")
    ap.add_argument("--tokens", type=int, default=302, help="tokens per motion (300 frames + step + text)")
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--head-dim", type=int, default=64)
    ap.add_argument("--chunks", type=int, nargs="+", default=[1, 2, 4, 8], help="blocked_attention block sizes")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "mdm_attention_cpu.json"))
    args = ap.parse_args(argv)
    g = torch.Generator().manual_seed(args.seed)
    rows = []
    with torch.inference_mode():
        for B in args.batches:
            shape = (B, args.heads, args.tokens, args.head_dim)
            q32, k32, v32 = (torch.randn(shape, generator=g) for _ in range(3))
            ref = F.scaled_dot_product_attention(q32, k32, v32)
            for name, fn in variants(q32, k32, v32, args.chunks, blocked_attention).items():
                err = (fn().float() - ref).abs()
                rows.append({"batch": B, "variant": name, "ms": median_ms(fn, args.repeats),
                             "max_abs_err": float(err.max()), "rms_err": float(err.pow(2).mean().sqrt())})  # fmt: skip
            base = next(r["ms"] for r in rows if r["batch"] == B and r["variant"] == "sdpa bf16")
            for r in rows:
                if r["batch"] == B:
                    r["speedup_vs_sdpa_bf16"] = base / r["ms"]
    print(f"{'batch':>5}  {'variant':<24} {'ms':>8} {'x sdpa bf16':>11} {'max err':>9} {'rms err':>9}")
    for r in rows:
        print(f"{r['batch']:>5}  {r['variant']:<24} {r['ms']:>8.2f} {r['speedup_vs_sdpa_bf16']:>11.2f} "
              f"{r['max_abs_err']:>9.4f} {r['rms_err']:>9.5f}")  # fmt: skip
    meta = {"torch": torch.__version__, "threads": torch.get_num_threads(), "cpu": platform.processor(),
            "tokens": args.tokens, "heads": args.heads, "head_dim": args.head_dim, "repeats": args.repeats}  # fmt: skip
    atomic_write_json(args.out, {"meta": meta, "rows": rows})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "mdm_attention_cpu"))
