"""Tracking motions with a frozen policy in simulation, and the Table 3 evaluation protocol.

* :func:`simulate_tracking`: every motion in its own world, from its first frame (heading 0, at
  the origin) to its end; returns the simulated trajectory, the five tracking errors of Table 3
  (averaged over the steps before a fall) and whether the robot fell.
* :func:`evaluate_tracking` (Table 3): ``episodes`` worlds run ``episode_seconds`` each; a world
  that finishes a motion jumps to a new random one, a world that falls restarts on a new random
  motion, at its first frame or (``random_start``, as the paper) at a uniformly random frame;
  errors are averaged per episode, then mean +- 1.96 std / sqrt(N) over the episodes; the fall
  rate is the fraction of episodes with at least one fall.
* :func:`tracking_report`: per motion family and clean vs defective clips (the dataset's meta),
  from :func:`simulate_tracking` over a split.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.kernels.tracking import ERROR_TERMS, TERMINATION_CAUSES, TrackingConfig
from robotmdm.learn.rl.mujoco_engine import MujocoEngineConfig, make_mujoco_tracking_env
from robotmdm.learn.rl.tracking_env import make_tracking_env
from robotmdm.learn.training import small_batch_threads
from robotmdm.robot.console import progress
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import MOTION_FPS, MotionStates, features_from_states, resample_states


@dataclass
class TrackConfig:
    """Simulated tracking of given motions."""

    device: str | None = None
    """Warp / torch device ('cpu', 'cuda:0'); None: CUDA where present."""
    randomize: bool = False
    """Domain randomisation and pushes while tracking (off: the nominal robot, no external forces)."""
    seed: int = 0
    """Seed of the simulator's random streams."""
    seconds: float | None = None
    """Simulate this long [s]; None: each motion's own duration."""
    task: TrackingConfig = field(default_factory=TrackingConfig)
    """Tracking task settings (window, action scale); RSI and auto-reset are overridden."""
    engine: str = "warp"
    """Simulator: 'warp' (ours, kernels/) or 'mujoco' (MuJoCo C, learn/rl/mujoco_engine.py: sim-to-sim)."""
    mujoco: MujocoEngineConfig = field(default_factory=MujocoEngineConfig)
    """MuJoCo engine options (integrator, envelope, self-collisions; worlds and seed are set here)."""


@dataclass
class TrackResult:
    """One simulated motion."""

    states: MotionStates
    """Simulated robot states at the reference motion's fps (world frame)."""
    features: np.ndarray
    """The simulated motion in the 47-column representation, shape (n, 47)."""
    errors: dict[str, float]
    """Mean Table-3 errors over the policy steps before the fall (or the whole motion)."""
    fell: bool
    """True when a termination (fall, non-foot contact, large error) happened."""
    fall_time_s: float | None
    """Time of the first termination [s], None when the robot did not fall."""
    mean_reward: float
    """Mean tracking reward per policy step before the fall."""
    fall_causes: tuple[str, ...] = ()
    """The termination causes (``kernels.tracking.TERMINATION_CAUSES``) of the first termination; () when none."""


ENGINES = ("warp", "mujoco")
"""Simulators that track: ours (Warp) and MuJoCo C."""


def _policy(policy, device):
    from robotmdm.learn.rl.onnx_policy import load_any_policy

    return load_any_policy(policy, device)


def make_env(engine: str, motions, fps, task, world_count, device, randomize, seed, mujoco=None):
    """The tracking env of ``engine`` ('warp' or 'mujoco', with ``mujoco`` options) over ``motions``."""
    if engine == "warp":
        return make_tracking_env(motions, fps, task, world_count, device, randomize, seed)
    if engine != "mujoco":
        raise InputError(f"--engine: unknown {engine!r}, expected one of {', '.join(ENGINES)}")
    if randomize:
        raise InputError("--randomize: the MuJoCo engine runs the nominal robot only")
    return make_mujoco_tracking_env(motions, fps, task, world_count, seed, mujoco)


def _check_policy(ac, env) -> None:
    if (ac.num_obs, ac.num_actions) != (env.num_obs, env.num_actions):
        raise InputError(
            f"policy expects {ac.num_obs} observations / {ac.num_actions} actions, the tracking task "
            f"has {env.num_obs} / {env.num_actions} (different reference window?)"
        )


MAX_TRACK_SECONDS = 3600.0
"""Longest simulated tracking :func:`simulate_tracking` runs [s] (it keeps every state of every world)."""


