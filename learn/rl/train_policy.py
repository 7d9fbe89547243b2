"""Entry points of stages 1 and 2: train the tracking policy (PPO) and its critic v(m) (Alg. 1).

``train_policy``: the tracking environment (learn/rl/tracking_env.py) over a dataset split, PPO
(learn/rl/ppo) with a motion encoder on the reference window, a wall-clock budget and resume from
the newest checkpoint in ``out`` (the networks, optimiser, normaliser and RNG states resume
exactly; the simulator restarts its episodes by RSI).

``train_motion_critic``: freeze the policy, roll it out in the same randomised environment
(RSI: random clip, random frame, random heading), record (m_t, r_t, done_t) and fit v(m_t) on the
window alone (learn/rl/critic.py); then validate on held-out clips: Spearman correlation between
v(m_t) and the realised discounted return, and the AUC of ranking defective clips below clean
ones by Realism.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robotmdm.kernels.tracking import PROPRIO_DIM, TrackingConfig
from robotmdm.robot.config_fields import added_later
from robotmdm.robot.errors import InputError


def _default_runner():
    from robotmdm.learn.rl.ppo.networks import PolicyConfig
    from robotmdm.learn.rl.ppo.runner import RunnerConfig

    return RunnerConfig(num_steps_per_env=24, save_interval=50, policy=PolicyConfig(motion_encoder_start=PROPRIO_DIM))


@dataclass
class TrainPolicyConfig:
    """``robotmdm train-policy``."""

    dataset: str = "runs/dataset"
    """Dataset folder (robotmdm dataset build)."""
    split: str = "train"
    """Split whose clips the policy learns to track."""
    out: str = "runs/policy"
    """Folder for checkpoints (model_XXXXXX.pt + cards) and progress.csv."""
    worlds: int = 4096
    """Parallel simulated worlds."""
    device: str | None = None
    """Warp / torch device; None: CUDA where present."""
    seed: int = 0
    """Seed of torch, numpy, python and of the simulator's streams."""
    minutes: float | None = None
    """Wall-clock budget of this call [min]; training resumes from the newest checkpoint next time."""
    max_iterations: int = 3000
    """Total PPO iterations (counting resumed ones)."""
    resume: bool = True
    """Continue from the newest checkpoint in ``out`` when there is one."""
    init: str | None = None
    """Warm start from this policy checkpoint (e.g. the shipped checkpoints/policy.pt) when ``out``
    holds no checkpoint: weights and normaliser are loaded, the optimiser starts afresh."""
    randomize: bool = True
    """Domain randomisation and pushes (kernels/randomization.py)."""
    max_clips: int | None = None
    """Use only the first N clips of the split (tiny runs)."""
    extra_motions: list[str] = field(default_factory=list)
    """Motions tracked besides the split's clips (the paper's Sec. 4.3 retraining on generated
    motions, or a broader distribution): each a folder of ``.npz`` motion files (robotmdm generate)
    or a dataset folder (its ``split`` clips: imported mocap, ``dataset augment`` copies)."""
    extra_repeat: list[int] = field(default_factory=list)
    """How many times each ``extra_motions`` source's motions are listed, in the order of the
    sources (missing entries: 1). RSI draws a clip uniformly from the list, so a source of m clips
    repeated k times starts k m / (total listed) of the episodes: the way to give a small source
    (a few dozen real mocap clips beside thousands of library clips) a fixed share."""
    anchor_coef: float = 0.0
    """> 0: keep the policy near the ``init`` policy on the split's own clips (PPO's anchor term,
    learn.rl.ppo.algorithm.PPO.set_anchor: c KL(pi_init || pi) on the worlds that track them), so that
    a fine-tune on ``extra_motions`` does not forget them; the extras are learnt freely. Needs ``init``."""
    cuda_graph_update: bool = True
    """On CUDA, replay PPO's minibatch steps from a CUDA graph (PPOConfig.cuda_graph_update): the same updates,
    less host overhead (bench/ppo_throughput.py's ``update`` row measures it). False: the eager update."""
    cuda_graph_act: bool = True
    """On CUDA, replay the rollout's inference (PPO.act) from a CUDA graph (PPOConfig.cuda_graph_act;
    bench/ppo_throughput.py's ``collection_graph`` row). False: the eager act."""
    cuda_graph_store: bool = False
    """With the graphed act, also the storage's writes of its outputs inside the graph (PPOConfig.cuda_graph_store;
    ``collection_graph_store`` row)."""
    task: TrackingConfig = field(default_factory=TrackingConfig)
    """Tracking task: reference window, reward, terminations, episode length."""
    runner: Any = field(default_factory=_default_runner)
    """learn.rl.ppo.runner.RunnerConfig (PPO and network settings); seed/minutes/log_dir set from here."""


