"""Where Newton's time goes before its first timed step (issue 22): bench/gpu_engines.py's NewtonSim, phase by phase,
per MJCF configuration and world count: add_mjcf, replicate, finalize, the solver's set-up, the first policy step
(it compiles what the model needs), the eager rate of a few more, and on CUDA the capture of a CUDA graph of one policy
step, its first replay and the rate of a few replays: what bench/sim_throughput.py's Newton rows time.

bench/sim_throughput.py's Newton rows come after all of this, and on a fresh card the compiles dominate (session 34,
an H200: the solver's set-up took 80 s at 1,024 worlds; the shipped MJCF's first step compiles MuJoCo Warp's convex
collision kernels, which the floor-only one never needs; session 35, an H200 with a warm kernel cache: both MJCFs
stepped eagerly at 4,096 worlds within 36 s, while sim_throughput's first Newton row, which captured a graph with
``force_module_load=True`` (load every imported module: all of Newton's solvers), did not return in 270 s; the capture
no longer forces it). Prints one line per phase as it ends (a run cut short by a timeout still says where it was) and
writes the JSON after every configuration.

    python bench/newton_phases.py --device cuda:0 --worlds 1024 4096 --configs floor_only shipped

Needs newton and mujoco_warp (the GPU machine's /tmp/site; on the CPU, mujoco_warp from the devcarry bundle).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from robotmdm.robot.errors import InputError, run_reporting_user_errors  # noqa: E402

CONFIGS = ("floor_only", "shipped")


def phases(mjcf: Path, world_count: int, device: str, steps: int, graph: bool, log) -> dict:
    """Wall time [s] of each phase of bench/gpu_engines.py's NewtonSim on ``mjcf`` replicated ``world_count`` times
    with Newton's default solver (the ``shipped`` rows' DEFAULT_TUNING): the model's build, the solver's set-up, then
    gpu_engines' own timing (``time_policy_steps``): the first policy step (decimation physics steps; it compiles),
    ``steps`` eager ones, and on CUDA with ``graph`` the capture of a CUDA graph, its first replay and ``steps``
    replays (``world_steps_per_s``)."""
    from gpu_engines import DEFAULT_TUNING, EngineBenchConfig, NewtonSim, time_policy_steps

    rec: dict = {}
    t = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal t
        now = time.perf_counter()
        rec[f"{name}_s"] = now - t
        log(f"    {name}: {now - t:.2f} s")
        t = now

    NewtonSim._models.clear()  # every row builds its model: the build is one of the phases
    cfg = EngineBenchConfig(device=device, worlds=[world_count], steps=steps, cuda_graph=graph, eager_steps=steps)
    sim = NewtonSim(mjcf, world_count, DEFAULT_TUNING, cfg, lap)
    rec.update(time_policy_steps(sim, steps, cfg, log))
    log(f"    {steps} {'graph replays' if rec['cuda_graph'] else 'eager steps'}: {rec['world_steps_per_s']:,.0f} "
        "world-steps/s")  # fmt: skip
    return rec


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda:0", help="Warp device (cuda:0 or cpu)")
    ap.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096], help="world counts")
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), help=f"some of {', '.join(CONFIGS)}")
    ap.add_argument("--steps", type=int, default=4, help="policy steps timed eagerly, then as graph replays")
    ap.add_argument("--no-graph", action="store_true", help="CUDA: no graph capture (eager steps only)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "newton_phases.json")
    args = ap.parse_args(argv)
    bad = [c for c in args.configs if c not in CONFIGS]
    if bad:
        raise InputError(f"--configs: {', '.join(bad)} not among {', '.join(CONFIGS)}")
    if any(w < 1 for w in args.worlds) or args.steps < 1:
        raise InputError("--worlds and --steps must be positive")
    try:
        import mujoco_warp  # noqa: F401
        import newton  # noqa: F401
    except ImportError as err:
        raise InputError(f"needs newton and mujoco_warp: {err}") from None
    import warp as wp
    from gpu_engines import floor_only_mjcf

    from robotmdm.robot.description import MJCF_PATH

    wp.config.quiet = True
    floor = floor_only_mjcf(MJCF_PATH, Path(tempfile.mkdtemp(prefix="robotmdm_newton_phases_")))
    rows: list[dict] = []
    for w in args.worlds:
        for config in args.configs:
            print(f"  {config} at {w} worlds on {args.device}", flush=True)
            row = {"config": config, "world_count": w, "device": args.device, "newton": newton.__version__}
            try:
                mjcf = MJCF_PATH if config == "shipped" else floor
                row.update(phases(mjcf, w, args.device, args.steps, not args.no_graph, print))
            except Exception as err:  # noqa: BLE001 - record and go on to the next configuration
                row["error"] = f"{type(err).__name__}: {err}"
                print(f"    {row['error']}", flush=True)
            rows.append(row)
            atomic_write_json(args.out, {"command": "python bench/newton_phases.py " + " ".join(argv or sys.argv[1:]),
                                         "rows": rows})  # fmt: skip
    cols = ("add_mjcf", "replicate", "finalize", "solver_init", "first_step", "graph_capture", "first_graph_launch")
    rates = ("eager_world_steps_per_s", "world_steps_per_s")
    print(f"{'config':<12}{'worlds':>8}" + "".join(f"{c[:12]:>13}" for c in cols) + f"{'eager /s':>13}{'timed /s':>13}")
    for r in rows:
        cells = "".join(f"{r[c + '_s']:>12.2f}s" if c + "_s" in r else f"{'-':>13}" for c in cols)
        cells += "".join(f"{r[k]:>13,.0f}" if r.get(k) else f"{'-':>13}" for k in rates)
        print(f"{r['config']:<12}{r['world_count']:>8}{cells}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "newton_phases"))
