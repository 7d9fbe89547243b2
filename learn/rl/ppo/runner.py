"""OnPolicyRunner: rollouts -> PPO updates, with a wall-clock budget, logs, checkpoints and exact resume.

Files under ``log_dir``: ``progress.csv`` (one row per iteration), ``model_XXXXXX.pt`` with
``model_XXXXXX.pt.json`` cards (``learn/checkpoint.py``, kind ``ppo_policy``), and TensorBoard
events when ``tensorboard`` is installed. A checkpoint holds everything the next iteration depends
on (model, optimiser, normaliser, learning rate, torch/numpy/python RNG states, the current
observation, episode trackers, iteration and step counters, and the environment's own
``state_dict`` when it has one), so ``k`` iterations, save, load, ``k`` more iterations gives the
same parameters bit for bit as ``2k`` iterations in one go (on CPU).

In a torch.distributed process group (``torchrun``, learn/distributed.py) each rank drives its own
environment and samples its own actions (torch/numpy/python seeded with ``seed + rank``), starts from
rank 0's networks and keeps them equal through PPO's synchronised update; rank 0 alone writes the
CSV, TensorBoard events and checkpoints, and all ranks stop together (rank 0 checks the budget). On
resume every rank loads the networks, optimiser and learning rate; the environment state, observation,
episode trackers and RNG states in the checkpoint are rank 0's, so the other ranks start fresh
episodes with RNGs seeded from ``seed + rank`` and the iteration.
"""

from __future__ import annotations

import dataclasses
import random
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import check_shapes, load_checkpoint, save_checkpoint
from robotmdm.learn.rl.ppo.algorithm import PPO, PPOConfig
from robotmdm.learn.rl.ppo.env_api import VecEnv
from robotmdm.learn.rl.ppo.networks import ActorCritic, PolicyConfig
from robotmdm.learn.training import CsvLog, WallClock, small_batch_threads
from robotmdm.robot.config_fields import added_later
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import sha256_file

CHECKPOINT_KIND = "ppo_policy"


@dataclass
class RunnerConfig:
    """One PPO training run."""

    seed: int = 0
    """Seeds torch, numpy and python's random before the networks are built."""
    num_steps_per_env: int = 24
    """Environment steps per environment per iteration (rollout length)."""
    max_iterations: int = 1500
    """Train until this many iterations in total (counting those of a resumed checkpoint)."""
    minutes: float | None = None
    """Wall-clock budget of this call to ``learn`` [min]; checked between iterations. None: no limit."""
    save_interval: int = 50
    """Save a checkpoint every this many iterations (and always at the end)."""
    log_dir: str = "runs/ppo"
    """Folder for progress.csv, checkpoints and TensorBoard events."""
    dataset_hash: str | None = None
    """Hash of the motion dataset the environment tracks, copied into every checkpoint card."""
    warm_start: dict | None = None
    """The checkpoint the run started from, ``{"file": path, "sha256": hex}`` (None: from scratch), copied into
    every checkpoint card so that a chain of fine-tunes can be traced back to its first policy."""
    task: dict | None = added_later(None)
    """The tracking task the environment was built with (``dataclasses.asdict`` of kernels.tracking.TrackingConfig:
    its reward shape, terminations and window), copied into every checkpoint card; None: not recorded."""
    progress: bool = True
    """Show a tqdm progress bar."""
    tensorboard: bool = True
    """Also write TensorBoard events when the tensorboard package is installed."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Algorithm hyper-parameters."""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """Network architecture."""