def check_track_seconds(seconds: float | None, flag: str = "--seconds") -> None:
    """InputError unless ``seconds`` is None or a finite duration in (0, MAX_TRACK_SECONDS]."""
    if seconds is None:
        return
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_TRACK_SECONDS):
        raise InputError(f"{flag}: must be in (0, {MAX_TRACK_SECONDS:g}] s, got {seconds}")


def simulate_tracking(
    policy, motions: list[np.ndarray], fps: float = MOTION_FPS, config: TrackConfig | None = None
) -> list[TrackResult]:
    """Track each (n_i, 47) motion with the policy (a ``ppo_policy`` checkpoint path or an
    ActorCritic), all motions at once in parallel worlds."""
    cfg = config or TrackConfig()
    if not motions:
        raise InputError("simulate_tracking: no motions given")
    check_track_seconds(cfg.seconds)
    task = TrackingConfig(**{**cfg.task.__dict__, "auto_reset": False, "max_episode_steps": 1 << 30})
    env = make_env(cfg.engine, motions, fps, task, len(motions), cfg.device, cfg.randomize, cfg.seed, cfg.mujoco)
    ac = _policy(policy, env.device)
    _check_policy(ac, env)
    W, dt = env.num_envs, env.rollout.policy_dt
    durations = np.array([(m.shape[0] - 1) / fps for m in motions])
    if cfg.seconds is not None:
        durations = np.full(W, float(cfg.seconds))
    steps = int(math.ceil(durations.max() / dt))
    env.task.start_clips(np.arange(W))
    obs = env.task.views["obs"].clone()
    v, st = env.task.views, env.rollout.views
    rec = {k: [] for k in ("root_pos", "root_quat", "joint_q", "joint_qd")}
    fell_step = np.full(W, -1)
    fall_cause = np.zeros(W, dtype=np.int64)
    err_at_end = np.zeros((W, len(ERROR_TERMS)))
    count_at_end = np.zeros(W)
    was_active = np.ones(W, dtype=bool)
    reward_sum = np.zeros(W)
    alive_steps = np.zeros(W)

    def record():
        rec["root_pos"].append(st["root_pos"].cpu().numpy().copy())
        rec["root_quat"].append(st["root_quat_xyzw"].cpu().numpy()[:, [3, 0, 1, 2]].copy())
        rec["joint_q"].append(st["joint_q"].cpu().numpy().copy())
        rec["joint_qd"].append(st["joint_qd"].cpu().numpy().copy())

    record()
    env.task.clear_errors()
    bar = progress(total=steps, desc="simulating", unit="step")
    with torch.no_grad(), bar, small_batch_threads(env.device, W):
        for k in range(steps):
            bar.update(1)
            obs, reward, dones, _ = env.step(ac.policy(obs))
            record()
            active = ((k + 1) * dt <= durations + 1e-9) & (fell_step < 0)
            reward_sum += np.where(active, reward.cpu().numpy(), 0.0)
            alive_steps += active
            term = v["terminated"].cpu().numpy().astype(bool) & active
            fell_step[term] = k + 1
            if term.any():
                fall_cause[term] = v["termination_cause"].cpu().numpy()[term]
            # Snapshot the error accumulators where a motion ends or falls at this step.
            ended = (was_active & ~active) | term
            if ended.any():
                err_at_end[ended] = v["error_sum"].cpu().numpy()[ended]
                count_at_end[ended] = v["error_count"].cpu().numpy()[ended]
            was_active = active & ~term
    if was_active.any():
        err_at_end[was_active] = v["error_sum"].cpu().numpy()[was_active]
        count_at_end[was_active] = v["error_count"].cpu().numpy()[was_active]
    arrays = {k: np.stack(x, axis=1) for k, x in rec.items()}  # (W, steps + 1, ...)
    results = []
    for i, m in enumerate(motions):
        n = m.shape[0] if cfg.seconds is None else int(round(cfg.seconds * fps)) + 1
        at_policy_rate = MotionStates(
            root_pos=arrays["root_pos"][i],
            root_quat=arrays["root_quat"][i],
            joint_pos=arrays["joint_q"][i],
            joint_vel=arrays["joint_qd"][i],
            fps=1.0 / dt,
        )
        s = resample_states(at_policy_rate, fps)
        states = MotionStates(s.root_pos[:n], s.root_quat[:n], s.joint_pos[:n], s.joint_vel[:n], fps)
        fell = fell_step[i] >= 0
        errors = {name: float(err_at_end[i, c] / max(count_at_end[i], 1)) for c, name in enumerate(ERROR_TERMS)}
        results.append(
            TrackResult(
                states=states,
                features=features_from_states(states),
                errors=errors,
                fell=bool(fell),
                fall_time_s=float(fell_step[i] * dt) if fell else None,
                mean_reward=float(reward_sum[i] / max(alive_steps[i], 1)),
                fall_causes=tuple(c for b, c in enumerate(TERMINATION_CAUSES) if int(fall_cause[i]) >> b & 1),
            )
        )
    return results


