"""Generation speed: seconds per batch of ten-second motions, 50 steps, classifier-free guidance.

Batches of 1, 64 and 1024 motions on the GPU (when present) and of 1 motion on the CPU, with the
default MDM shape (random weights: the timing does not depend on the values). Each step is one
guided forward (conditional and unconditional passes batched, so 2B sequences) plus the DDPM step.
Options: ``--compile`` (torch.compile of the denoiser, mode 'max-autotune-no-cudagraphs' unless
``--cuda-graphs``, then 'reduce-overhead', which captures CUDA graphs), ``--half`` (bf16 autocast
on the GPU).

``--shipped`` adds the user's view on the CPU: ``generate()`` of one 10-s motion with each shipped model (its card's
guidance interval, projection onto the limits; float32 and ``--bf16``), end to end after a warm-up (issue 18's
one motion <= 3 s on the 2-core CPU): ``python bench/generate.py --cpu-only --cpu-batches --shipped``.

Writes docs/bench/generate.json and prints a table. CPU only: ``python bench/generate.py --cpu-only``.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "bench" / "generate.json"


def _time(fn, repeats: int, sync) -> tuple[float, float]:
    """(median, min) seconds of ``fn()`` over ``repeats`` runs after one warm-up."""
    fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], times[0]


def bench_one(device: str, batch: int, seconds: float, steps: int, repeats: int, compile_mode, half: bool) -> dict:
    from robotmdm.learn.diffusion.generate import sample_motions
    from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
    from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig

    torch.manual_seed(0)
    cfg = MDMConfig()
    model = MDM(cfg).to(device).eval()
    sched = DiffusionScheduler(SchedulerConfig(num_train_timesteps=50))
    n_frames = int(round(seconds * cfg.fps))
    emb = torch.nn.functional.normalize(torch.randn(batch, cfg.text_dim, device=device), dim=-1)
    if compile_mode is not None:
        model.forward = torch.compile(model.forward, mode=compile_mode, dynamic=False)
    g = torch.Generator(device=device).manual_seed(0)
    is_cuda = device.startswith("cuda")
    sync = torch.cuda.synchronize if is_cuda else (lambda: None)

    def run():
        return sample_motions(model, sched, emb, n_frames, 2.5, g, steps, bf16=half and is_cuda)

    t_compile = time.perf_counter()
    median, best = _time(run, repeats, sync)
    total = time.perf_counter() - t_compile
    return {
        "device": device,
        "card": torch.cuda.get_device_name(device) if is_cuda else (platform.processor() or platform.machine()),
        "threads": torch.get_num_threads(),
        "batch": batch,
        "seconds_per_motion": seconds,
        "frames": n_frames,
        "steps": steps,
        "guidance": 2.5,
        "compile": compile_mode,
        "bf16": bool(half and is_cuda),
        "s_per_batch": median,
        "s_per_batch_min": best,
        "ms_per_motion": 1000.0 * median / batch,
        "repeats": repeats,
        "wall_incl_warmup_s": total,
    }


def bench_shipped(name: str, bf16: bool, seconds: float, repeats: int, prompt: str) -> dict:
    """Seconds of ``generate()`` of one motion with checkpoints/<name> on the CPU (median after a warm-up)."""
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import generate

    def run():
        return generate(shipped(name), [prompt], seconds=seconds, progress=False, warn_unknown=False, bf16=bf16)

    median, best = _time(run, repeats, lambda: None)
    return {"device": "cpu", "card": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
            "batch": 1, "seconds_per_motion": seconds, "steps": "the model's", "compile": None, "bf16": bf16,
            "model": name, "prompt": prompt, "what": "generate() end to end", "s_per_batch": median,
            "s_per_batch_min": best, "ms_per_motion": 1000.0 * median, "repeats": repeats}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cpu-only", action="store_true", help="skip the GPU part")
    ap.add_argument("--gpu-batches", type=int, nargs="+", default=[1, 64, 1024], help="GPU batch sizes")
    ap.add_argument("--cpu-batches", type=int, nargs="*", default=[1], help="CPU batch sizes (none: skipped)")
    ap.add_argument("--shipped", action="store_true", help="also generate() one motion per shipped model on the CPU")
    ap.add_argument("--prompt", default="a person walks forward", help="prompt of the --shipped rows")
    ap.add_argument("--seconds", type=float, default=10.0, help="motion length [s]")
    ap.add_argument("--steps", type=int, default=50, help="sampling steps")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per case (after one warm-up)")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the denoiser")
    ap.add_argument("--cuda-graphs", action="store_true", help="with --compile: mode reduce-overhead (CUDA graphs)")
    ap.add_argument("--half", action="store_true", help="also time bf16 autocast on the GPU")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="JSON output")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    records = []
    for b in args.cpu_batches:
        records.append(bench_one("cpu", b, args.seconds, args.steps, args.repeats, None, False))
    if args.shipped:
        for name in ("mdm.pt", "robotmdm.pt"):
            for bf16 in (False, True):
                records.append(bench_shipped(name, bf16, args.seconds, args.repeats, args.prompt))
    if torch.cuda.is_available() and not args.cpu_only:
        modes = [None]
        if args.compile:
            modes.append("reduce-overhead" if args.cuda_graphs else "max-autotune-no-cudagraphs")
        for mode in modes:
            for half in [False] + ([True] if args.half else []):
                for b in args.gpu_batches:
                    records.append(bench_one("cuda", b, args.seconds, args.steps, args.repeats, mode, half))
    print(f"{'device':<8}{'model':<14}{'batch':>7}{'compile':>28}{'bf16':>6}{'s/batch':>10}{'ms/motion':>11}")
    for r in records:
        print(
            f"{r['device']:<8}{r.get('model', 'random'):<14}{r['batch']:>7}{str(r['compile']):>28}{str(r['bf16']):>6}"
            f"{r['s_per_batch']:>10.3f}{r['ms_per_motion']:>11.1f}"
        )
    doc = {
        "what": f"seconds per batch of {args.seconds:g}-second motions, {args.steps} denoiser steps (DDPM over an "
        f"evenly spaced schedule; DDIM costs the same per step), classifier-free guidance 2.5",
        "weights": "random (default MDMConfig shape) except the rows with a 'model' (--shipped)",
        "torch": torch.__version__,
        "host": platform.node(),
        "records": records,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from robotmdm.robot.fileio import atomic_write_json

    atomic_write_json(out, doc)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "generate"))