def _warm_start_card(init: str | None) -> dict | None:
    """The ``--init`` checkpoint as the card names it: its path and content hash."""
    if init is None:
        return None
    from robotmdm.robot.fileio import sha256_file

    if not Path(init).is_file():
        raise InputError(f"{init}: checkpoint not found (--init)")
    return {"file": str(init), "sha256": sha256_file(init)}


def _clips(dataset: str, split: str, max_clips: int | None):
    from robotmdm.robot.dataset import load_dataset

    ds = load_dataset(dataset)
    clips = ds.split(split)
    if max_clips is not None:
        clips = clips[: int(max_clips)]
    if not clips:
        raise InputError(f"{dataset}: split {split!r} has no clips")
    fps = {float(c.fps) for c in clips}
    if len(fps) != 1:
        raise InputError(f"{dataset}: clips of split {split!r} have several frame rates {sorted(fps)}")
    return ds, clips, fps.pop()


def combined_data_hash(dataset_hash: str, extra_hashes: list[str]) -> str:
    """What a checkpoint was trained on: the dataset's hash, combined with its extra sources' (in order) if any."""
    if not extra_hashes:
        return dataset_hash
    import hashlib

    return hashlib.sha256("+".join([dataset_hash, *extra_hashes]).encode()).hexdigest()


def load_extra_motions(
    paths: list[str], split: str, fps: float, repeat: list[int] | None = None
) -> tuple[list[np.ndarray], list[str]]:
    """Features of every extra motion source (a dataset folder: its ``split`` clips; otherwise a
    folder of ``.npz`` motions), each source's list repeated ``repeat[i]`` times (missing: 1), and
    one content hash per source (with ``xK`` appended when repeated); all must be at ``fps``."""
    repeat = list(repeat or [])
    if len(repeat) > len(paths):
        raise InputError(f"--extra-repeat: {len(repeat)} values for {len(paths)} --extra-motions sources")
    for k in repeat:
        if int(k) < 1:
            raise InputError(f"--extra-repeat: {k} is not a positive integer")
    import hashlib

    from robotmdm.robot.dataset import load_dataset, read_manifest
    from robotmdm.robot.motion import load_motion_folder

    motions: list[np.ndarray] = []
    hashes: list[str] = []
    for i, path in enumerate(paths):
        k = int(repeat[i]) if i < len(repeat) else 1
        p = Path(path)
        if (p / "manifest.json").is_file():
            read_manifest(p)
            ds = load_dataset(p)
            clips = ds.split(split)
            if not clips:
                raise InputError(f"{p}: --extra-motions dataset has no {split!r} clips")
            feats, rates, digest = [c.features for c in clips], {float(c.fps) for c in clips}, ds.data_hash
        elif p.is_dir():
            feats, rate = load_motion_folder(p)
            rates = {float(rate)}
            h = hashlib.sha256()
            for f in feats:
                h.update(np.ascontiguousarray(f, dtype=np.float32).tobytes())
            digest = h.hexdigest()
        else:
            raise InputError(f"{p}: --extra-motions folder not found")
        if rates != {fps}:
            got = ", ".join(f"{r:g}" for r in sorted(rates))
            raise InputError(f"{p}: motions at {got} fps, the dataset's at {fps:g} fps")
        motions += feats * k  # the same arrays k times: k times the source's share of RSI draws
        hashes.append(digest if k == 1 else f"{digest}x{k}")
    return motions, hashes


