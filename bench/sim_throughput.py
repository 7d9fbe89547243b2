"""Simulator throughput: our Warp kernels vs MuJoCo Warp, Newton's SolverMuJoCo and MuJoCo C, plus a robustness run.

world-steps/s = physics steps x worlds / s; env-steps/s = policy steps (decimation 5) x worlds / s.
All engines load robot/assets/biped.xml, run dt = 4 ms with decimation 5 and capture the policy
step in a CUDA graph on GPU. MuJoCo Warp and Newton run in three configurations each (as shipped,
floor contacts only, solver tuned at equal accuracy: bench/gpu_engines.py states them), and our
records carry the ratio to each engine's fastest. MuJoCo C (``mj_step``, one thread, CPU) is the
CPU reference.

Robustness: 10^6 world-steps with random actions, full randomisation and pushes; reports the NaN
resets (target 0) and device memory before / after.

Writes docs/bench/sim_throughput.json (one record per engine, device, card, world count) and
prints a table. CPU smoke run: ``python bench/sim_throughput.py --device cpu --quick``. On the CPU
every row is the best of 3 runs, our per-kernel path (the CUDA one) is timed beside the fused CPU
path, and MuJoCo C at the start and the end of the run; each record has the load average. On CUDA a
``roofline-estimate`` record (bench/roofline.py) gives FLOPs and bytes per world-step, and each of
our rows its fraction of the H100's limits.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "bench" / "sim_throughput.json"
GPU_WORLDS = (1024, 4096, 16384)
CPU_WORLDS = (1, 16, 64)


@dataclass
class BenchConfig:
    """Command-line configuration of the benchmark."""

    device: str
    """'cpu' or 'cuda' (or 'cuda:N')."""
    worlds: list[int]
    """World counts to time."""
    steps: int
    """Policy steps timed per measurement (after warm-up)."""
    repeats: int = 1
    """Timed measurements per engine and world count; the best is reported (3 on the CPU)."""
    decimation: int = 5
    """Physics steps per policy step."""
    dt: float = 0.004
    """Physics timestep [s]."""
    robustness_world_steps: int = 1_000_000
    """World-steps of the robustness run (0 skips it)."""
    newton: bool = True
    """Also time Newton's SolverMuJoCo (bench/gpu_engines.py: three configurations)."""
    mujoco_warp: bool = True
    """Also time MuJoCo Warp directly (bench/gpu_engines.py: three configurations)."""
    engine_worlds: list[int] | None = None
    """World counts of MuJoCo Warp and Newton (None: ``worlds`` on CUDA, none on the CPU, where both
    run too but slowly and compile ~1 min on first use: ask for them with --engine-worlds)."""
    accuracy_worlds: int = 64
    """Worlds of the equal-accuracy check of the tuned solver settings."""
    accuracy_steps: int = 50
    """Policy steps of the equal-accuracy check."""
    block_sweep: bool = False
    """On CUDA, also time the no-self-collision path at 32, 64 and 128 threads per block."""
    paths: tuple[str, ...] | None = None
    """Our step paths to time (names of OUR_PATHS; None: every path of the device). A run for the other engines'
    rows keeps only what their ratios need, e.g. ('default', 'no-self-collision'): Newton's rows then get the time
    the other paths' compiles and timings take (session 33's call ran out in Newton's tuning)."""
    engine_graph: bool = True
    """MuJoCo Warp and Newton: time CUDA-graph replays (False: eager launches; every row records its eager rate of a
    few steps before the capture either way)."""
    out: Path = DEFAULT_OUT
    """JSON output path."""


def _device_name(device: str) -> str:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        return str(d.name)
    return platform.processor() or platform.machine()


def _memory_mb(device: str) -> float | None:
    import warp as wp

    d = wp.get_device(device)
    if d.is_cuda:
        try:
            return float(wp.get_mempool_used_mem_current(d)) / 2**20
        except Exception:
            return None
    try:  # current resident set size (Linux), else the peak
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


