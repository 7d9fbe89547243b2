"""Training throughput of train-mdm (steps/s, motions/s): the code path of earlier versions ("before")
against the fast path ("after", optionally "compile"), at the shipped shape (4 layers x 256) and the
paper's (8 x 512, ff 1024, 4 heads), on the CPU and on CUDA when present, in one run.

    python bench/train_mdm_throughput.py                    # cpu (+ cuda if present)
    python bench/train_mdm_throughput.py --devices cuda --seconds 20

Variants (same data, batch size, model, Eq. 6 loss; only the implementation differs):
- before: host batches (learn.training.MotionBatcher: numpy crop + pad every step), a CPU generator
  for the noise (copied to the device every step), float32, nn.TransformerEncoder, per-tensor AdamW
  and EMA, the loss read back every step: the train-mdm loop as of main 45b1124;
- after: TrainMDMConfig(fast=True): the training set resident on the device, batches, noise and
  caption drops drawn there from one device generator in 4 length buckets, the denoiser on
  scaled_dot_product_attention, bf16 autocast + fused AdamW on CUDA, multi-tensor EMA, the loss read
  back every 50 steps;
- compile: after + torch.compile of the denoiser (CUDA only by default; compile time reported apart).

Data: a few hundred clips of the procedural library (robot/library; needs mujoco to load the robot);
where mujoco is not installed (a bare GPU machine) clips with the same length range (2-10 s at 30 fps,
uniform) and random features stand in: the cost of a step depends on the lengths only, and the JSON
records which source was used. Caption embeddings are random unit vectors (no sentence encoder).
Needs torch, numpy, tqdm; not warp.

Each device's results go to docs/bench/train_mdm_throughput_<device>.json (written after every
measurement, so a time-out keeps what was measured).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import hashlib
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Import this checkout as the package robotmdm (the GPU machine has it uninstalled; here an installed one
# may point at another checkout): a link <tmp>/robotmdm -> ROOT first on sys.path.
_pkg = Path("/tmp") / f"robotmdm_pkg_{hashlib.sha1(str(ROOT).encode()).hexdigest()[:10]}"
_pkg.mkdir(exist_ok=True)
if not (_pkg / "robotmdm").exists():
    (_pkg / "robotmdm").symlink_to(ROOT)
sys.path[:0] = [str(_pkg), str(ROOT)]

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch import nn  # noqa: E402

from robotmdm.learn import training  # noqa: E402
from robotmdm.learn.diffusion import mdm as mdm_module  # noqa: E402
from robotmdm.learn.diffusion.mdm import PRESETS  # noqa: E402
from robotmdm.learn.diffusion.text_encoder import EMBED_DIM  # noqa: E402
from robotmdm.learn.diffusion.train_mdm import MDMTrainer, TrainClip, TrainMDMConfig, caption_table  # noqa: E402
from robotmdm.robot.errors import run_reporting_user_errors  # noqa: E402
from robotmdm.robot.motion import FEATURE_DIM, MOTION_FPS  # noqa: E402


def library_clips(n: int, seed: int) -> tuple[list[TrainClip], str]:
    """``n`` procedural clips (mujoco needed), else stand-ins with the library's length range."""
    try:
        import mujoco  # noqa: F401

        from robotmdm.robot.library import LibraryConfig, build_library

        clips = build_library(LibraryConfig(seed=seed, n_clips=n, workers=min(4, os.cpu_count() or 1)))
        return [TrainClip(np.asarray(c.features, np.float32), list(c.captions)) for c in clips], "procedural library"
    except ImportError:
        rng = np.random.default_rng(seed)
        out = []
        for i in range(n):
            frames = int(rng.integers(int(2 * MOTION_FPS), int(10 * MOTION_FPS) + 1))
            f = rng.normal(size=(frames, FEATURE_DIM)).astype(np.float32)
            out.append(TrainClip(f, [f"clip {i} caption {k}" for k in range(3)]))
        return out, "stand-in clips, uniform 60-300 frames (mujoco not installed)"