def _env(motions, fps, task: TrackingConfig, worlds: int, device, randomize: bool, seed: int):
    """Tracking env over ``motions`` (each (n_i, 47) features), the task seeded with ``seed``."""
    from robotmdm.learn.rl.tracking_env import make_tracking_env

    return make_tracking_env(motions, fps, dataclasses.replace(task, seed=seed), worlds, device, randomize, seed)


def train_policy(config: TrainPolicyConfig) -> dict[str, Any]:
    """Train (or continue training) the tracking policy; returns the runner's summary."""
    from robotmdm.learn import distributed as ddp
    from robotmdm.learn.rl.ppo.runner import OnPolicyRunner, latest_checkpoint

    cfg = config
    if cfg.anchor_coef < 0:
        raise InputError(f"--anchor-coef must be >= 0, got {cfg.anchor_coef}")
    if cfg.anchor_coef > 0 and cfg.init is None:
        raise InputError("--anchor-coef needs --init (the policy to stay near)")
    warm = _warm_start_card(cfg.init)  # before the env is built: a missing --init fails at once
    ctx, dev = ddp.init_distributed(cfg.device)
    # Several processes (torchrun): one GPU and its own worlds (seed + rank) per rank, learn/distributed.py.
    device = str(dev) if ctx.enabled else cfg.device
    ds, clips, fps = _clips(cfg.dataset, cfg.split, cfg.max_clips)
    extra, extra_hashes = load_extra_motions(list(cfg.extra_motions), cfg.split, fps, list(cfg.extra_repeat))
    motions = [c.features for c in clips] + extra
    env = _env(motions, fps, cfg.task, cfg.worlds, device, cfg.randomize, cfg.seed + ctx.rank)
    data_hash = combined_data_hash(ds.data_hash, extra_hashes)
    rcfg = dataclasses.replace(
        cfg.runner, seed=cfg.seed, minutes=cfg.minutes, log_dir=cfg.out, max_iterations=cfg.max_iterations,
        dataset_hash=data_hash, warm_start=warm, task=dataclasses.asdict(cfg.task), ppo=dataclasses.replace(
            cfg.runner.ppo, anchor_coef=float(cfg.anchor_coef), cuda_graph_update=bool(cfg.cuda_graph_update),
            cuda_graph_act=bool(cfg.cuda_graph_act), cuda_graph_store=bool(cfg.cuda_graph_store),
        ),
    )  # fmt: skip
    runner = OnPolicyRunner(env, rcfg)
    if cfg.anchor_coef > 0:  # the split's clips come first in ``motions``: clip index < len(clips)
        from robotmdm.learn.rl.ppo.runner import load_policy

        clip_of_world, n_own = env.task.views["clip"], len(clips)
        runner.alg.set_anchor(load_policy(cfg.init, runner.device), lambda: clip_of_world < n_own)
    resumed = latest_checkpoint(cfg.out) if cfg.resume else None
    if resumed is not None:
        runner.load(resumed)
    elif cfg.init is not None:
        runner.warm_start(cfg.init)
    summary = runner.learn()
    summary["resumed_from"] = str(resumed) if resumed else None
    summary["warm_start"] = cfg.init if resumed is None else None
    summary["clips"] = len(clips)
    summary["extra_motions"] = len(extra)
    summary["anchor_coef"] = float(cfg.anchor_coef)
    return summary


