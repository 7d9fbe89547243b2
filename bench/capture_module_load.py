"""What a CUDA-graph capture costs when it loads every imported Warp module (issue 22, Newton's rows).

``wp.ScopedCapture(force_module_load=True)`` (Warp's default, ``wp.config.enable_graph_capture_module_load_by_default``)
loads and, with a cold kernel cache, compiles every imported module that holds Warp code before it captures. With
Newton imported that is all of its solvers, whatever the captured step launches. This script captures one launch of a
one-line kernel after ``import newton``, with the forced load and without it, and prints the wall time of each capture;
then the first and second policy steps of our simulator (``kernels.rollout.Rollout``, 4 worlds, whose first step is
its graph capture; it leaves the modules to Warp's rule since session 35) in the same process.

    WARP_CACHE_PATH=$(mktemp -d) python bench/capture_module_load.py --device cpu    # cold cache: the compile cost

Run it on a cold cache to see the compile, on a warm one to see the load; ``--rollout-only`` times only the Rollout's
steps after ``import newton`` (e.g. against kernels/rollout.py of 5ad4213, which forced the load). Writes the JSON
given by --out.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from robotmdm.robot.errors import InputError, run_reporting_user_errors  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="Warp device: cpu (Warp's CPU graphs) or cuda:0")
    ap.add_argument(
        "--rollout-only",
        action="store_true",
        help="only the Rollout's steps (the toy forced capture would load every module before them)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "capture_module_load.json")
    args = ap.parse_args(argv)
    import warp as wp

    wp.config.quiet = True  # no start-up banner and no per-module load lines
    try:
        import newton  # noqa: F401  # its solvers' modules are what the forced load finds
        import newton.solvers  # noqa: F401
    except ImportError as err:
        raise InputError(f"needs newton: {err}") from None
    try:
        wp.get_device(args.device)
    except (RuntimeError, ValueError) as err:
        raise InputError(f"--device {args.device}: {err}") from None

    @wp.kernel
    def add_one(a: wp.array(dtype=float)):
        i = wp.tid()
        a[i] = a[i] + 1.0

    a = wp.zeros(8, dtype=float, device=args.device)
    wp.launch(add_one, dim=8, inputs=[a], device=args.device)  # this module is loaded before either capture
    wp.synchronize_device(args.device)
    rows = []
    for force in (
        () if args.rollout_only else (False, True)
    ):  # unforced first: the forced load would leave nothing for it to load
        t0 = time.perf_counter()
        with wp.ScopedCapture(device=args.device, force_module_load=force) as cap:
            wp.launch(add_one, dim=8, inputs=[a], device=args.device)
        capture_s = time.perf_counter() - t0
        wp.capture_launch(cap.graph)
        wp.synchronize_device(args.device)
        rows.append({"force_module_load": force, "capture_s": capture_s})
        print(f"force_module_load={force}: capture {capture_s:.2f} s", flush=True)
    ok = abs(float(a.numpy()[0]) - (1.0 + len(rows))) < 1e-6  # one eager launch and one replay of each graph
    from robotmdm.kernels.rollout import Rollout, RolloutConfig
    from robotmdm.robot.description import load_robot

    sim = Rollout(RolloutConfig(world_count=4, device=args.device, seed=0), load_robot())
    steps_s = []
    for _ in range(2):
        t0 = time.perf_counter()
        sim.step()
        wp.synchronize_device(args.device)
        steps_s.append(time.perf_counter() - t0)
    print(f"Rollout after import newton: first step {steps_s[0]:.2f} s, second {steps_s[1]:.4f} s", flush=True)
    rec = {"device": args.device, "warp": wp.__version__, "newton": newton.__version__, "rows": rows,
           "replays_correct": ok, "rollout_first_step_s": steps_s[0], "rollout_second_step_s": steps_s[1],
           "command": "python bench/capture_module_load.py " + " ".join(argv or sys.argv[1:])}  # fmt: skip
    atomic_write_json(args.out, rec)
    print(f"wrote {args.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "capture_module_load"))