OUR_PATHS = {
    "default": {},
    "per-kernel": dict(solver="dense", fused_step=False, cpu_graph=False),
    "fused-tree": dict(solver="tree", fused_step=True),
    "no-self-collision": dict(self_collision=False),
    "block256": dict(block_dim=256),
    "no-self-collision-block256": dict(self_collision=False, block_dim=256),
    "fused-tree-no-self-collision": dict(solver="tree", fused_step=True, self_collision=False),
    "tree-no-self-collision": dict(solver="tree", fused_step=False, self_collision=False),
    **{f"no-self-collision-block{b}": dict(self_collision=False, block_dim=b) for b in (32, 64, 128)},
}
"""Step paths of our rollout that the benchmark times: 'default' (the device's own: the fused tree step
on the CPU, the per-kernel dense one on CUDA), 'per-kernel' (the CUDA path, uncaptured: on the CPU the
path before issue 22), 'fused-tree' (the CPU's fused kernel on CUDA, one thread per world),
'no-self-collision' (the default path without the once-per-policy-step self-collision check: what the
tracking environment runs since it reads none of it, and the contact set of MuJoCo Warp's and Newton's
floor-only configuration); '*block256': the same with every kernel launched at Warp's default of 256 threads per
CUDA block, as all launches were before kernels.warp_util.launch picked the block size from the world count and
the card's SMs (kernels.warp_util.block_dim_for), timed beside on CUDA; 'fused-tree-no-self-collision': the fused
tree step with the tracking env's contact set, and 'tree-no-self-collision' the tree-sparse solver in the per-kernel
path (its own kernel for kinematics and contact, one for actuators, dynamics and integration); with
``--block-sweep`` the no-self-collision path at 32, 64 and 128 threads per block too (which size is best per world
count: the rule of block_dim_for)."""
OUR_ENGINES = tuple("robotmdm-warp" + ("" if k == "default" else f"-{k}") for k in OUR_PATHS)
"""Engine names of our step paths' records (the robustness run's is not among them)."""


def bench_ours(cfg: BenchConfig, world_count: int, path_name: str = "default") -> dict:
    """Our rollout, randomised, default targets, on the step path ``path_name`` (:data:`OUR_PATHS`)."""
    from robotmdm.kernels.warp_util import set_block_dim

    path = dict(OUR_PATHS[path_name])
    set_block_dim(path.pop("block_dim", None))
    try:
        return _bench_rollout(cfg, world_count, path_name, path)
    finally:
        set_block_dim(None)


def _bench_rollout(cfg: BenchConfig, world_count: int, path_name: str, path: dict) -> dict:
    import warp as wp

    from robotmdm.kernels.rollout import Rollout, RolloutConfig, integrator_solver
    from robotmdm.kernels.warp_util import block_dim_for

    sim = Rollout(
        RolloutConfig(
            world_count=world_count,
            dt=cfg.dt,
            decimation=cfg.decimation,
            device=cfg.device,
            randomize=True,
            seed=0,
            **path,
        )
    )
    targets = wp.array(
        np.tile(sim.robot.default_joint_pos, (world_count, 1)).astype(np.float32), dtype=wp.float32, device=sim.device
    )
    for _ in range(2):  # compile, capture the graph
        sim.step(targets)
    wp.synchronize_device(sim.device)
    elapsed = float("inf")
    for _ in range(max(cfg.repeats, 1)):
        t0 = time.perf_counter()
        for _ in range(cfg.steps):
            sim.step(targets)
        wp.synchronize_device(sim.device)
        elapsed = min(elapsed, time.perf_counter() - t0)
    env_steps = cfg.steps * world_count / elapsed
    rec = {
        "engine": "robotmdm-warp" if path_name == "default" else f"robotmdm-warp-{path_name}",
        "world_steps_per_s": env_steps * cfg.decimation,
        "env_steps_per_s": env_steps,
        "nan_resets": int(sim.nan_reset_total.numpy()[0]),
        "cuda_graph": bool(sim.device.is_cuda and sim.config.cuda_graph),
        "block_dim_per_world_launch": block_dim_for(sim.device, world_count) if sim.device.is_cuda else None,
    }
    if sim.device.is_cpu:
        rec["cpu_graph"] = bool(sim.config.cpu_graph)
    rec["step_path"] = "fused" if sim.fused_step_active else "per-kernel"
    rec["solver"] = integrator_solver(sim)
    return rec