@dataclass
class TrainCriticConfig:
    """``robotmdm train-critic``."""

    policy: str = "runs/policy"
    """Frozen policy: a ppo_policy checkpoint or a folder (its newest checkpoint)."""
    dataset: str = "runs/dataset"
    """Dataset folder."""
    split: str = "train"
    """Clips the rollouts track (validation uses the 'val' and 'test' splits)."""
    out: str = "runs/critic"
    """Folder for critic checkpoints and progress.csv."""
    worlds: int = 4096
    """Parallel simulated worlds of the rollouts."""
    rollout_steps: int = 64
    """Policy steps recorded per iteration (x worlds samples; 4096 x 64 = 262144 = the paper's batch)."""
    device: str | None = None
    """Warp / torch device; None: CUDA where present."""
    seed: int = 0
    """Seed."""
    minutes: float | None = None
    """Wall-clock budget [min]."""
    max_iterations: int = 300
    """Critic iterations (each a fresh rollout)."""
    resume: bool = True
    """Continue from the newest critic checkpoint in ``out``."""
    max_clips: int | None = None
    """Use only the first N clips (tiny runs)."""
    validate_clips: int = 256
    """Held-out clips for the Spearman and AUC validation (0 skips it)."""
    task: TrackingConfig = field(default_factory=TrackingConfig)
    """Must match the policy's tracking task (the window the critic sees is the policy's)."""
    init: str | None = None
    """Warm start from this critic checkpoint (weights and input normaliser; counters start at 0)."""
    extra_motions: list[str] | None = None
    """Motion sources tracked besides the split's clips (:func:`load_extra_motions`: folders of ``.npz`` motions,
    e.g. generated by a fine-tuned model, so that the critic sees what fine-tuning steers the generator to; or
    dataset folders, e.g. the real mocap a policy was fine-tuned on, so that the critic covers what the policy
    tracks); validation stays on the dataset's held-out clips."""
    extra_repeat: tuple[int, ...] = added_later(())
    """How many times each ``extra_motions`` source is listed (missing: 1), as TrainPolicyConfig.extra_repeat."""
    members: int = 1
    """Critic ensemble size E (1: the paper's single critic; Eq. 7 maximises mean - kappa std for E > 1)."""
    kappa: float = 1.0
    """Pessimism of the ensemble value: mean - kappa * std over the members."""
    num_epochs: int = 5
    """Passes over each rollout batch."""
    num_minibatches: int = 1
    """Adam updates per pass (the batch split into this many minibatches)."""
    input_noise: float = 0.0
    """Input-noise augmentation, in units of each column's training std (0: off)."""
    fall_penalty: float = 0.0
    """Reward subtracted at a failure (termination, not a time-out) in the critic's targets."""
    adversarial_eps: float = 0.0
    """Adversarial training bound, in units of each column's training std (0: off; CriticConfig)."""
    adversarial_steps: int = 1
    """Signed-gradient steps of the adversarial search (1: FGSM)."""


def _resolve_policy(path: str) -> Path:
    from robotmdm.learn.rl.ppo.runner import latest_checkpoint

    p = Path(path)
    if p.is_dir():
        found = latest_checkpoint(p)
        if found is None:
            raise InputError(f"{p}: no policy checkpoint (model_*.pt) in this folder")
        return found
    return p


