"""End-to-end throughput of the tracking environment and PPO: what a user waits for (issue 22, item 2).

Per world count, with train-policy's networks and PPO settings (learn/rl/train_policy.py) on
procedural clips (robot/library):

- ``physics``: the plain Rollout (randomised, no task, self-collision detection off as in the tracking
  env): env-steps/s of the simulator alone;
- ``env``: TrackingEnv.step with zero actions (physics, reference, observation, reward,
  termination, reset), no policy; ``env_self_collision``: the same with the rollout's self-collision
  detection on, as every tracking env ran before it was turned off there (nothing in the task reads it);
- ``collection``: the rollout loop with the policy in it (``PPO.act``: normaliser update,
  inference, sampling; ``env.step``; ``PPO.process_env_step``: storage), num_steps_per_env steps
  per rollout, storage cleared between rollouts; ``collection_graph`` (CUDA): the same with ``act`` replayed from
  a CUDA graph (``PPOConfig.cuda_graph_act``); ``collection_graph_store`` (CUDA): and the storage's writes of the
  act's outputs inside that graph (``PPOConfig.cuda_graph_store``);
- ``update``: ``PPO.update`` alone on one rollout (5 epochs x 4 minibatches), eager and, on CUDA, replayed
  from a CUDA graph (``PPOConfig.cuda_graph_update``) in alternating blocks; env-steps/s = rollout samples /
  update time;
- ``iteration``: whole PPO iterations (``OnPolicyRunner.learn``: collection, GAE, 5 epochs x 4
  minibatches of updates, logging), env-steps/s = iterations x worlds x num_steps_per_env / the
  runner's own iteration wall time (checkpoint writes excluded); ``iteration_graph`` (CUDA): the same
  with the update replayed from a CUDA graph; ``iteration_graph_act`` (CUDA): with ``act`` replayed as well.
  The two act-graph rows run after every other row of every size (a failed capture takes the process's CUDA
  state down with it).

These headline passes are unsynchronised inside (one synchronisation at the end). A separate
profiled pass times each stage with a synchronisation around it (the rollout's stages through
``Rollout.profiling()``, which runs them uncaptured): its per-stage table says where the time goes,
its total is not the headline rate.

Writes docs/bench/ppo_throughput_<dev>.json (dev: cpu, h100, h200 or cuda), saving after every
measurement; prints a table. CPU rehearsal: ``python bench/ppo_throughput.py --device cpu --quick``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
GPU_WORLDS = (4096, 16384)


@dataclass
class PpoBenchConfig:
    """Command-line configuration of the benchmark."""

    device: str
    """'cpu' or 'cuda:0'."""
    worlds: list[int]
    """World counts."""
    rollouts: int = 4
    """Rollouts (of num_steps_per_env steps) timed in the env and collection passes."""
    iterations: int = 3
    """Whole PPO iterations timed (after one warm-up iteration)."""
    profile_rollouts: int = 1
    """Rollouts (plus one update) of the synchronised per-stage profile; 0 skips it."""
    clips: int = 16
    """Procedural reference clips tracked."""
    budget_s: float = 480.0
    """Wall-clock budget [s]: measurements that would start after it are skipped."""
    torch_threads: int | None = None
    """torch.set_num_threads (None: torch's default; 1 on a shared CPU avoids oversubscription)."""
    out: Path = field(default_factory=lambda: ROOT / "docs" / "bench" / "ppo_throughput_cpu.json")
    """JSON output path."""
    block_dim: int | None = None
    """CUDA threads per block of every Warp launch (None: kernels.warp_util.block_dim_for picks from the world
    count and the card's SMs; 256: Warp's default, every launch before issue 22's block sizing)."""


def _sync(device) -> None:
    import torch
    import warp as wp

    if str(device).startswith("cuda"):
        torch.cuda.synchronize()
    wp.synchronize_device(str(device))


def _card(device: str) -> str:
    import platform

    import warp as wp

    d = wp.get_device(device)
    return str(d.name) if d.is_cuda else (platform.processor() or platform.machine())


def _clips(n: int) -> list[np.ndarray]:
    """``n`` procedural clips, families in sorted order, seed 0 (clean: no defects, no artifacts)."""
    from robotmdm.robot.library import FAMILIES, generate_clip

    rng = np.random.default_rng(0)
    names = sorted(FAMILIES)
    return [generate_clip(names[i % len(names)], rng, defective=False).solved.features for i in range(n)]


def _runner(clips, world_count: int, device: str, log_dir: str):
    """The train-policy environment and runner (its default networks, PPO and task settings)."""
    from robotmdm.learn.rl.ppo.runner import OnPolicyRunner
    from robotmdm.learn.rl.tracking_env import make_tracking_env
    from robotmdm.learn.rl.train_policy import TrainPolicyConfig

    tp = TrainPolicyConfig()
    env = make_tracking_env(clips, 30.0, tp.task, world_count, device, True, 0)
    rcfg = dataclasses.replace(
        tp.runner, seed=0, log_dir=log_dir, progress=False, tensorboard=False, save_interval=0, max_iterations=0
    )
    return env, OnPolicyRunner(env, rcfg)


def bench_physics(cfg: PpoBenchConfig, world_count: int, steps: int) -> dict:
    import warp as wp

    from robotmdm.kernels.rollout import Rollout, RolloutConfig

    sim = Rollout(
        RolloutConfig(world_count=world_count, device=cfg.device, randomize=True, seed=0, self_collision=False)
    )
    for _ in range(2):  # compile, capture
        sim.step()
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.step()
    wp.synchronize_device(sim.device)
    return {"stage": "physics", "env_steps_per_s": steps * world_count / (time.perf_counter() - t0)}


def bench_env_self_collision(env, clips, cfg: PpoBenchConfig, steps: int) -> dict:
    """The env step with and without the rollout's self-collision detection, timed in alternating blocks of
    one rollout each (the same load on both on a shared machine): ``env_self_collision`` is the train-policy
    env (``env``) rebuilt with detection on. Rates over all blocks and of the fastest block of each."""
    import torch

    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig

    rollout = dataclasses.replace(env.config.rollout, self_collision=True)
    on = TrackingEnv(clips, 30.0, TrackingEnvConfig(rollout=rollout, task=env.config.task))
    zeros = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    T = 24  # one rollout of train-policy's num_steps_per_env
    blocks = max(1, steps // T)
    times: dict[str, list[float]] = {"off": [], "on": []}
    for e in (env, on):
        e.reset()
        for _ in range(2):
            e.step(zeros)
    for _ in range(blocks):
        for name, e in (("off", env), ("on", on)):
            _sync(cfg.device)
            t0 = time.perf_counter()
            for _ in range(T):
                e.step(zeros)
            _sync(cfg.device)
            times[name].append(time.perf_counter() - t0)
    rate = {k: blocks * T * env.num_envs / sum(v) for k, v in times.items()}
    best = {k: T * env.num_envs / min(v) for k, v in times.items()}
    return {
        "stage": "env_self_collision",
        "env_steps_per_s": rate["on"],
        "best_block_env_steps_per_s": best["on"],
        "without": {"env_steps_per_s": rate["off"], "best_block_env_steps_per_s": best["off"]},
        "speedup_without": rate["off"] / rate["on"],
        "speedup_without_best_blocks": best["off"] / best["on"],
        "blocks": blocks,
        "steps_per_block": T,
        "what": "TrackingEnv.step (zero actions) with the rollout's self-collision detection on; 'without' is the "
        "same env with it off (the default), timed in alternating blocks",
    }


def bench_env(env, cfg: PpoBenchConfig, steps: int) -> dict:
    import torch

    zeros = torch.zeros(env.num_envs, env.num_actions, device=env.device)
    env.reset()
    for _ in range(2):
        env.step(zeros)
    _sync(cfg.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(zeros)
    _sync(cfg.device)
    return {"stage": "env", "env_steps_per_s": steps * env.num_envs / (time.perf_counter() - t0)}


def _collect(env, alg, obs, steps: int, timer=None):
    """``steps`` steps of the runner's rollout loop; ``timer(name)`` a context per stage or None."""
    stage = timer or (lambda name: contextlib.nullcontext())
    for _ in range(steps):
        with stage("act (normaliser, inference, sampling)"):
            actions = alg.act(obs)
        with stage("env.step"):
            obs, rewards, dones, infos = env.step(actions)
        with stage("process_env_step (storage)"):
            alg.process_env_step(rewards, dones, infos)
    return obs


@contextlib.contextmanager
def _ppo_flags(pcfg, **flags):
    """PPOConfig fields set for a block and restored after it, also when the block raises (``run`` goes on with the
    same runner after a stage fails)."""
    was = {k: getattr(pcfg, k) for k in flags}
    for k, v in flags.items():
        setattr(pcfg, k, v)
    try:
        yield
    finally:
        for k, v in was.items():
            setattr(pcfg, k, v)


def bench_collection(env, runner, cfg: PpoBenchConfig, graph_act: bool = False, graph_store: bool = False) -> dict:
    """The rollout loop; ``graph_act``: with PPOConfig.cuda_graph_act on (the stage ``collection_graph``), and
    ``graph_store`` with PPOConfig.cuda_graph_store too (``collection_graph_store``)."""
    alg, T = runner.alg, runner.cfg.num_steps_per_env
    with _ppo_flags(alg.cfg, cuda_graph_act=graph_act, cuda_graph_store=graph_store):
        obs = env.reset()
        obs = _collect(env, alg, obs, T)  # warm-up rollout
        alg.storage.clear()
        _sync(cfg.device)
        t0 = time.perf_counter()
        for _ in range(cfg.rollouts):
            obs = _collect(env, alg, obs, T)
            alg.storage.clear()
        _sync(cfg.device)
        rate = cfg.rollouts * T * env.num_envs / (time.perf_counter() - t0)
    stage = ("collection_graph_store" if graph_store else "collection_graph") if graph_act else "collection"
    return {"stage": stage, "env_steps_per_s": rate, "num_steps_per_env": T}


def bench_update(env, runner, cfg: PpoBenchConfig) -> dict:
    """``PPO.update`` alone on one rollout's storage, eager and (CUDA) replayed from a CUDA graph
    (PPOConfig.cuda_graph_update), in alternating blocks: ms per update and the ratio. The parameters move
    (each update is a real one, on the same rollout), the work per update does not."""
    alg, T = runner.alg, runner.cfg.num_steps_per_env
    modes = (False, True) if str(cfg.device).startswith("cuda") else (False,)
    times: dict[bool, list[float]] = {m: [] for m in modes}
    with _ppo_flags(alg.cfg, cuda_graph_update=False, cuda_graph_act=False):  # act graphs: the last phase only
        obs = _collect(env, alg, env.reset(), T)
        alg.compute_returns(obs)
        for block in range(4):
            for m in modes:
                alg.cfg.cuda_graph_update = m
                if block == 0:
                    alg.update()  # warm-up (and, graphed, the capture)
                _sync(cfg.device)
                t0 = time.perf_counter()
                for _ in range(2):
                    alg.update()
                _sync(cfg.device)
                times[m].append((time.perf_counter() - t0) / 2)
    eager = float(np.median(times[False]))
    rec = {
        "stage": "update",
        "ms_per_update": 1e3 * eager,
        "env_steps_per_s": T * env.num_envs / eager,
        "minibatch_steps": alg.cfg.num_learning_epochs * alg.cfg.num_mini_batches,
        "what": "PPO.update on one rollout (median of 4 blocks of 2); env_steps_per_s = rollout samples / update time",
    }
    if True in times:
        graph = float(np.median(times[True]))
        rec["cuda_graph"] = {"ms_per_update": 1e3 * graph, "env_steps_per_s": T * env.num_envs / graph}
        rec["speedup_cuda_graph"] = eager / graph
    return rec


def bench_iterations(env, runner, cfg: PpoBenchConfig, graph_update: bool = False, graph_act: bool = False) -> dict:
    """Whole iterations; ``graph_update``: with PPOConfig.cuda_graph_update on (the stage ``iteration_graph``), and
    ``graph_act`` as well: with PPOConfig.cuda_graph_act on (``iteration_graph_act``)."""
    with _ppo_flags(runner.alg.cfg, cuda_graph_update=graph_update, cuda_graph_act=graph_act):
        runner.obs = None  # fresh episodes
        runner.cfg.max_iterations = runner.iteration + 1  # warm-up iteration
        runner.learn()
        w0, i0 = runner.wall_time_s, runner.iteration
        runner.cfg.max_iterations = runner.iteration + cfg.iterations
        t0 = time.perf_counter()
        runner.learn()
        wall = time.perf_counter() - t0
    n = runner.iteration - i0
    iter_s = runner.wall_time_s - w0
    steps = n * env.num_envs * runner.cfg.num_steps_per_env
    return {
        "stage": ("iteration_graph_act" if graph_act else "iteration_graph") if graph_update else "iteration",
        "env_steps_per_s": steps / iter_s,
        "iterations": n,
        "iteration_s": iter_s / n,
        "learn_wall_s_with_checkpoint": wall,
        "mean_step_reward": runner.last_metrics.get("mean_step_reward"),
    }


def profile(env, runner, cfg: PpoBenchConfig) -> dict:
    """Per-stage times [ms per policy step] with a synchronisation around each stage."""
    times: dict[str, float] = {}

    @contextlib.contextmanager
    def timer(name):
        _sync(cfg.device)
        t0 = time.perf_counter()
        yield
        _sync(cfg.device)
        times[name] = times.get(name, 0.0) + (time.perf_counter() - t0) * 1e3

    alg, T = runner.alg, runner.cfg.num_steps_per_env
    obs = env.reset()
    steps = cfg.profile_rollouts * T
    with env.rollout.profiling() as sim_times, _ppo_flags(alg.cfg, cuda_graph_act=False):
        for _ in range(cfg.profile_rollouts):
            obs = _collect(env, alg, obs, T, timer)
            with timer("compute_returns (GAE)"):
                alg.compute_returns(obs)
            with timer("update (5 epochs x 4 minibatches)"):
                alg.update()
    rows = {name: ms / steps for name, ms in times.items()}
    rows.update({f"  env.step / {k}": sum(v) / steps for k, v in sim_times.items()})
    total = sum(times.values())
    return {
        "stage": "profile",
        "ms_per_policy_step": rows,
        "total_ms_per_policy_step": total / steps,
        "synchronised_env_steps_per_s": steps * env.num_envs / (total / 1e3),
        "note": (
            "synchronised around every stage, rollout stages uncaptured: shares, not the headline rate; the "
            "env.step rows are the rollout's stages, and hook:_after_physics (the task: advance, observe + "
            "reward, RSI) includes the RSI's body_kinematics / contact_flags / self_collision, which their own "
            "rows count as well"
        ),
    }


def graph_check(cfg: PpoBenchConfig, clips, world_count: int = 256, steps: int = 60) -> dict:
    """The env step as the rollout's CUDA graph against the same step uncaptured (inside
    ``Rollout.profiling()``): two environments from the same seeds, the same random actions, and the
    largest differences of observation and reward plus the done flags that disagree (0 expected:
    the same kernels in the same order). On the CPU both are uncaptured (a check of the harness)."""
    import torch

    from robotmdm.learn.rl.tracking_env import make_tracking_env
    from robotmdm.learn.rl.train_policy import TrainPolicyConfig

    task = dataclasses.replace(TrainPolicyConfig().task, max_episode_steps=20)  # resets every 20 steps
    envs = [make_tracking_env(clips, 30.0, task, world_count, cfg.device, True, 0) for _ in range(2)]
    gen = torch.Generator(device="cpu").manual_seed(0)
    obs = [e.reset() for e in envs]
    d_obs = float((obs[0] - obs[1]).abs().max())
    d_rew, bad_dones = 0.0, 0
    for _ in range(steps):
        a = torch.randn(world_count, envs[0].num_actions, generator=gen).to(envs[0].device)
        o0, r0, d0, _ = envs[0].step(a)
        with envs[1].rollout.profiling():
            o1, r1, d1, _ = envs[1].step(a)
        d_obs = max(d_obs, float((o0 - o1).abs().max()))
        d_rew = max(d_rew, float((r0 - r1).abs().max()))
        bad_dones += int((d0 != d1).sum())
    return {
        "stage": "graph_check",
        "steps": steps,
        "max_obs_diff": d_obs,
        "max_reward_diff": d_rew,
        "done_mismatches": bad_dones,
        "resets": "max_episode_steps 20",
    }


def run(cfg: PpoBenchConfig, save) -> list[dict]:
    import torch
    import warp as wp

    wp.config.quiet = True
    wp.init()
    if cfg.torch_threads:
        torch.set_num_threads(cfg.torch_threads)
    start = time.perf_counter()
    card = _card(cfg.device)
    records: list[dict] = []
    clips = _clips(cfg.clips)

    def add(rec: dict, world_count: int, wall_s: float) -> None:
        rec.update({"device": cfg.device, "card": card, "world_count": world_count, "wall_s": wall_s})
        records.append(rec)
        rate = rec.get("env_steps_per_s") or rec.get("synchronised_env_steps_per_s")
        msg = f"{rate:>14,.0f} env-steps/s" if rate else rec.get("skipped", "")
        if "max_obs_diff" in rec:
            msg = f"max |obs diff| {rec['max_obs_diff']:.3g}, max |reward diff| {rec['max_reward_diff']:.3g}, "
            msg += f"{rec['done_mismatches']} done mismatches"
        print(f"  {rec['stage']:<12} W={world_count:<6} {msg}  ({wall_s:.0f} s)", flush=True)
        save(records)

    def timed(stage: str, world_count: int, fn, *args) -> None:
        if time.perf_counter() - start > cfg.budget_s:
            add({"stage": stage, "skipped": f"wall-clock budget {cfg.budget_s:.0f} s spent"}, world_count, 0.0)
            return
        t0 = time.perf_counter()
        try:
            rec = fn(*args)
        except Exception as err:  # report and go on
            rec = {"stage": stage, "skipped": f"{type(err).__name__}: {err}"}
        add(rec, world_count, time.perf_counter() - t0)

    timed("graph_check", 256, graph_check, cfg, clips)
    cuda = str(cfg.device).startswith("cuda")
    # The act-graph rows run last, after every other row of every size: a capture that fails leaves the process's
    # CUDA state unusable for whatever follows it (session 31: the act's capture took every later row down with it).
    for phase in ("main", "graph_act") if cuda else ("main",):
        for w in cfg.worlds:
            T = 24
            if phase == "main":
                timed("physics", w, bench_physics, cfg, w, cfg.rollouts * T)
            if time.perf_counter() - start > cfg.budget_s:
                continue
            with tempfile.TemporaryDirectory() as log_dir:
                t0 = time.perf_counter()
                env, runner = _runner(clips, w, cfg.device, log_dir)
                print(f"  built env + runner for {w} worlds ({time.perf_counter() - t0:.0f} s)", flush=True)
                if phase == "main":
                    timed("env", w, bench_env, env, cfg, cfg.rollouts * T)
                    timed("env_self_collision", w, bench_env_self_collision, env, clips, cfg, cfg.rollouts * T)
                    timed("collection", w, bench_collection, env, runner, cfg)
                    timed("update", w, bench_update, env, runner, cfg)
                    timed("iteration", w, bench_iterations, env, runner, cfg)
                    if cuda:
                        timed("iteration_graph", w, bench_iterations, env, runner, cfg, True)
                    if cfg.profile_rollouts > 0:
                        timed("profile", w, profile, env, runner, cfg)
                else:
                    timed("collection_graph", w, bench_collection, env, runner, cfg, True)
                    timed("collection_graph_store", w, bench_collection, env, runner, cfg, True, True)
                    timed("iteration_graph_act", w, bench_iterations, env, runner, cfg, True, True)
                del env, runner
            if cuda:
                torch.cuda.empty_cache()
    return records


def print_table(records: list[dict]) -> None:
    stages = (
        "physics",
        "env",
        "env_self_collision",
        "collection",
        "collection_graph",
        "collection_graph_store",
        "update",
        "iteration",
        "iteration_graph",
        "iteration_graph_act",
    )
    worlds = sorted({r["world_count"] for r in records if r["stage"] in stages})
    head = f"{'env-steps/s':<20}" + "".join(f"{f'W={w}':>16}" for w in worlds)
    print(head)
    print("-" * len(head))
    by = {(r["stage"], r["world_count"]): r for r in records}
    for s in stages:
        if not any(stage == s for stage, _ in by):  # e.g. iteration_graph: CUDA only
            continue
        cells = []
        for w in worlds:
            r = by.get((s, w), {})
            v = r.get("env_steps_per_s")
            cells.append(f"{v:>16,.0f}" if v else f"{'-':>16}")
        print(f"{s:<20}" + "".join(cells))
    for r in records:
        if r["stage"] == "env_self_collision" and "speedup_without" in r:
            print(
                f"\nenv step without / with self-collision detection, W={r['world_count']} ({r['blocks']} alternating "
                f"blocks): {r['speedup_without']:.2f}x (fastest blocks {r['speedup_without_best_blocks']:.2f}x)"
            )
        if r["stage"] == "update" and "speedup_cuda_graph" in r:
            print(
                f"\nPPO.update, W={r['world_count']} ({r['minibatch_steps']} minibatch steps): "
                f"{r['ms_per_update']:.1f} ms eager, {r['cuda_graph']['ms_per_update']:.1f} ms replayed from a "
                "CUDA graph "
                f"({r['speedup_cuda_graph']:.2f}x)"
            )
        if r["stage"] == "graph_check" and "max_obs_diff" in r:
            print(
                f"\nCUDA graph vs uncaptured env step, W={r['world_count']}, {r['steps']} steps: max |obs diff| "
                f"{r['max_obs_diff']:.3g}, max |reward diff| {r['max_reward_diff']:.3g}, "
                f"{r['done_mismatches']} done mismatches"
            )
    for w in worlds:
        p = by.get(("profile", w))
        if not p or "ms_per_policy_step" not in p:
            continue
        print(f"\nprofile, W={w} (synchronised, uncaptured; ms per policy step):")
        total = p["total_ms_per_policy_step"]
        for name, ms in p["ms_per_policy_step"].items():
            share = "" if name.startswith("  ") else f"{ms / total:>8.1%}"
            print(f"  {name:<62}{ms:>10.3f}{share}")
        print(f"  {'total':<62}{total:>10.3f}")
        print("  (hook:_after_physics includes the RSI's body_kinematics / contact_flags / self_collision,")
        print("   which their own rows count as well)")


def parse_args(argv: list[str] | None = None) -> PpoBenchConfig:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda where present)")
    p.add_argument("--worlds", type=int, nargs="+", default=None, help="world counts (GPU: 4096 16384)")
    p.add_argument("--rollouts", type=int, default=None, help="rollouts timed in the env and collection passes")
    p.add_argument("--iterations", type=int, default=None, help="whole PPO iterations timed")
    p.add_argument("--profile-rollouts", type=int, default=1, help="rollouts of the profiled pass (0: none)")
    p.add_argument("--clips", type=int, default=16, help="procedural reference clips")
    p.add_argument("--budget-s", type=float, default=480.0, help="wall-clock budget [s]")
    p.add_argument("--quick", action="store_true", help="tiny CPU rehearsal")
    p.add_argument("--torch-threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    p.add_argument("--out", type=Path, default=None, help="JSON output (default docs/bench/ppo_throughput_<dev>.json)")
    p.add_argument("--block-dim", type=int, default=None, help="CUDA threads per block (default: from the SMs)")
    a = p.parse_args(argv)
    import warp as wp

    wp.config.quiet = True
    device = a.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    device = "cuda:0" if device == "cuda" else device
    gpu = device.startswith("cuda")
    worlds = a.worlds or (list(GPU_WORLDS) if gpu else ([4, 16] if a.quick else [64, 256]))
    rollouts = a.rollouts or (1 if a.quick else 4)
    iterations = a.iterations or (1 if a.quick else 3)
    out = a.out
    if out is None:
        name = _card(device).lower() if gpu else "cpu"
        dev = next((k for k in ("h100", "h200") if k in name), "cuda" if gpu else "cpu")
        out = ROOT / "docs" / "bench" / f"ppo_throughput_{dev}.json"
    return PpoBenchConfig(
        device=device, worlds=worlds, rollouts=rollouts, iterations=iterations, profile_rollouts=a.profile_rollouts,
        clips=a.clips, budget_s=a.budget_s, out=out, torch_threads=a.torch_threads, block_dim=a.block_dim,
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    from robotmdm.kernels.warp_util import set_block_dim
    from robotmdm.robot.fileio import atomic_write_json

    cfg = parse_args(argv)
    set_block_dim(cfg.block_dim)
    print(f"ppo throughput on {cfg.device}: worlds {cfg.worlds}", flush=True)
    records = run(cfg, save=lambda recs: atomic_write_json(cfg.out, {"config": _config_json(cfg), "records": recs}))
    print()
    print_table(records)
    print(f"\nwrote {cfg.out}")
    return 0


def _config_json(cfg: PpoBenchConfig) -> dict:
    from robotmdm.learn.rl.train_policy import TrainPolicyConfig

    tp = TrainPolicyConfig()
    return {
        "bench": {k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()},
        "runner": {
            "num_steps_per_env": tp.runner.num_steps_per_env,
            "policy": dataclasses.asdict(tp.runner.policy),
            "ppo": dataclasses.asdict(tp.runner.ppo),
        },
        "task": dataclasses.asdict(tp.task),
    }


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "ppo_throughput"))