def bench_mujoco_c(cfg: BenchConfig) -> dict:
    import mujoco

    from robotmdm.robot.description import load_robot

    robot = load_robot()
    m = robot.mujoco_model()
    m.opt.timestep = cfg.dt
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    rng = np.random.default_rng(0)
    # At least 5,000 steps (20 s simulated) per measurement, best of cfg.repeats.
    physics_steps = max(cfg.steps * cfg.decimation, 5000)
    ctrl = robot.default_joint_pos + rng.normal(0.0, 0.05, (physics_steps // cfg.decimation + 1, robot.joint_count))
    elapsed = float("inf")
    for _ in range(max(cfg.repeats, 1)):
        mujoco.mj_resetDataKeyframe(m, d, 0)
        t0 = time.perf_counter()
        for i in range(physics_steps):
            if i % cfg.decimation == 0:
                d.ctrl[:] = ctrl[i // cfg.decimation]
            mujoco.mj_step(m, d)
        elapsed = min(elapsed, time.perf_counter() - t0)
    return {
        "engine": "mujoco-C-mj_step",
        "world_steps_per_s": physics_steps / elapsed,
        "env_steps_per_s": physics_steps / elapsed / cfg.decimation,
        "threads": 1,
    }


def robustness(cfg: BenchConfig, world_count: int) -> dict:
    """Random actions within the joint ranges, full randomisation with pushes; count NaN resets.

    At least ``robustness_world_steps`` world-steps and at least two 5-s episodes per world (so that
    pushes, falls and resets all happen). Memory is read before the rollout is built, after its
    first episode (the steady state) and at the end: ``memory_growth_mb`` = end - first episode.
    """
    import warp as wp

    from robotmdm.kernels.randomization import RandomizationConfig
    from robotmdm.kernels.rollout import Rollout, RolloutConfig

    mem_before = _memory_mb(cfg.device)
    sim = Rollout(
        RolloutConfig(
            world_count=world_count,
            dt=cfg.dt,
            decimation=cfg.decimation,
            device=cfg.device,
            randomize=True,
            randomization=RandomizationConfig(push=True),
            seed=1,
        )
    )
    episode = 250  # policy steps: reset every world every 5 s so fallen robots stand up again
    policy_steps = max(-(-cfg.robustness_world_steps // (world_count * cfg.decimation)), 2 * episode)
    rng = np.random.default_rng(0)
    lo, hi = sim.robot.joint_range[:, 0], sim.robot.joint_range[:, 1]
    # A few pre-drawn action sets on the device, cycled, so the loop has no host transfers.
    bank = [
        wp.array(rng.uniform(lo, hi, (world_count, sim.robot.joint_count)).astype(np.float32), device=sim.device)
        for _ in range(8)
    ]
    mem_warm = None
    t0 = time.perf_counter()
    for i in range(policy_steps):
        sim.step(bank[i % len(bank)])
        if (i + 1) % episode == 0:
            sim.reset(np.arange(world_count))
            if mem_warm is None:
                wp.synchronize_device(sim.device)
                mem_warm = _memory_mb(cfg.device)
    wp.synchronize_device(sim.device)
    elapsed = time.perf_counter() - t0
    mem_end = _memory_mb(cfg.device)
    return {
        "engine": "robotmdm-warp-robustness",
        "world_steps": policy_steps * world_count * cfg.decimation,
        "world_steps_per_s": policy_steps * world_count * cfg.decimation / elapsed,
        "env_steps_per_s": policy_steps * world_count / elapsed,
        "nan_resets": int(sim.nan_reset_total.numpy()[0]),
        "pushes": int(sim.randomization.push_count.numpy().sum()),
        "policy_steps": policy_steps,
        "memory_mb_before": mem_before,
        "memory_mb_warm": mem_warm,
        "memory_mb_after": mem_end,
        "memory_growth_mb": None if mem_warm is None or mem_end is None else mem_end - mem_warm,
    }


def run(cfg: BenchConfig, save=None) -> list[dict]:
    """All measurements; ``save(records)`` is called after each one, so a run cut short by a time
    limit still leaves its results. Order: ours at every world count, the robustness run, MuJoCo
    C, then Newton (its model build for thousands of worlds is the slowest part)."""
    import warp as wp

    wp.config.quiet = True
    wp.init()
    card = _device_name(cfg.device)
    records: list[dict] = []

    def add(rec: dict, world_count: int, setup_s: float) -> None:
        rec.update({"device": cfg.device, "card": card, "world_count": world_count, "wall_s": setup_s})
        rec.update({"repeats": cfg.repeats, "load_avg_1min": os.getloadavg()[0], "host_cpus": os.cpu_count()})
        records.append(rec)
        rate = rec.get("world_steps_per_s")
        print(
            f"  {_label(rec):<40} W={world_count:<6} "
            + (f"{rate:>14,.0f} world-steps/s" if rate else rec["skipped"])
            + f"  ({setup_s:.0f} s)",
            flush=True,
        )
        _add_ratios(records)
        if save is not None:
            save(records)

    def timed(fn, *args):
        t0 = time.perf_counter()
        try:
            rec = fn(*args)
        except Exception as err:  # report and go on: one failed engine must not lose the others
            rec = {"engine": getattr(fn, "engine", fn.__name__), "skipped": f"{type(err).__name__}: {err}"}
        return rec, time.perf_counter() - t0

    cpu = not cfg.device.startswith("cuda")
    # On a shared CPU the load changes during the run: MuJoCo C is timed first and again at the end,
    # and the faster of the two is the reference of the ratios.
    mujoco_first = timed(bench_mujoco_c, cfg) if cpu else None
    # Same run: on the CPU the path before the fused step; on CUDA each path beside itself at Warp's default block
    # size (the launches before block_dim_for), then the fused tree step.
    paths = (
        ("default", "per-kernel", "no-self-collision")
        if cpu
        else ("default", "block256", "no-self-collision", "no-self-collision-block256", "fused-tree")
        + ("fused-tree-no-self-collision", "tree-no-self-collision")
        + (("no-self-collision-block32", "no-self-collision-block64", "no-self-collision-block128") * cfg.block_sweep)
    )
    if cfg.paths is not None:
        paths = tuple(cfg.paths)
    for name in paths:
        for w in cfg.worlds:
            rec, dt = timed(bench_ours, cfg, w, name)
            add(rec, w, dt)
    if cfg.robustness_world_steps > 0:
        rec, dt = timed(robustness, cfg, max(cfg.worlds))
        add(rec, max(cfg.worlds), dt)
    # The CPU reference runs on the host whatever the device.
    rec, dt = timed(bench_mujoco_c, cfg)
    if mujoco_first is not None and mujoco_first[0].get("world_steps_per_s", 0) > rec.get("world_steps_per_s", 0):
        rec, dt = mujoco_first
    if mujoco_first is not None and "world_steps_per_s" in rec:
        rec["timed_at"] = "best of the run's start and end"
    add(rec, 1, dt)
    # The GPU engines (bench/gpu_engines.py): MuJoCo Warp, then Newton, each as shipped, floor
    # contacts only and with the solver tuned at equal accuracy.
    engines = tuple(e for e, on in (("mujoco-warp", cfg.mujoco_warp), ("newton-SolverMuJoCo", cfg.newton)) if on)
    engine_worlds = cfg.engine_worlds or (cfg.worlds if wp.get_device(cfg.device).is_cuda else [])
    if engines and not engine_worlds:
        print("  MuJoCo Warp / Newton: not on the CPU unless --engine-worlds is given", flush=True)
    if engines and engine_worlds:
        from gpu_engines import EngineBenchConfig, bench_engines

        ecfg = EngineBenchConfig(
            device=cfg.device, worlds=list(engine_worlds), steps=cfg.steps,
            decimation=cfg.decimation, dt=cfg.dt, engines=engines, accuracy_worlds=cfg.accuracy_worlds,
            accuracy_steps=cfg.accuracy_steps, cuda_graph=cfg.engine_graph,
        )  # fmt: skip
        bench_engines(ecfg, add)
    # bench/roofline.py: FLOPs and bytes per world-step, and each CUDA row's fraction of the H100's limits.
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from roofline import annotate

    est = annotate(records)
    if est is not None:
        records.append(est)
        if save is not None:
            save(records)
    return records


def _add_ratios(records: list[dict]) -> None:
    """Ratio to Newton as shipped at the same device and world count (None where Newton has no
    number), and to the fastest configuration of MuJoCo Warp and of Newton at that world count."""
    newton_rate = {
        r["world_count"]: r["world_steps_per_s"]
        for r in records
        if r["engine"] == "newton-SolverMuJoCo" and r.get("config", "shipped") == "shipped" and "world_steps_per_s" in r
    }
    best: dict[str, dict[int, dict]] = {}
    for r in records:
        if r["engine"] in ("mujoco-warp", "newton-SolverMuJoCo") and "world_steps_per_s" in r:
            b = best.setdefault(r["engine"], {})
            if r["world_count"] not in b or r["world_steps_per_s"] > b[r["world_count"]]["world_steps_per_s"]:
                b[r["world_count"]] = r
    for r in records:
        if r["engine"] not in OUR_ENGINES:
            continue
        for engine, key in (("mujoco-warp", "mujoco_warp"), ("newton-SolverMuJoCo", "newton")):
            f = best.get(engine, {}).get(r["world_count"])
            r[f"ratio_vs_{key}_fastest"] = r["world_steps_per_s"] / f["world_steps_per_s"] if f else None
            r[f"{key}_fastest_config"] = f["config"] if f else None
    mujoco_c = [
        r["world_steps_per_s"] for r in records if r["engine"] == "mujoco-C-mj_step" and "world_steps_per_s" in r
    ]
    for r in records:
        if "world_steps_per_s" in r and r["world_count"] in newton_rate:
            r["ratio_vs_newton"] = r["world_steps_per_s"] / newton_rate[r["world_count"]]
        else:
            r["ratio_vs_newton"] = None
        # Against MuJoCo C's mj_step on one core of the same host (the CPU reference).
        r["ratio_vs_mujoco_c"] = r["world_steps_per_s"] / mujoco_c[0] if mujoco_c and "world_steps_per_s" in r else None


def _label(r: dict) -> str:
    return r["engine"] + (f"[{r['config']}]" if r.get("config") else "")


def print_table(records: list[dict]) -> None:
    head = (
        f"{'engine':<40}{'device':<8}{'worlds':>8}{'world-steps/s':>16}{'env-steps/s':>14}{'vs newton':>11}"
        f"{'vs mj_step':>12}  note"
    )
    print(head)
    print("-" * len(head))
    for r in records:
        ws, es, ratio = r.get("world_steps_per_s"), r.get("env_steps_per_s"), r.get("ratio_vs_newton")
        ratio_c = r.get("ratio_vs_mujoco_c")
        note = r.get("skipped", "")
        if "nan_resets" in r:
            note = f"nan resets {r['nan_resets']}" + (
                f", {r['world_steps']:,} world-steps" if "world_steps" in r else ""
            )
        if r.get("ratio_vs_mujoco_warp_fastest") or r.get("ratio_vs_newton_fastest"):
            note += ("; " if note else "") + ", ".join(
                f"{r[f'ratio_vs_{k}_fastest']:.2f}x {k} [{r[f'{k}_fastest_config']}]"
                for k in ("mujoco_warp", "newton")
                if r.get(f"ratio_vs_{k}_fastest")
            )
        if r.get("solver") and r.get("config") == "floor_only_tuned":
            note = (note + "; " if note else "") + r["solver"]
        if r.get("roofline"):
            rf = r["roofline"]
            note += f", {rf['fraction_of_roofline']:.1%} of the {rf['limited_by']} roofline (bench/roofline.py)"
        if r.get("engine") == "roofline-estimate":
            note = f"{r['flops_per_world_step']:,.0f} FLOP, {r['bytes_per_world_step']:,.0f} B per world-step"
        if r.get("memory_growth_mb") is not None:
            note += f", {r['pushes']:,} pushes, memory growth {r['memory_growth_mb']:+.1f} MB after episode 1"
        print(
            f"{_label(r):<40}{r['device']:<8}{r['world_count']:>8}"
            f"{(f'{ws:,.0f}' if ws else '-'):>16}{(f'{es:,.0f}' if es else '-'):>14}"
            f"{(f'{ratio:.2f}' if ratio else '-'):>11}{(f'{ratio_c:.2f}' if ratio_c else '-'):>12}  {note}"
        )


def parse_args(argv: list[str] | None = None) -> BenchConfig:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda where present)")
    p.add_argument("--worlds", type=int, nargs="+", default=None, help="world counts (default per device)")
    p.add_argument("--steps", type=int, default=None, help="policy steps per measurement")
    p.add_argument("--repeats", type=int, default=None, help="timed runs per row, best kept (default: CPU 3, GPU 1)")
    p.add_argument("--quick", action="store_true", help="tiny budget (CPU smoke run)")
    p.add_argument("--no-newton", action="store_true", help="skip Newton's SolverMuJoCo")
    p.add_argument("--no-mujoco-warp", action="store_true", help="skip MuJoCo Warp")
    p.add_argument(
        "--engine-worlds", type=int, nargs="+", default=None,
        help="MuJoCo Warp / Newton world counts (default: --worlds on CUDA, none on the CPU)",
    )  # fmt: skip
    p.add_argument(
        "--no-engine-graph", action="store_true",
        help="MuJoCo Warp / Newton: time eager launches only, no CUDA-graph capture and replays",
    )  # fmt: skip
    p.add_argument("--accuracy-worlds", type=int, default=64, help="worlds of the tuned solver's accuracy check")
    p.add_argument("--accuracy-steps", type=int, default=50, help="policy steps of the accuracy check")
    p.add_argument("--robustness-world-steps", type=int, default=None, help="0 skips the robustness run")
    p.add_argument("--block-sweep", action="store_true", help="CUDA: no-self-collision at 32/64/128 per block too")
    p.add_argument(
        "--paths", nargs="+", choices=sorted(OUR_PATHS), default=None, metavar="PATH",
        help=f"only these of our step paths (default: every path of the device; one of {sorted(OUR_PATHS)})",
    )  # fmt: skip
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON output")
    a = p.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    device = a.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    if device == "cuda":
        device = "cuda:0"
    gpu = device.startswith("cuda")
    worlds = a.worlds or (list(GPU_WORLDS) if gpu else list(CPU_WORLDS))
    steps = a.steps or (20 if a.quick else (200 if gpu else 400))
    repeats = a.repeats or (1 if gpu else 3)
    rob = a.robustness_world_steps
    if rob is None:
        rob = 20_000 if a.quick else 1_000_000
    if a.quick and a.worlds is None and not gpu:
        worlds = [1, 16]
    return BenchConfig(
        device=device, worlds=worlds, steps=steps, repeats=repeats, robustness_world_steps=rob,
        newton=not a.no_newton, out=a.out, mujoco_warp=not a.no_mujoco_warp, engine_worlds=a.engine_worlds,
        accuracy_worlds=a.accuracy_worlds, accuracy_steps=a.accuracy_steps, block_sweep=a.block_sweep,
        paths=None if a.paths is None else tuple(dict.fromkeys(a.paths)), engine_graph=not a.no_engine_graph,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.fileio import atomic_write_json

    cfg = parse_args(argv)
    print(f"sim throughput on {cfg.device}: worlds {cfg.worlds}, {cfg.steps} policy steps each", flush=True)
    existing = []
    if cfg.out.is_file():  # keep the records of other devices (e.g. the CPU run beside a GPU run)
        try:
            existing = [r for r in json.loads(cfg.out.read_text()) if r.get("device") != cfg.device]
        except (ValueError, AttributeError):
            existing = []
    records = run(cfg, save=lambda recs: atomic_write_json(cfg.out, existing + recs))
    print()
    print_table(records)
    print(f"\nwrote {cfg.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "sim_throughput"))