def train_motion_critic(config: TrainCriticConfig) -> dict[str, Any]:
    """Alg. 1: record rollouts of the frozen policy and fit v(m_t); then validate."""
    from robotmdm.learn.rl.critic import CriticConfig, record_trajectories, train_critic
    from robotmdm.learn.rl.ppo.runner import latest_checkpoint, load_policy

    cfg = config
    policy_path = _resolve_policy(cfg.policy)
    ds, clips, fps = _clips(cfg.dataset, cfg.split, cfg.max_clips)
    extra, extra_hashes = load_extra_motions(list(cfg.extra_motions or []), cfg.split, fps, list(cfg.extra_repeat))
    tracked = [c.features for c in clips] + extra
    env = _env(tracked, fps, cfg.task, cfg.worlds, cfg.device, True, cfg.seed)
    ac = load_policy(policy_path, device=env.device)
    if ac.num_obs != env.num_obs:
        raise InputError(f"{policy_path}: policy expects {ac.num_obs} observations, the task has {env.num_obs}")
    window = cfg.task.window_frames
    if cfg.task.window_stride != 1:
        raise InputError("train-critic: the critic's windows are consecutive frames (window_stride must be 1)")
    obs_holder = {"obs": None}

    def windows() -> torch.Tensor:
        return env.task.views["obs"][:, env.window_slice].reshape(env.num_envs, window, -1)

    def data():
        traj, obs_holder["obs"] = record_trajectories(env, ac.policy, windows, cfg.rollout_steps, obs_holder["obs"])
        return traj

    ccfg = CriticConfig(
        future_frames=window - 1, minutes=cfg.minutes, max_iterations=cfg.max_iterations, log_dir=cfg.out,
        seed=cfg.seed, dataset_hash=combined_data_hash(ds.data_hash, extra_hashes), policy_checkpoint=str(policy_path),
        batch_size=min(262144, cfg.worlds * cfg.rollout_steps), init=cfg.init,
        extra_motions=[*(cfg.extra_motions or []), *(f"x{k}" for k in cfg.extra_repeat)] or None,
        members=cfg.members, kappa=cfg.kappa, num_epochs=cfg.num_epochs, num_minibatches=cfg.num_minibatches,
        input_noise=cfg.input_noise, fall_penalty=cfg.fall_penalty, adversarial_eps=cfg.adversarial_eps,
        adversarial_steps=cfg.adversarial_steps,
    )  # fmt: skip
    resume = latest_checkpoint(cfg.out, prefix="critic_") if cfg.resume else None
    result = train_critic(ccfg, data, resume=resume, device=env.device)
    summary: dict[str, Any] = {
        "checkpoint": str(result.checkpoint), "iterations": result.iterations, "stopped_by": result.stopped_by,
        **result.metrics,
    }  # fmt: skip
    if cfg.validate_clips > 0:
        from robotmdm.learn.checkpoint import update_card

        summary["validation"] = validate_critic(result.critic, ac, ds, cfg, fps)
        update_card(result.checkpoint, validation=summary["validation"])
    return summary


def validate_critic(critic, policy, ds, cfg: TrainCriticConfig, fps: float) -> dict[str, float]:
    """Spearman(v(m_t), realised discounted return) on held-out clips, and the AUC of ranking
    defective clips below clean ones by Realism (mean v over a clip's windows)."""
    from robotmdm.learn.rl.critic import critic_spearman, ranking_auc, realism, record_trajectories

    held = (ds.split("val") + ds.split("test"))[: cfg.validate_clips]
    if len(held) < 2:
        return {}
    worlds = min(cfg.worlds, 1024)
    env = _env([c.features for c in held], fps, cfg.task, worlds, cfg.device, True, cfg.seed + 1)
    window = cfg.task.window_frames

    def windows() -> torch.Tensor:
        return env.task.views["obs"][:, env.window_slice].reshape(env.num_envs, window, -1)

    traj, _ = record_trajectories(env, policy.policy, windows, 200, None)
    rho = critic_spearman(critic, traj, gamma=0.9)
    scores = np.array([realism(critic, c.features) for c in held])
    defective = np.array([bool(c.meta.get("defects")) for c in held])
    auc = ranking_auc(scores, defective) if 0 < defective.sum() < len(held) else float("nan")
    return {
        "spearman": float(rho),
        "auc_defective_below_clean": float(auc),
        "realism_clean": float(scores[~defective].mean()) if (~defective).any() else float("nan"),
        "realism_defective": float(scores[defective].mean()) if defective.any() else float("nan"),
        "held_out_clips": len(held),
    }