# ---------------------------------------------------------------------------------------------
# RNG state (torch, CUDA, numpy, python) as weights_only-loadable tensors and numbers
# ---------------------------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 - the legacy global generator is what other code shares
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    _, keys, pos, has_gauss, cached = np.random.get_state()  # noqa: NPY002
    py_version, py_state, py_gauss = random.getstate()
    out: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(keys.astype(np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "python": {"version": int(py_version), "state": torch.tensor(py_state, dtype=torch.int64), "gauss": py_gauss},
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        out["cuda"] = torch.cuda.get_rng_state_all()
    return out


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state(  # noqa: NPY002
        ("MT19937", n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    p = state["python"]
    random.setstate((p["version"], tuple(int(v) for v in p["state"].tolist()), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def latest_checkpoint(log_dir: str | Path, prefix: str = "model_") -> Path | None:
    """The checkpoint with the highest iteration number under ``log_dir`` that has its card, or None."""
    paths = sorted(p for p in Path(log_dir).glob(f"{prefix}*.pt") if p.with_name(p.name + ".json").is_file())
    return paths[-1] if paths else None


def _scalar(v: Any) -> float:
    return float(v.float().mean()) if isinstance(v, torch.Tensor) else float(v)


def _accumulate(group: str, values: dict[str, Any], sums: dict[Any, Any], counts: dict[Any, Any]) -> None:
    """Add one step's logged values to the running sums, on the device: a tensor's mean that is NaN
    (the environment's "no episode ended this step") counts nothing. When every value is a 0-d tensor
    of one dtype (TrackingEnv's episode terms) they are summed as one stacked vector: a few kernel
    launches per step instead of a few per term, the same float64 additions."""
    if not values:
        return
    vals = list(values.values())
    if all(isinstance(v, torch.Tensor) and v.dim() == 0 for v in vals) and len({v.dtype for v in vals}) == 1:
        key = (group, *values)
        vec = torch.stack([v.detach() for v in vals]).double()
        seen = torch.isfinite(vec)
        sums[key] = sums.get(key, 0.0) + torch.where(seen, vec, 0.0)
        counts[key] = counts.get(key, 0) + seen.long()
        return
    for k, v in values.items():
        name = f"{group}/{k}"
        if isinstance(v, torch.Tensor):
            value = v.detach().double().mean()
            seen = torch.isfinite(value)
            sums[name] = sums.get(name, 0.0) + torch.where(seen, value, 0.0)
            counts[name] = counts.get(name, 0) + seen.long()
        else:
            sums[name] = sums.get(name, 0.0) + float(v)
            counts[name] = counts.get(name, 0) + 1


def _means(sums: dict[Any, Any], counts: dict[Any, Any]) -> dict[str, float]:
    """name -> mean over the steps that logged it (names never logged are left out)."""
    out: dict[str, float] = {}
    for key, total in sums.items():
        if isinstance(key, tuple):  # a stacked group: (group, name, name, ...)
            group, names = key[0], key[1:]
            t = total.cpu().tolist()
            c = counts[key].cpu().tolist()
            out.update({f"{group}/{n}": t[i] / c[i] for i, n in enumerate(names) if c[i] > 0})
        else:
            c = int(counts[key])
            if c > 0:
                out[key] = _scalar(total) / c
    return out


class OnPolicyRunner:
    """Drives a :class:`VecEnv` with :class:`PPO`: ``learn()`` until ``max_iterations`` or the budget."""

    def __init__(self, env: VecEnv, config: RunnerConfig):
        self.env, self.cfg = env, config
        self.device = torch.device(getattr(env, "device", "cpu"))
        self.dist = ddp.context()
        seed_everything(config.seed)
        ac = ActorCritic(env.num_obs, env.num_actions, config.policy)
        self.alg = PPO(ac, config.ppo, env.num_envs, config.num_steps_per_env, self.device)
        if self.dist.enabled:
            ddp.broadcast_module(ac)  # rank 0's networks everywhere
            if not self.dist.is_main:  # own action noise and minibatch order per rank (rank 0: as one process)
                seed_everything(config.seed + self.dist.rank)
        self.log_dir = Path(config.log_dir)
        self.iteration = 0
        self.env_steps = 0
        self.wall_time_s = 0.0
        self.obs: torch.Tensor | None = None
        self._ep_return = torch.zeros(env.num_envs, device=self.device)
        self._ep_length = torch.zeros(env.num_envs, device=self.device)
        self._recent_returns: deque[float] = deque(maxlen=100)
        self._recent_lengths: deque[float] = deque(maxlen=100)
        self.last_metrics: dict[str, float] = {}
        self.last_checkpoint: Path | None = None
        self.stopped_by: str | None = None

    @property
    def actor_critic(self) -> ActorCritic:
        return self.alg.actor_critic

    # ------------------------------------------------------------------ training
    def learn(self) -> dict[str, Any]:
        """Run iterations until ``max_iterations`` or the ``minutes`` budget; checkpoint at the end.

        Returns a summary: iterations, env_steps, stopped_by ('max_iterations' or 'budget'),
        checkpoint path, and the last iteration's metrics.
        """
        cfg = self.cfg
        clock = WallClock(cfg.minutes, ctx=self.dist)
        if self.obs is None:
            self.obs = self.env.reset().to(self.device)
        main = self.dist.is_main
        csv_log = CsvLog(self.log_dir / "progress.csv") if main else None
        writer = self._tensorboard() if main else None
        self.stopped_by = None  # unknown in the periodic checkpoints
        stopped_by = "max_iterations"
        bar = tqdm(total=cfg.max_iterations, initial=self.iteration, disable=not (cfg.progress and main), desc="ppo")
        try:
            while self.iteration < cfg.max_iterations:
                if clock.out_of_time():  # rank 0 decides, all stop together
                    stopped_by = "budget"
                    break
                t0 = time.monotonic()
                row = self._iteration()
                dt = time.monotonic() - t0
                self.wall_time_s += dt
                row = {
                    "iteration": self.iteration,
                    "env_steps": self.env_steps,
                    "wall_time_s": self.wall_time_s,
                    "steps_per_s": self.env.num_envs * cfg.num_steps_per_env / max(dt, 1e-9),
                    **row,
                }
                self.last_metrics = row
                if csv_log is not None:
                    csv_log.write(row)
                if writer is not None:
                    for k, v in row.items():
                        writer.add_scalar(k, v, self.iteration)
                bar.update(1)
                bar.set_postfix(ret=f"{row['mean_return']:.3g}", kl=f"{row['kl']:.3g}")
                if cfg.save_interval > 0 and self.iteration % cfg.save_interval == 0:
                    self.save()
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        self.stopped_by = stopped_by
        self.save()  # always (again) at the end, with the reason it stopped
        ddp.barrier()  # the checkpoint exists for every rank once this returns
        return {
            "iterations": self.iteration,
            "env_steps": self.env_steps,
            "stopped_by": self.stopped_by,
            "checkpoint": str(self.last_checkpoint),
            "metrics": dict(self.last_metrics),
        }

    def _iteration(self) -> dict[str, float]:
        env, alg = self.env, self.alg
        # Logging state stays on the device during the rollout and reaches the host once per
        # iteration (a .item() or .tolist() per step would synchronise the GPU every step).
        term_sums: dict[str, Any] = {}
        term_counts: dict[str, int] = {}
        ended_steps, return_steps, length_steps = [], [], []
        obs = self.obs
        assert obs is not None
        with small_batch_threads(self.device, env.num_envs):  # act on W rows: one CPU thread for small W
            for _ in range(self.cfg.num_steps_per_env):
                actions = alg.act(obs)
                obs, rewards, dones, infos = env.step(actions)
                obs, rewards, dones = obs.to(self.device), rewards.to(self.device), dones.to(self.device)
                alg.process_env_step(rewards, dones, infos)
                # Episode bookkeeping (undiscounted returns of finished episodes, for the log).
                self._ep_return += rewards
                self._ep_length += 1
                ended = dones.bool()
                ended_steps.append(ended)
                return_steps.append(self._ep_return.clone())
                length_steps.append(self._ep_length.clone())
                self._ep_return.masked_fill_(ended, 0.0)
                self._ep_length.masked_fill_(ended, 0.0)
                for group in ("episode", "log"):
                    _accumulate(group, infos.get(group) or {}, term_sums, term_counts)
        masks = torch.stack(ended_steps).cpu()
        returns, lengths = torch.stack(return_steps).cpu(), torch.stack(length_steps).cpu()
        for t in range(masks.shape[0]):  # step-major, environment order: as the episodes ended
            self._recent_returns.extend(returns[t][masks[t]].tolist())
            self._recent_lengths.extend(lengths[t][masks[t]].tolist())
        self.obs = obs
        self.env_steps += env.num_envs * self.cfg.num_steps_per_env
        alg.compute_returns(obs)
        mean_reward = float(alg.storage.rewards.mean())
        metrics = alg.update()
        self.iteration += 1
        nan = float("nan")
        row = {
            "mean_return": float(np.mean(self._recent_returns)) if self._recent_returns else nan,
            "mean_episode_length": float(np.mean(self._recent_lengths)) if self._recent_lengths else nan,
            "mean_step_reward": mean_reward,
            **metrics,
        }
        means = _means(term_sums, term_counts)  # one host read per iteration
        row.update(means)
        return row

    def _tensorboard(self):
        if not self.cfg.tensorboard:
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            return None
        return SummaryWriter(log_dir=str(self.log_dir))

    # ------------------------------------------------------------------ checkpoints
    def save(self, path: str | Path | None = None) -> Path:
        """Atomic checkpoint + card (default ``log_dir/model_<iteration>.pt``)."""
        path = Path(path) if path is not None else self.log_dir / f"model_{self.iteration:06d}.pt"
        if not self.dist.is_main:  # rank 0 writes; the others only know where
            self.last_checkpoint = path
            return path
        env_state = self.env.state_dict() if hasattr(self.env, "state_dict") else None
        state = {
            "alg": self.alg.state_dict(),
            "arch": {
                "num_obs": self.env.num_obs,
                "num_actions": self.env.num_actions,
                "policy": dataclasses.asdict(self.cfg.policy),
            },
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "wall_time_s": self.wall_time_s,
            "rng": rng_state(),
            "obs": self.obs,
            "ep_return": self._ep_return,
            "ep_length": self._ep_length,
            "recent_returns": list(self._recent_returns),
            "recent_lengths": list(self._recent_lengths),
            "env": env_state,
        }
        card = {
            "config": dataclasses.asdict(self.cfg),
            "dataset_hash": self.cfg.dataset_hash,
            "iterations": self.iteration,
            "steps": self.env_steps,
            "wall_time_s": self.wall_time_s,
            "num_envs": self.env.num_envs,
            "num_obs": self.env.num_obs,
            "num_actions": self.env.num_actions,
            "device": str(self.device),
            "stopped_by": self.stopped_by,
            "metrics": {k: v for k, v in self.last_metrics.items() if np.isfinite(v)},
        }
        self.last_checkpoint = save_checkpoint(path, CHECKPOINT_KIND, state, card)
        return self.last_checkpoint

    def warm_start(self, path: str | Path) -> dict[str, Any]:
        """Start from the weights (and observation normaliser) of a full or slim checkpoint; the
        optimiser and the episodes start afresh, the iteration and step counters continue. The
        adaptive learning rate continues from the one the checkpoint's card recorded (a converged
        policy's is far below the configured start: restarting at it moves the policy by a KL of
        several nats in the first update and undoes the warm start)."""
        state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=self.device)
        arch = state["arch"]
        if (arch["num_obs"], arch["num_actions"]) != (self.env.num_obs, self.env.num_actions):
            raise InputError(
                f"{path}: checkpoint is for {arch['num_obs']} observations / {arch['num_actions']} actions, "
                f"the environment has {self.env.num_obs} / {self.env.num_actions}"
            )
        check_shapes(path, self.actor_critic, state["alg"]["model"])
        self.actor_critic.load_state_dict(state["alg"]["model"])
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.wall_time_s = float(state["wall_time_s"])
        lr = (card.get("metrics") or {}).get("learning_rate")
        if lr is not None and float(lr) > 0:
            self.alg.learning_rate = float(lr)  # the optimiser's LR tensor, in place
        return card

    def load(self, path: str | Path) -> dict[str, Any]:
        """Restore everything :meth:`save` wrote; the next ``learn`` continues exactly. Returns the card."""
        state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=self.device)
        arch = state["arch"]
        if (arch["num_obs"], arch["num_actions"]) != (self.env.num_obs, self.env.num_actions):
            raise InputError(
                f"{path}: checkpoint is for {arch['num_obs']} observations / {arch['num_actions']} actions, "
                f"the environment has {self.env.num_obs} / {self.env.num_actions}"
            )
        check_shapes(path, self.actor_critic, state["alg"]["model"])
        if state["ep_return"].shape[0] != self.env.num_envs:
            raise InputError(
                f"{path}: checkpoint has {state['ep_return'].shape[0]} environments, "
                f"the environment has {self.env.num_envs}"
            )
        self.alg.load_state_dict(state["alg"])
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.wall_time_s = float(state["wall_time_s"])
        self._ep_return = state["ep_return"].to(self.device)
        self._ep_length = state["ep_length"].to(self.device)
        self._recent_returns = deque(state["recent_returns"], maxlen=100)
        self._recent_lengths = deque(state["recent_lengths"], maxlen=100)
        if self.dist.enabled and not self.dist.is_main:  # rank 0's episodes and RNG streams: start afresh
            self._ep_return.zero_()
            self._ep_length.zero_()
            self._recent_returns.clear()
            self._recent_lengths.clear()
            self.obs = None
            seed_everything(self.cfg.seed + self.dist.rank + 7919 * self.iteration)
            self.last_metrics = dict(card.get("metrics", {}))
            self.last_checkpoint = Path(path)
            return card
        if state.get("env") is not None and hasattr(self.env, "load_state_dict"):
            self.env.load_state_dict(state["env"])
            self.obs = state["obs"].to(self.device)
        else:  # the environment cannot restore its state: start fresh episodes
            self.obs = None
        set_rng_state(state["rng"])
        self.last_metrics = dict(card.get("metrics", {}))
        self.last_checkpoint = Path(path)
        return card


def export_policy(src: str | Path, dst: str | Path) -> Path:
    """Write a slim ``ppo_policy`` checkpoint: the actor-critic weights (observation normaliser
    included), its architecture and counters, without the optimiser, RNG and rollout buffers.

    This is what the project ships (a few MB) and what :func:`load_policy` and a warm start
    (``train-policy --init``) read; exact resume needs the full checkpoint.
    """
    state, card = load_checkpoint(src, CHECKPOINT_KIND)
    slim = {
        "alg": {"model": state["alg"]["model"]},
        "arch": state["arch"],
        "iteration": int(state["iteration"]),
        "env_steps": int(state["env_steps"]),
        "wall_time_s": float(state["wall_time_s"]),
    }
    card = {k: v for k, v in card.items() if k not in ("kind", "version", "file", "bytes", "sha256", "saved_at")}
    card["exported_from"] = {"file": Path(src).name, "sha256": sha256_file(src)}
    card["slim"] = True
    return save_checkpoint(dst, CHECKPOINT_KIND, slim, card)


def load_policy(path: str | Path, device: str | torch.device = "cpu") -> ActorCritic:
    """The frozen actor-critic of a ``ppo_policy`` checkpoint (eval mode, no gradients). Loading
    leaves torch's random stream as it was (the networks' random initialisation, overwritten here,
    draws from a forked stream), so a training that loads a policy on the side samples as without it."""
    state, _ = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    arch = state["arch"]
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    cfg = PolicyConfig(**{k: v for k, v in arch["policy"].items() if k in fields})
    with torch.random.fork_rng(devices=[]):
        ac = ActorCritic(arch["num_obs"], arch["num_actions"], cfg)
    check_shapes(path, ac, state["alg"]["model"])
    ac.load_state_dict(state["alg"]["model"])
    ac.to(device).eval().requires_grad_(False)
    return ac