class _LegacyEncoder(nn.TransformerEncoder):
    """nn.TransformerEncoder as MDM built it before (same state-dict keys as mdm.Encoder)."""

    def __init__(self, d_model, num_heads, ff_dim, dropout, num_layers):
        layer = nn.TransformerEncoderLayer(
            d_model, num_heads, ff_dim, dropout, activation="gelu", batch_first=True, norm_first=True
        )
        super().__init__(layer, num_layers, norm=nn.LayerNorm(d_model), enable_nested_tensor=False)


@torch.no_grad()
def _legacy_ema_update(self, model):
    d = self.current_decay()
    for pe, p in zip(self.model.parameters(), model.parameters()):
        pe.lerp_(p.detach(), 1.0 - d)
    for be, b in zip(self.model.buffers(), model.buffers()):
        be.copy_(b)
    self.num_updates += 1


@contextlib.contextmanager
def legacy_code():
    """The denoiser's encoder and the EMA update as they were before the fast path."""
    enc, upd = mdm_module.Encoder, training.EMA.update
    mdm_module.Encoder, training.EMA.update = _LegacyEncoder, _legacy_ema_update
    try:
        yield
    finally:
        mdm_module.Encoder, training.EMA.update = enc, upd


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def measure(variant: str, shape: str, device: str, clips, table, index, batch: int, seconds: float, warmup: int):
    """Build a trainer, run ``warmup`` steps, then time steps for ``seconds``; returns a result row."""
    config = TrainMDMConfig(
        batch_size=batch, device=device, model=replace(PRESETS[shape]), fast=variant != "before",
        compile=variant == "compile", minutes=None, max_steps=None,
    )  # fmt: skip
    ctx = legacy_code() if variant == "before" else contextlib.nullcontext()
    with ctx:
        tr = MDMTrainer(config, clips, table, index, device=device)
        params = sum(p.numel() for p in tr.model.parameters())
        tr.model.train()
        if device == "cuda":
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        for _ in range(warmup):
            tr.step()
        sync(device)
        warm_s = time.perf_counter() - t0
        losses, steps = [], 0
        t0 = time.perf_counter()
        while True:
            loss = tr.step()
            if variant == "before":
                losses.append(float(loss))  # the old loop's per-step read-back
            else:
                losses.append(loss)
            steps += 1
            if steps >= 3 and time.perf_counter() - t0 >= seconds:
                break
        sync(device)
        wall = time.perf_counter() - t0
    loss_mean = float(torch.stack([torch.as_tensor(x, dtype=torch.float32).cpu() for x in losses]).mean())
    row = {
        "variant": variant,
        "shape": shape,
        "model": PRESETS[shape].to_dict(),
        "parameters": params,
        "device": device,
        "batch_size": batch,
        "steps": steps,
        "wall_s": round(wall, 3),
        "steps_per_s": steps / wall,
        "motions_per_s": steps * batch / wall,
        "warmup_steps": warmup,
        "warmup_s": round(warm_s, 2),
        "mean_loss_timed_steps": loss_mean,
    }
    if device == "cuda":
        row["peak_memory_gib"] = torch.cuda.max_memory_allocated() / 2**30
    del tr
    gc.collect()
    if device == "cuda":
        torch.cuda.empty_cache()
    return row


