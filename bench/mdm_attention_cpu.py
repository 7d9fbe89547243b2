"""MDM's self-attention on the CPU under bfloat16 (issue #16 scope 5: verified generation's sampling): PyTorch's
fused ``scaled_dot_product_attention`` against :func:`robotmdm.learn.diffusion.mdm.blocked_attention` (two matmuls
per block of motions, float32 softmax), at the denoiser's shapes (classifier-free guidance doubles the batch), in
one run. Errors are against float32 SDPA on the same inputs. Then end to end: ``generate --bf16`` of the shipped
RobotMDM, N motions of one prompt at ``--e2e-steps`` steps, with either attention (``mdm.CPU_BF16_BLOCKED_ATTENTION``)
in alternation (A B A B ...: a shared machine's drifting speed hits both), medians and their ratio.

    python bench/mdm_attention_cpu.py --out docs/bench/mdm_attention_cpu.json
    python bench/mdm_attention_cpu.py --profile --e2e-steps 0   # also: where a bf16 denoiser pass spends its time

``--profile``: torch.profiler over three passes of the shipped MDM under CPU bf16 autocast (``--profile-batch``
sequences of 300 frames), with either attention; the self-time share of the top operators goes into the JSON.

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


def profile_pass(args) -> dict:
    """Self-CPU-time shares [fraction] of the top operators over three bf16 passes of the shipped MDM, per attention."""
    from torch.profiler import ProfilerActivity, profile

    import robotmdm.learn.diffusion.mdm as mdm
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.train_mdm import load_mdm

    model, _, _ = load_mdm(shipped("mdm.pt"))
    g = torch.Generator().manual_seed(args.seed)
    B, n = args.profile_batch, 300
    x, text = (
        torch.randn(B, n, model.config.feature_dim, generator=g),
        torch.randn(B, model.config.text_dim, generator=g),
    )
    t, mask = torch.full((B,), 25), torch.ones(B, n, dtype=torch.bool)
    out = {}
    try:
        for blocked in (False, True):
            mdm.CPU_BF16_BLOCKED_ATTENTION = blocked
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                model(x, t, text, mask)  # warm-up
                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    for _ in range(3):
                        model(x, t, text, mask)
            rows = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
            total = sum(e.self_cpu_time_total for e in rows)
            out["blocked" if blocked else "sdpa"] = {
                "ms_per_pass": total / 3e3,
                "self_share": {e.key: e.self_cpu_time_total / total for e in rows[:8]},
            }
    finally:
        mdm.CPU_BF16_BLOCKED_ATTENTION = True
    return out


def end_to_end(args) -> dict:
    """Seconds of generate(..., bf16=True) with the blocked and the fused attention, alternated."""
    import robotmdm.learn.diffusion.mdm as mdm
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import generate

    def call() -> float:
        t0 = time.perf_counter()
        generate(shipped("robotmdm.pt"), [args.prompt], seconds=10.0, samples=args.e2e_motions, seed=args.seed,
                 steps=args.e2e_steps, bf16=True, progress=False, warn_unknown=False)  # fmt: skip
        return time.perf_counter() - t0

    call()  # warm-up: loading, the sentence encoder
    times: dict[bool, list[float]] = {True: [], False: []}
    try:
        for _ in range(args.e2e_repeats):
            for blocked in (True, False):
                mdm.CPU_BF16_BLOCKED_ATTENTION = blocked
                times[blocked].append(call())
    finally:
        mdm.CPU_BF16_BLOCKED_ATTENTION = True
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    return {"steps": args.e2e_steps, "motions": args.e2e_motions, "seconds_per_motion": 10.0, "prompt": args.prompt,
            "blocked_s": times[True], "sdpa_s": times[False], "blocked_median_s": med[True],
            "sdpa_median_s": med[False], "speedup": med[False] / med[True]}  # fmt: skip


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
    ap.add_argument("--e2e-steps", type=int, default=20, help="sampling steps of the end-to-end rows (0: skipped)")
    ap.add_argument("--e2e-motions", type=int, default=16, help="10-s motions per end-to-end call")
    ap.add_argument("--e2e-repeats", type=int, default=3, help="calls per attention path, alternated")
    ap.add_argument("--prompt", default="a person walks forward")
    ap.add_argument("--profile", action="store_true", help="also profile a bf16 denoiser pass with either attention")
    ap.add_argument("--profile-batch", type=int, default=32, help="sequences per profiled pass (32: 16 guided)")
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
    prof = profile_pass(args) if args.profile else None
    for name, r in (prof or {}).items():
        print(f"profile, {name} attention: {r['ms_per_pass']:.1f} ms per pass (profiled); self-time shares:")
        for op, share in r["self_share"].items():
            print(f"  {op:<52}{100 * share:>6.1f} %")
    e2e = end_to_end(args) if args.e2e_steps > 0 else None
    if e2e:
        what = f"generate --bf16, {args.e2e_motions} x 10 s, {args.e2e_steps} steps"
        print(f"{what}: fused {e2e['sdpa_median_s']:.2f} s, blocked {e2e['blocked_median_s']:.2f} s "
              f"({e2e['speedup']:.2f}x)")  # fmt: skip
    meta = {"torch": torch.__version__, "threads": torch.get_num_threads(), "cpu": platform.processor(),
            "tokens": args.tokens, "heads": args.heads, "head_dim": args.head_dim, "repeats": args.repeats}  # fmt: skip
    atomic_write_json(args.out, {"meta": meta, "rows": rows, "end_to_end": e2e, "profile": prof})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "mdm_attention_cpu"))