FALL_CAUSE_WORDS = {
    "nonfoot_contact": "a body other than the feet touched the ground",
    "nan_reset": "the simulation diverged (NaN) and was reset",
    "height_error": "the root was more than {h:g} m above or below the reference's",
    "rotation_error": "the root's tilt was more than {r:.0f} deg off the reference's",
}
"""What each of ``kernels.tracking.TERMINATION_CAUSES`` means, in words ({h}, {r}: the task's thresholds)."""


def describe_fall(result: TrackResult, reference: np.ndarray, fps: float, task: TrackingConfig | None = None) -> str:
    """Why a tracked motion's first termination happened, in words, with the robot's and the reference's root at that
    moment: tilt from upright [deg] (robot.motion.root_tilt_deg: the root's up axis against the world's), the angle
    between their heading-free rotations [deg] (what the rotation criterion compares) and root height [m].
    ``reference``: the (n, 47) motion tracked, at ``fps``; "" when the robot did not fall."""
    if not result.fell or result.fall_time_s is None:
        return ""
    from robotmdm.robot.motion import ROOT_HEIGHT, ROOT_ROT, root_tilt_deg
    from robotmdm.robot.rotations import quat_conj, quat_from_rotvec, quat_mul, quat_to_rotvec

    task = task or TrackingConfig()
    sim = result.features
    k = min(int(round(result.fall_time_s * fps)), len(sim) - 1)
    ended = k >= len(reference)  # past the reference's end the environment had moved on to a clip's first frame
    j = min(k, len(reference) - 1)
    words = [
        FALL_CAUSE_WORDS.get(c, c).format(h=task.max_height_error, r=math.degrees(task.max_rot_error))
        for c in result.fall_causes
    ] or ["the episode ended"]
    r_sim, r_ref = sim[k, ROOT_ROT].astype(np.float64), reference[j, ROOT_ROT].astype(np.float64)
    apart = math.degrees(float(np.linalg.norm(quat_to_rotvec(quat_mul(quat_conj(quat_from_rotvec(r_sim)),
                                                                      quat_from_rotvec(r_ref))))))  # fmt: skip
    tilt_sim, tilt_ref = root_tilt_deg(sim[k : k + 1])[0], root_tilt_deg(reference[j : j + 1])[0]
    where = "its last frame, " if ended else ""
    return (
        f"{'; '.join(words)} (robot: tilt {tilt_sim:.0f} deg, root {sim[k, ROOT_HEIGHT]:.2f} m; reference, "
        f"{where}tilt {tilt_ref:.0f} deg, root {reference[j, ROOT_HEIGHT]:.2f} m; "
        f"rotations without heading {apart:.0f} deg apart)"
    )


@dataclass
class EvaluateTrackingConfig:
    """Table 3 protocol."""

    episodes: int = 2048
    """Simulated episodes (= parallel worlds)."""
    episode_seconds: float = 30.0
    """Length of each episode [s]."""
    randomize: bool = False
    """Domain randomisation and pushes during evaluation."""
    random_start: bool = False
    """Every episode (and every restart after a fall or a finished motion) starts at a uniformly random
    frame of its motion, as the paper runs Table 3; False: at the motion's first frame."""
    device: str | None = None
    """Warp / torch device; None: CUDA where present."""
    seed: int = 0
    """Seed of motion sampling and of the simulator."""
    progress: bool = True
    """Show a tqdm progress bar."""
    task: TrackingConfig = field(default_factory=TrackingConfig)
    """Tracking task (window, action scale); auto-reset is forced, the RSI frame follows ``random_start``."""
    engine: str = "warp"
    """Simulator: 'warp' (ours) or 'mujoco' (MuJoCo C on the CPU, nominal robot: sim-to-sim)."""
    mujoco: MujocoEngineConfig = field(default_factory=MujocoEngineConfig)
    """MuJoCo engine options (worlds and seed are set here)."""