def hardware(device: str) -> str:
    if device == "cuda":
        return torch.cuda.get_device_name()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({torch.get_num_threads()} threads)"
    except OSError:
        pass
    return platform.processor() or "cpu"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--devices", default=None, help="comma list (default: cpu, and cuda if present)")
    ap.add_argument("--shapes", default="shipped,paper", help="MDM presets to measure")
    ap.add_argument("--variants", default=None, help="before,after,compile (default: compile on CUDA only)")
    ap.add_argument("--clips", type=int, default=300, help="training clips")
    ap.add_argument("--batch-size", type=int, default=256, help="motions per step on CUDA (the shipped run's 256)")
    ap.add_argument("--cpu-batch-size", type=int, default=16, help="motions per step on the CPU")
    ap.add_argument("--seconds", type=float, default=None, help="timed seconds per row (default cuda 15, cpu 6)")
    ap.add_argument("--warmup", type=int, default=None, help="untimed steps first (default cuda 30, cpu 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out-dir", default=str(ROOT / "docs" / "bench"), help="JSON folder")
    args = ap.parse_args()

    devices = args.devices.split(",") if args.devices else ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    t0 = time.perf_counter()
    clips, source = library_clips(args.clips, args.seed)
    data_s = time.perf_counter() - t0
    unique, index = caption_table(clips)
    rng = np.random.default_rng(args.seed)
    table = rng.normal(size=(len(unique), EMBED_DIM)).astype(np.float32)
    table = torch.from_numpy(table / np.linalg.norm(table, axis=1, keepdims=True))
    lengths = np.array([c.features.shape[0] for c in clips])
    print(f"data: {len(clips)} clips ({source}) in {data_s:.1f} s, {lengths.min()}-{lengths.max()} frames", flush=True)

    for device in devices:
        cuda = device == "cuda"
        if cuda:
            torch.backends.cuda.matmul.allow_tf32 = False  # the float32 baseline stays float32
        variants = args.variants.split(",") if args.variants else ["before", "after"] + (["compile"] if cuda else [])
        batch = args.batch_size if cuda else args.cpu_batch_size
        seconds = args.seconds if args.seconds is not None else (15.0 if cuda else 6.0)
        warmup = args.warmup if args.warmup is not None else (30 if cuda else 1)
        out = Path(args.out_dir) / f"train_mdm_throughput_{device}.json"
        doc = {
            "benchmark": "bench/train_mdm_throughput.py",
            "command": " ".join(sys.argv),
            "device": device,
            "hardware": hardware(device),
            "torch": torch.__version__,
            "data": {"clips": len(clips), "source": source, "frames_min": int(lengths.min()),
                     "frames_max": int(lengths.max()), "frames_mean": float(lengths.mean())},
            "rows": [],
        }  # fmt: skip
        for shape in args.shapes.split(","):
            for variant in variants:
                try:
                    row = measure(variant, shape, device, clips, table, index, batch, seconds, warmup)
                except Exception as err:  # a failed variant (e.g. compile) must not lose the others
                    row = {"variant": variant, "shape": shape, "device": device, "error": repr(err)[:500]}
                doc["rows"].append(row)
                base = next(
                    (r for r in doc["rows"] if r["shape"] == shape and r["variant"] == "before" and "steps_per_s" in r),
                    None,
                )
                if base is not None and "steps_per_s" in row:
                    row["speedup_vs_before"] = row["steps_per_s"] / base["steps_per_s"]
                out.parent.mkdir(parents=True, exist_ok=True)
                tmp = out.with_suffix(".json.tmp")
                tmp.write_text(json.dumps(doc, indent=2) + "\n")
                os.replace(tmp, out)
                if "error" in row:
                    print(f"{device:5s} {shape:8s} {variant:8s} FAILED {row['error']}", flush=True)
                else:
                    print(
                        f"{device:5s} {shape:8s} {variant:8s} B={batch:4d} {row['steps_per_s']:8.2f} steps/s "
                        f"{row['motions_per_s']:9.1f} motions/s  x{row.get('speedup_vs_before', 1.0):5.2f}  "
                        f"loss {row['mean_loss_timed_steps']:.3f}  (warm-up {row['warmup_s']} s)",
                        flush=True,
                    )
        print(f"wrote {out}")
    print("\n| device | shape | variant | batch | steps/s | motions/s | speed-up |")
    print("|---|---|---|---|---|---|---|")
    for device in devices:
        doc = json.loads((Path(args.out_dir) / f"train_mdm_throughput_{device}.json").read_text())
        for r in doc["rows"]:
            if "steps_per_s" in r:
                print(
                    f"| {doc['hardware']} | {r['shape']} | {r['variant']} | {r['batch_size']} | {r['steps_per_s']:.2f} "
                    f"| {r['motions_per_s']:.0f} | {r.get('speedup_vs_before', 1.0):.2f}x |"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "train_mdm_throughput"))
