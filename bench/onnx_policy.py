"""Latency of one policy step of the exported ONNX policy on one CPU core (onnxruntime, batch 1),
against the torch actor it came from (target of issue 21: <= 0.2 ms per step).

    python bench/onnx_policy.py --out docs/bench/onnx_policy_cpu.json

Exports checkpoints/policy.pt to a temporary .onnx, then times ``session.run`` on one intra-op
thread (median and 95th percentile over ``--steps`` calls after a warm-up) and prints a table.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def _time(fn, steps: int) -> dict[str, float]:
    import numpy as np

    for _ in range(50):
        fn()
    t = np.empty(steps)
    for i in range(steps):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    return {"median_ms": float(np.median(t) * 1e3), "p95_ms": float(np.percentile(t, 95) * 1e3)}


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import numpy as np
    import onnxruntime
    import torch

    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.rl.onnx_policy import OPSET, OnnxPolicy, export_onnx
    from robotmdm.learn.rl.ppo.runner import load_policy
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=shipped("policy.pt"), help="ppo_policy checkpoint")
    ap.add_argument("--steps", type=int, default=2000, help="timed calls")
    ap.add_argument("--out", type=Path, default=None, help="JSON output")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        path, _ = export_onnx(args.policy, Path(tmp) / "policy.onnx")
        onnx_policy = OnnxPolicy(path, threads=1)
        ac = load_policy(args.policy)
        n = ac.obs_normalizer
        obs = (n.mean + n.std * torch.randn(1, ac.num_obs, dtype=torch.float64)).float()
        x = obs.numpy()
        rows = {
            "onnxruntime_1_thread_batch1": _time(lambda: onnx_policy.run(x), args.steps),
            "torch_1_thread_batch1": _time(lambda: ac.policy(obs), args.steps),
        }
        err = float(np.abs(onnx_policy.run(x) - ac.policy(obs).numpy()).max())
    print(f"{'runtime':32s} {'median ms':>10s} {'p95 ms':>8s}")
    for k, r in rows.items():
        print(f"{k:32s} {r['median_ms']:10.4f} {r['p95_ms']:8.4f}")
    print(f"max |onnx - torch| on this observation: {err:.2e}")
    res = {
        "policy": str(args.policy),
        "opset": OPSET,
        "onnxruntime": onnxruntime.__version__,
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "steps": args.steps,
        "results": rows,
        "max_abs_diff": err,
        "target_ms": 0.2,
    }
    if args.out:
        print(f"wrote {atomic_write_json(args.out, res)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "onnx_policy"))