def _mean_ci(x: np.ndarray) -> dict[str, float]:
    x = np.asarray(x, dtype=np.float64)
    n = max(len(x), 1)
    return {"mean": float(x.mean()), "ci95": float(1.96 * x.std(ddof=1) / math.sqrt(n)) if n > 1 else 0.0}


def evaluate_tracking(policy, motions: list[np.ndarray], fps: float = MOTION_FPS, config=None) -> dict[str, Any]:
    """Table 3: the five tracking errors and the fall rate, each mean +- 95 % interval over episodes."""
    cfg = config or EvaluateTrackingConfig()
    check_track_seconds(cfg.episode_seconds)
    steps = max(1, int(round(cfg.episode_seconds / 0.02)))
    task = TrackingConfig(
        **{
            **cfg.task.__dict__,
            "rsi_random_frame": bool(cfg.random_start),
            "auto_reset": True,
            "max_episode_steps": steps + 1,
            "seed": cfg.seed,
        }
    )
    env = make_env(cfg.engine, motions, fps, task, cfg.episodes, cfg.device, cfg.randomize, cfg.seed, cfg.mujoco)
    ac = _policy(policy, env.device)
    _check_policy(ac, env)
    obs = env.reset()
    env.task.clear_errors()
    falls = torch.zeros(env.num_envs, device=env.device)
    terminated, cause = env.task.views["terminated"], env.task.views["termination_cause"]
    bits = torch.tensor([1 << k for k in range(len(TERMINATION_CAUSES))], dtype=cause.dtype, device=env.device)
    by_cause = torch.zeros(env.num_envs, len(bits), device=env.device)  # (W, causes) terminations
    with torch.no_grad(), small_batch_threads(env.device, env.num_envs):
        for _ in tqdm(range(steps), disable=not cfg.progress, desc="evaluate tracking"):
            obs, _, _, _ = env.step(ac.policy(obs))
            falls += terminated.float()
            by_cause += ((cause[:, None] & bits) != 0).float()
    es = env.task.views["error_sum"].cpu().numpy()
    n = np.maximum(env.task.views["error_count"].cpu().numpy(), 1)[:, None]
    per_episode = es / n
    fell = (falls.cpu().numpy() > 0).astype(np.float64)
    out: dict[str, Any] = {name: _mean_ci(per_episode[:, c]) for c, name in enumerate(ERROR_TERMS)}
    out["fall_rate"] = _mean_ci(fell)
    out["falls_per_episode"] = _mean_ci(falls.cpu().numpy())
    # Fraction of episodes with at least one termination of each cause (a step may have several).
    hit = by_cause.cpu().numpy() > 0
    out["fall_rate_by_cause"] = {n: _mean_ci(hit[:, k].astype(np.float64)) for k, n in enumerate(TERMINATION_CAUSES)}
    out["episodes"] = int(cfg.episodes)
    out["random_start"] = bool(cfg.random_start)
    out["randomized_robot"] = bool(cfg.randomize)
    out["episode_seconds"] = float(cfg.episode_seconds)
    out["motions"] = len(motions)
    return out


def tracking_report(policy, clips, config: TrackConfig | None = None, batch: int = 1024) -> dict[str, Any]:
    """Per family and clean vs defective: mean errors, fall rate, mean episode length and reward.

    ``clips``: :class:`robotmdm.robot.clip.Clip` list (features, meta with family and defects).
    """
    groups: dict[str, list[TrackResult]] = {}
    for start in tqdm(range(0, len(clips), batch), desc="tracking report", disable=len(clips) <= batch):
        chunk = clips[start : start + batch]
        results = simulate_tracking(policy, [c.features for c in chunk], chunk[0].fps, config)
        for c, r in zip(chunk, results, strict=True):
            kind = "defective" if c.meta.get("defects") else "clean"
            for key in (f"{c.meta.get('family', 'unknown')}/{kind}", kind):
                groups.setdefault(key, []).append(r)

    def summary(rs: list[TrackResult]) -> dict[str, float]:
        row = {name: float(np.mean([r.errors[name] for r in rs])) for name in ERROR_TERMS}
        row["fall_rate"] = float(np.mean([r.fell for r in rs]))
        row["mean_reward"] = float(np.mean([r.mean_reward for r in rs]))
        row["mean_episode_s"] = float(
            np.mean([r.fall_time_s if r.fell else (r.states.n_frames - 1) / r.states.fps for r in rs])
        )
        row["clips"] = len(rs)
        return row

    return {key: summary(rs) for key, rs in sorted(groups.items())}
