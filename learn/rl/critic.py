"""The motion critic v(m) of Alg. 1 (DESIGN.md stage 2): the frozen policy's return from the motion alone.

The tracking policy pi(a | s, m) is frozen. A small MLP v(m_t) sees only the motion window
m_t = (f_t, f_{t+1}, ..., f_{t+K}) (the current and next K frames of the 47-column features of
``robot/motion.py``, each frame in the critic's own normalisation, flattened) and learns the
policy's expected discounted return from recorded rollouts (m_t, r_t, done_t), Eq. 3-5:

    delta_t  = r_t + gamma v(m_{t+1}) (1 - done_t) - v(m_t)                        (Eq. 3)
    target_t = v(m_t) + sum_k (gamma lambda)^k delta_{t+k}   (truncated at the end of the rollout
               and at episode ends; the truncated GAE / TD(lambda) return)          (Eq. 4)
    L        = E_t [ (v(m_t) - target_t)^2 ]                                       (Eq. 5)

with gamma 0.9, lambda 0.95, lr 3e-4 and batches of 8192 x 32 = 262144 samples in the paper.
Targets are recomputed with the current critic at the start of every epoch. A time-out
(truncation, not failure) bootstraps as in PPO: r_t <- r_t + gamma v(m_t).

Realism of a motion (Table 2, Fig. 3) is the mean of v over its windows; the fine-tuning loss
L = L_MDM - beta sum_t v(m_t) backpropagates through :meth:`MotionCritic.objective` (windows built
with ``unfold``).

Beyond the paper (issue #16): v may be an ensemble of E members fitted on Poisson(1) bootstrap
weights from different initialisations; Eq. 7 then maximises the pessimistic value
mean_e v_e - kappa std_e v_e. Inputs follow the shared rule of :mod:`robotmdm.learn.normalization`
(constant columns read as 0, clipped to +-5 std), optionally with input-noise augmentation; each
epoch may be split into several minibatches; a failure may cost a fall penalty in the targets.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from robotmdm.learn.checkpoint import check_shapes, load_checkpoint, refuse_slim_resume, save_checkpoint
from robotmdm.learn.normalization import FeatureNormalizer
from robotmdm.learn.rl.ppo.networks import MLP
from robotmdm.learn.rl.ppo.runner import latest_checkpoint, rng_state, seed_everything, set_rng_state
from robotmdm.learn.rl.ppo.storage import compute_gae
from robotmdm.learn.training import CsvLog, WallClock, small_batch_threads
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM

CHECKPOINT_KIND = "motion_critic"


@dataclass
class CriticConfig:
    """Critic training (Alg. 1)."""

    future_frames: int = 5
    """K: the window holds the current and the next K frames (must match what the policy sees)."""
    hidden: tuple[int, ...] = (256, 256, 256)
    """Hidden layer widths (paper: 3 x 256)."""
    activation: str = "elu"
    """Hidden activation."""
    gamma: float = 0.9
    """Discount of the policy's return that v predicts (paper: 0.9)."""
    lam: float = 0.95
    """TD(lambda) / GAE lambda of the targets (paper: 0.95)."""
    learning_rate: float = 3e-4
    """Adam learning rate (paper: 3e-4)."""
    batch_size: int = 262_144
    """Samples per gradient step (paper: 8192 environments x 32 steps); capped by the data size."""
    num_epochs: int = 5
    """Passes over each trajectory batch; targets are recomputed with the current critic before each."""
    num_minibatches: int = 1
    """Adam updates per epoch: each pass is split into this many minibatches (of at most ``batch_size``)."""
    members: int = 1
    """Ensemble size E (1: the paper's single critic); members differ by initialisation and bootstrap."""
    kappa: float = 1.0
    """Pessimism of the ensemble value that Eq. 7 maximises: mean - kappa * std over the members."""
    bootstrap: bool = True
    """With E > 1: weigh every sample by Poisson(1) per member (the online bootstrap), fresh each batch."""
    input_noise: float = 0.0
    """Training-input augmentation: add N(0, (input_noise * std_c)^2) to every feature column c of the
    windows (std_c the normaliser's training spread; 0: off). The targets use the clean windows."""
    fall_penalty: float = 0.0
    """Subtracted from the reward of a step that ends in a failure (termination, not a time-out): the
    return already stops at a fall (Eq. 3's (1 - done)); this also makes the fall itself cost."""
    adversarial_eps: float = 0.0
    """Adversarial training (robust regression): each minibatch is also fitted at its worst nearby input,
    x' = argmax_{|x' - x|_inf <= eps std_c} v_pess(x') (the direction a generator would push the critic, Eq. 7),
    with the clean window's target; eps in units of each column's training std (0: off)."""
    adversarial_steps: int = 1
    """Signed-gradient ascent steps that find x' (1: FGSM, x' = x + eps std sign(grad v); more: PGD with
    step 2.5 eps / steps, projected onto the box)."""
    max_grad_norm: float = 1.0
    """Global gradient-norm clip."""
    normalizer_batches: int = 1
    """Update the feature mean/std from the first this-many trajectory batches, then keep them fixed."""
    init: str | None = None
    """Warm start: weights and input normaliser of this critic checkpoint (not its optimiser or
    counters); the normaliser is then kept as loaded."""
    extra_motions: list[str] | None = None
    """Recorded on the card only: the extra motion sources the rollouts tracked, then their repeat counts
    (``xK``; train-critic)."""
    max_iterations: int = 1000
    """Train until this many trajectory batches in total (counting those of a resumed checkpoint)."""
    minutes: float | None = None
    """Wall-clock budget of this call [min]; checked between iterations. None: no limit."""
    seed: int = 0
    """Seeds torch, numpy and python's random before the network is built."""
    save_interval: int = 50
    """Checkpoint every this many iterations (and always at the end)."""
    log_dir: str = "runs/critic"
    """Folder for progress.csv and the checkpoints critic_XXXXXX.pt (+ .json cards)."""
    dataset_hash: str | None = None
    """Hash of the motion dataset of the rollouts, copied into the card."""
    policy_checkpoint: str | None = None
    """The frozen policy that produced the rollouts, copied into the card."""
    progress: bool = True
    """Show a tqdm progress bar."""


@dataclass
class Trajectories:
    """Recorded rollouts of the frozen policy: T steps of N environments."""

    windows: torch.Tensor
    """Motion windows m_t the policy tracked, raw features, shape (T, N, K + 1, 47)."""
    rewards: torch.Tensor
    """Rewards r_t, shape (T, N)."""
    dones: torch.Tensor
    """Episode ended with step t (failure or time-out), shape (T, N)."""
    last_windows: torch.Tensor
    """m_T, the window after the last step (bootstraps the last target), shape (N, K + 1, 47)."""
    time_outs: torch.Tensor | None = None
    """Episode ended by truncation at step t (bootstrapped), shape (T, N); None: no time-outs."""

    def validate(self, window: int) -> None:
        t, n = self.rewards.shape if self.rewards.ndim == 2 else (None, None)
        if t is None:
            raise InputError(f"trajectories: rewards must be (T, N), got {tuple(self.rewards.shape)}")
        want = (t, n, window, FEATURE_DIM)
        if tuple(self.windows.shape) != want:
            raise InputError(f"trajectories: windows must be {want} (T, N, K + 1, 47), got {tuple(self.windows.shape)}")
        if tuple(self.dones.shape) != (t, n):
            raise InputError(f"trajectories: dones must be {(t, n)}, got {tuple(self.dones.shape)}")
        if tuple(self.last_windows.shape) != want[1:]:
            raise InputError(f"trajectories: last_windows must be {want[1:]}, got {tuple(self.last_windows.shape)}")
        if self.time_outs is not None and tuple(self.time_outs.shape) != (t, n):
            raise InputError(f"trajectories: time_outs must be {(t, n)}, got {tuple(self.time_outs.shape)}")
        if not (torch.isfinite(self.windows).all() and torch.isfinite(self.rewards).all()):
            raise InputError("trajectories: windows or rewards contain NaN or Inf")


def full_arch(arch: dict[str, Any]) -> dict[str, Any]:
    """A critic architecture dict with the fields older checkpoints lack (one member, kappa 1)."""
    return {"members": 1, "kappa": 1.0, **arch}


class MotionCritic(nn.Module):
    """v(m): (..., K + 1, 47) raw motion windows -> (...,) predicted discounted return.

    An ensemble of ``members`` MLPs v_1 .. v_E on one shared input normaliser (the rule of
    :mod:`robotmdm.learn.normalization`: constant columns read as 0, inputs clipped to +-5 std).
    ``forward`` is the ensemble mean (Realism); :meth:`pessimistic` is mean - kappa * std over the
    members, the value Eq. 7 maximises (:meth:`objective`): where the members disagree, off the data
    they were fitted on, the pessimistic value drops instead of rising. One member: the paper's
    critic (the state dict of a single critic is the same as before the ensemble existed).
    """

    def __init__(
        self,
        future_frames: int = 5,
        hidden: tuple[int, ...] = (256, 256, 256),
        activation: str = "elu",
        members: int = 1,
        kappa: float = 1.0,
    ):
        super().__init__()
        if future_frames < 0:
            raise InputError(f"future_frames: must be >= 0, got {future_frames}")
        if members < 1:
            raise InputError(f"members: must be >= 1, got {members}")
        if not (math.isfinite(kappa) and kappa >= 0):
            raise InputError(f"kappa: must be finite and >= 0, got {kappa}")
        self.future_frames = int(future_frames)
        self.window = self.future_frames + 1
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        self.num_members = int(members)
        self.kappa = float(kappa)
        self.normalizer = FeatureNormalizer()
        """Per-column feature mean/std (shared by every frame of the window and every member), saved with the model."""
        self.mlp = MLP(self.window * FEATURE_DIM, 1, self.hidden, activation)
        """Member 1 (the only one of a single critic)."""
        self.extra_members = nn.ModuleList(
            MLP(self.window * FEATURE_DIM, 1, self.hidden, activation) for _ in range(self.num_members - 1)
        )
        """Members 2 .. E, each initialised from the seeded stream in turn (so they differ)."""

    def arch(self) -> dict[str, Any]:
        return {
            "future_frames": self.future_frames,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "members": self.num_members,
            "kappa": self.kappa,
        }

    def member_values(self, windows: torch.Tensor) -> torch.Tensor:
        """v_e(m) of every member, shape (..., E)."""
        if windows.shape[-2:] != (self.window, FEATURE_DIM):
            raise InputError(
                f"critic input: expected (..., {self.window}, {FEATURE_DIM}) windows, got {tuple(windows.shape)}"
            )
        x = self.normalizer(windows).flatten(-2)
        return torch.cat([m(x) for m in (self.mlp, *self.extra_members)], dim=-1)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.member_values(windows).mean(-1)

    def pessimistic(self, windows: torch.Tensor, kappa: float | None = None) -> torch.Tensor:
        """mean_e v_e(m) - kappa std_e v_e(m) (population std over the E members; = v for E = 1), (...,)."""
        v = self.member_values(windows)
        k = self.kappa if kappa is None else float(kappa)
        if v.shape[-1] == 1 or k == 0.0:
            return v.mean(-1)
        return v.mean(-1) - k * v.std(-1, unbiased=False)

    def objective(self, features: torch.Tensor, mask: torch.Tensor | None = None):
        """What Eq. 7 maximises: the pessimistic v of every window of a (B, T, 47) batch, differentiable;
        (values (B, T - K), 0 on invalid windows; valid (B, T - K)), see :func:`window_values`."""
        return window_values(self, features, mask, pessimistic=True)


# ---------------------------------------------------------------------------------------------
# Motions -> windows -> values (differentiable), Realism
# ---------------------------------------------------------------------------------------------
def motion_windows(features: torch.Tensor, window: int, mask: torch.Tensor | None = None):
    """Sliding windows of a (B, T, 47) batch: (B, T - window + 1, window, 47) and their validity.

    Window t holds frames t .. t + window - 1; it is valid when all its frames are (``mask``
    (B, T), True on valid frames; None: all valid). A view built with ``unfold``: differentiable.
    """
    if features.ndim != 3 or features.shape[-1] != FEATURE_DIM:
        raise InputError(f"features: expected (batch, T, {FEATURE_DIM}), got {tuple(features.shape)}")
    b, t, _ = features.shape
    if t < window:
        raise InputError(f"features: {t} frames is shorter than the critic's window of {window} frames")
    w = features.unfold(1, window, 1).transpose(-1, -2)  # (B, T - W + 1, W, 47)
    if mask is None:
        valid = torch.ones(b, t - window + 1, dtype=torch.bool, device=features.device)
    else:
        if tuple(mask.shape) != (b, t):
            raise InputError(f"mask: expected {(b, t)}, got {tuple(mask.shape)}")
        valid = mask.bool().unfold(1, window, 1).all(-1)
    return w, valid


def window_values(
    critic: MotionCritic, features: torch.Tensor, mask: torch.Tensor | None = None, pessimistic: bool = False
):
    """v(m_t) for every window of a (B, T, 47) batch: values (B, T - K) (0 on invalid windows), valid.

    ``pessimistic``: the ensemble's mean - kappa std instead of its mean (:meth:`MotionCritic.pessimistic`).
    Differentiable with respect to ``features``: the fine-tuning loss is
    ``L = L_MDM - beta * critic.objective(pred, mask)[0].sum(-1).mean()``.
    """
    w, valid = motion_windows(features, critic.window, mask)
    v = critic.pessimistic(w) if pessimistic else critic(w)
    return v * valid.to(v.dtype), valid


def realism_per_motion(
    critic: MotionCritic, features: torch.Tensor, mask: torch.Tensor | None = None, pessimistic: bool = False
) -> torch.Tensor:
    """Realism of each motion of a (B, T, 47) batch (see :func:`realism`), shape (B,), differentiable.

    A motion without a single valid window (fewer valid frames than K + 1) gets NaN. ``pessimistic``:
    the mean over windows of the ensemble's mean - kappa std (what Eq. 7 and best-of-N ranking use).
    """
    v, valid = window_values(critic, features, mask, pessimistic)
    n = valid.sum(-1)
    out = v.sum(-1) / n.clamp(min=1).to(v.dtype)
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


@torch.no_grad()
def realism_of_motions(
    critic: MotionCritic, motions: list[np.ndarray], batch: int = 256, pessimistic: bool = False
) -> np.ndarray:
    """Realism of each motion of a list ((n_i, 47) features of any lengths), (len,) float: padded
    batches of ``batch`` motions on the critic's device; NaN for a motion shorter than a window (a
    batch made only of such motions is an InputError, as in :func:`motion_windows`)."""
    from robotmdm.robot.motion import pad_motions

    p = next(critic.parameters())
    vals = []
    for s in range(0, len(motions), batch):
        x, mask = pad_motions(motions[s : s + batch])
        x_t, m_t = torch.from_numpy(x).to(p.device, p.dtype), torch.from_numpy(mask).to(p.device)
        vals.append(realism_per_motion(critic, x_t, m_t, pessimistic).cpu().numpy())
    return np.concatenate(vals) if vals else np.zeros(0)


@torch.no_grad()
def realism(critic: MotionCritic, features, mask=None) -> float:
    """Realism of a motion: the mean over its windows of the critic's value, (1 / n_w) sum_t v(m_t).

    ``features``: one motion (n, 47) (numpy or torch), or a batch (B, T, 47) with a (B, T) mask
    (then the mean of the per-motion values, :func:`realism_per_motion` gives them one by one).
    Scale: v is in units of the frozen policy's discounted return with gamma = 0.9, so it lies
    between r_min / (1 - gamma) and r_max / (1 - gamma) (0 .. 10 for rewards in [0, 1]); higher
    means the policy is expected to track the motion better.
    """
    p = next(critic.parameters())
    x = torch.as_tensor(np.asarray(features) if not isinstance(features, torch.Tensor) else features)
    x = x.to(p.device, p.dtype)
    if mask is not None:
        mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).to(p.device)
    if x.ndim == 2:
        x = x.unsqueeze(0)
        mask = None if mask is None else mask.reshape(1, -1)
    r = realism_per_motion(critic, x, mask)
    if torch.isnan(r).any():
        raise InputError(f"realism: a motion has fewer valid frames than the critic's window ({critic.window})")
    return float(r.mean())


# ---------------------------------------------------------------------------------------------
# Validation helpers
# ---------------------------------------------------------------------------------------------
def rankdata(x) -> np.ndarray:
    """Ranks 1..n, ties given their average rank (scipy.stats.rankdata's 'average')."""
    x = np.asarray(x, dtype=np.float64).ravel()
    n = x.size
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    starts = np.r_[True, xs[1:] != xs[:-1]] if n else np.zeros(0, bool)
    first = np.flatnonzero(starts)
    counts = np.diff(np.r_[first, n])
    avg = first + (counts - 1) / 2.0 + 1.0  # ranks first+1 .. first+count, averaged
    ranks = np.empty(n)
    ranks[order] = np.repeat(avg, counts)
    return ranks


def spearman(a, b) -> float:
    """Spearman rank correlation: Pearson correlation of the (tie-averaged) ranks. NaN if one is constant."""
    ra, rb = rankdata(a), rankdata(b)
    if ra.size != rb.size:
        raise InputError(f"spearman: inputs have {ra.size} and {rb.size} values")
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = math.sqrt(float((ra * ra).sum()) * float((rb * rb).sum()))
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def ranking_auc(realism_scores, defective) -> float:
    """AUC of ranking defective clips below clean ones: P(s_clean > s_defective) + P(tie) / 2.

    Mann-Whitney: AUC = (R_clean - n_c (n_c + 1) / 2) / (n_c n_d), R_clean = sum of the clean clips'
    ranks among all. 1: every defective clip scores below every clean one; 0.5: chance.
    """
    s = np.asarray(realism_scores, dtype=np.float64).ravel()
    d = np.asarray(defective, dtype=bool).ravel()
    if s.size != d.size:
        raise InputError(f"ranking_auc: {s.size} scores but {d.size} labels")
    n_d, n_c = int(d.sum()), int((~d).sum())
    if n_d == 0 or n_c == 0:
        raise InputError("ranking_auc: needs at least one defective and one clean clip")
    r = rankdata(s)
    return float((r[~d].sum() - n_c * (n_c + 1) / 2.0) / (n_c * n_d))


def discounted_returns(rewards: torch.Tensor, dones: torch.Tensor, gamma: float) -> torch.Tensor:
    """Realised G_t = r_t + gamma (1 - done_t) G_{t+1}, G_T = 0 (truncated at the end), shape (T, N)."""
    g = torch.zeros_like(rewards[0])
    out = torch.zeros_like(rewards)
    not_done = 1.0 - dones.to(rewards.dtype)
    for t in reversed(range(rewards.shape[0])):
        g = rewards[t] + gamma * not_done[t] * g
        out[t] = g
    return out


@torch.no_grad()
def critic_spearman(critic: MotionCritic, traj: Trajectories, gamma: float = 0.9, tail_tol: float = 1e-2) -> float:
    """Spearman(v(m_t), realised discounted return) on held-out trajectories.

    The last h = ceil(log(tail_tol) / log(gamma)) steps (44 for gamma 0.9) are left out: their
    realised return is cut short by the end of the recording (time-outs count as episode ends).
    """
    traj.validate(critic.window)
    h = math.ceil(math.log(tail_tol) / math.log(gamma))
    t_total = traj.rewards.shape[0]
    if t_total <= h:
        raise InputError(f"critic_spearman: needs more than {h} steps per environment, got {t_total}")
    p = next(critic.parameters())
    g = discounted_returns(traj.rewards.double(), traj.dones, gamma)[: t_total - h]
    v = _values(critic, traj.windows[: t_total - h].to(p.device, p.dtype))
    return spearman(v.cpu().numpy(), g.cpu().numpy())


@torch.no_grad()
def record_trajectories(
    env,
    act: Callable[[torch.Tensor], torch.Tensor],
    windows: Callable[[], torch.Tensor],
    num_steps: int,
    obs: torch.Tensor | None = None,
) -> tuple[Trajectories, torch.Tensor]:
    """Roll out the frozen policy and record (m_t, r_t, done_t) for the critic (Alg. 1, lines 3-5).

    ``env``: a :class:`~robotmdm.learn.rl.ppo.env_api.VecEnv`; ``act(obs) -> actions`` (the frozen
    policy, e.g. ``ActorCritic.policy``); ``windows() -> (N, K + 1, 47)``: the reference window m_t
    the policy tracks right now. ``obs``: the current observation (None: ``env.reset()``).
    Returns the trajectories and the last observation (pass it back in to continue the rollout).
    """
    obs = env.reset() if obs is None else obs
    ws, rs, ds, ts = [], [], [], []
    with small_batch_threads(obs.device, obs.shape[0]):
        for _ in range(num_steps):
            ws.append(windows().clone())
            obs, rewards, dones, infos = env.step(act(obs))
            rs.append(rewards.float())
            ds.append(dones.bool())
            time_outs = (infos or {}).get("time_outs")
            ts.append(torch.zeros_like(ds[-1]) if time_outs is None else time_outs.bool())
    traj = Trajectories(
        windows=torch.stack(ws),
        rewards=torch.stack(rs),
        dones=torch.stack(ds),
        last_windows=windows().clone(),
        time_outs=torch.stack(ts),
    )
    return traj, obs


# ---------------------------------------------------------------------------------------------
# Training (Alg. 1)
# ---------------------------------------------------------------------------------------------
@dataclass
class CriticResult:
    critic: MotionCritic
    checkpoint: Path
    iterations: int
    stopped_by: str
    metrics: dict[str, float] = field(default_factory=dict)


def _to(x: torch.Tensor | None, device: torch.device) -> torch.Tensor | None:
    return None if x is None else x.to(device)


def _values(critic: MotionCritic, windows: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    flat = windows.reshape(-1, *windows.shape[-2:])
    out = torch.cat([critic(flat[i : i + chunk]) for i in range(0, flat.shape[0], chunk)])
    return out.reshape(windows.shape[:-2])


def _member_values(critic: MotionCritic, windows: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    flat = windows.reshape(-1, *windows.shape[-2:])
    out = torch.cat([critic.member_values(flat[i : i + chunk]) for i in range(0, flat.shape[0], chunk)])
    return out.reshape(*windows.shape[:-2], out.shape[-1])


@torch.no_grad()
def member_targets(
    critic: MotionCritic, traj: Trajectories, gamma: float, lam: float, fall_penalty: float = 0.0
) -> torch.Tensor:
    """Each member's own TD(lambda) target (Eq. 3-4 with v = v_e), shape (T, N, E).

    A failure (done, not a time-out) ends the return and costs ``fall_penalty``:
    r_t <- r_t - fall_penalty [done_t and not time_out_t]; a time-out bootstraps, r_t <- r_t + gamma v(m_t).
    """
    v = _member_values(critic, traj.windows)  # (T, N, E)
    v_last = _member_values(critic, traj.last_windows)  # (N, E)
    t, n, e = v.shape
    r = traj.rewards.to(v.dtype)
    time_outs = traj.time_outs.to(v.dtype) if traj.time_outs is not None else torch.zeros_like(r)
    if fall_penalty:
        r = r - fall_penalty * (traj.dones.to(v.dtype) * (1.0 - time_outs))
    r = r[..., None] + gamma * v * time_outs[..., None]  # truncation is not failure (as PPO)
    dones = traj.dones[..., None].expand(t, n, e)
    _, targets = compute_gae(r.reshape(t, n * e), v.reshape(t, n * e), dones.reshape(t, n * e),
                             v_last.reshape(n * e), gamma, lam)  # fmt: skip
    return targets.reshape(t, n, e)


@torch.no_grad()
def critic_targets(
    critic: MotionCritic, traj: Trajectories, gamma: float, lam: float, fall_penalty: float = 0.0
) -> torch.Tensor:
    """target_t = v(m_t) + sum_k (gamma lambda)^k delta_{t+k} with the current critic (Eq. 3-4), (T, N);
    for an ensemble the mean of the members' own targets (:func:`member_targets`)."""
    return member_targets(critic, traj, gamma, lam, fall_penalty).mean(-1)


def _load_weights(critic: MotionCritic, path: Path, device) -> tuple[dict, dict]:
    """Load a critic checkpoint's weights and normaliser into ``critic`` (architecture and shapes
    checked); returns the checkpoint's state and card."""
    state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    if full_arch(state["arch"]) != critic.arch():
        raise InputError(f"{path}: checkpoint architecture {state['arch']} differs from the config {critic.arch()}")
    check_shapes(path, critic, state["model"])
    critic.load_state_dict(state["model"])
    return state, card


def train_critic(
    config: CriticConfig,
    data: Trajectories | Callable[[], Trajectories],
    resume: str | Path | None = None,
    device: str | torch.device = "cpu",
) -> CriticResult:
    """Fit v(m) to the frozen policy's returns (Alg. 1) until ``max_iterations`` or the budget.

    ``data``: recorded trajectories (reused every iteration) or a callable returning a fresh batch
    each iteration (new rollouts). ``resume``: a checkpoint path, or a folder (its latest
    checkpoint); training then continues exactly where it stopped (model, optimiser, normaliser,
    RNG states, counters; a callable ``data`` must itself continue where it was). Writes ``log_dir/progress.csv``
    and atomic checkpoints ``log_dir/critic_XXXXXX.pt`` with JSON cards.
    """
    cfg = config
    device = torch.device(device)
    clock = WallClock(cfg.minutes)
    seed_everything(cfg.seed)
    critic = MotionCritic(cfg.future_frames, tuple(cfg.hidden), cfg.activation, cfg.members, cfg.kappa).to(device)
    if cfg.num_minibatches < 1:
        raise InputError(f"num_minibatches: must be >= 1, got {cfg.num_minibatches}")
    opt = torch.optim.Adam(critic.parameters(), lr=cfg.learning_rate)
    iteration, samples, wall_time_s, metrics = 0, 0, 0.0, {}
    log_dir = Path(cfg.log_dir)
    if resume is not None:
        path = Path(resume)
        if path.is_dir():
            found = latest_checkpoint(path, prefix="critic_")
            if found is None:
                raise InputError(f"{path}: no critic checkpoint to resume from")
            path = found
        state, card = _load_weights(critic, path, device)
        refuse_slim_resume(path, state)
        opt.load_state_dict(state["optimizer"])
        iteration, samples = int(state["iteration"]), int(state["samples"])
        wall_time_s, metrics = float(state["wall_time_s"]), dict(card.get("metrics", {}))
        set_rng_state(state["rng"])
    elif cfg.init is not None:
        _load_weights(critic, Path(cfg.init), device)
    fit_normalizer = cfg.init is None

    updates = int(metrics.get("updates", 0))

    def save(stopped_by: str | None) -> Path:
        state = {
            "model": critic.state_dict(),
            "optimizer": opt.state_dict(),
            "arch": critic.arch(),
            "iteration": iteration,
            "samples": samples,
            "wall_time_s": wall_time_s,
            "rng": rng_state(),
        }
        card = {
            "config": dataclasses.asdict(cfg),
            "dataset_hash": cfg.dataset_hash,
            "policy_checkpoint": cfg.policy_checkpoint,
            "iterations": iteration,
            "steps": samples,
            "wall_time_s": wall_time_s,
            "device": str(device),
            "stopped_by": stopped_by,
            "metrics": {k: v for k, v in metrics.items() if math.isfinite(v)},
        }
        return save_checkpoint(log_dir / f"critic_{iteration:06d}.pt", CHECKPOINT_KIND, state, card)

    csv_log = CsvLog(log_dir / "progress.csv")
    stopped_by = "max_iterations"
    bar = tqdm(total=cfg.max_iterations, initial=iteration, disable=not cfg.progress, desc="critic")
    try:
        while iteration < cfg.max_iterations:
            if clock.out_of_time():
                stopped_by = "budget"
                break
            t0 = time.monotonic()
            traj = data() if callable(data) else data
            traj.validate(critic.window)
            traj = Trajectories(  # (astuple would deep-copy the tensors)
                **{f.name: _to(getattr(traj, f.name), device) for f in dataclasses.fields(Trajectories)}
            )
            if fit_normalizer and iteration < cfg.normalizer_batches:
                critic.normalizer.update(traj.windows.reshape(-1, FEATURE_DIM))
            x = traj.windows.reshape(-1, critic.window, FEATURE_DIM)
            n = x.shape[0]
            bs = min(cfg.batch_size, max(n // cfg.num_minibatches, 1))
            e = critic.num_members
            # Online bootstrap: sample i counts w_ie ~ Poisson(1) times for member e (all ones for E = 1).
            if e > 1 and cfg.bootstrap:
                weights = torch.poisson(torch.ones(n, e, device=device))
            else:
                weights = torch.ones(n, e, device=device)
            noise_std = (cfg.input_noise * critic.normalizer.std).to(x.dtype)
            loss_sum, steps = 0.0, 0
            for _ in range(cfg.num_epochs):
                targets = member_targets(critic, traj, cfg.gamma, cfg.lam, cfg.fall_penalty).reshape(n, e)
                perm = torch.randperm(n, device=device)
                for i in range(0, n - bs + 1, bs):
                    idx = perm[i : i + bs]
                    xb = x[idx]
                    if cfg.input_noise > 0:
                        xb = xb + torch.randn_like(xb) * noise_std
                    w, tb = weights[idx], targets[idx]
                    if cfg.adversarial_eps > 0:
                        xa = adversarial_windows(critic, xb, cfg.adversarial_eps * critic.normalizer.std,
                                                 cfg.adversarial_steps)  # fmt: skip
                        xb, w, tb = torch.cat([xb, xa]), torch.cat([w, w]), torch.cat([tb, tb])
                    err = (critic.member_values(xb) - tb).square()  # Eq. 5, per member
                    loss = ((err * w).sum(0) / w.sum(0).clamp(min=1.0)).mean()
                    opt.zero_grad(set_to_none=True)
                    loss.backward()
                    nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
                    opt.step()
                    loss_sum, steps = loss_sum + float(loss.detach()), steps + 1
            updates += steps
            with torch.no_grad():
                v = _values(critic, traj.windows).reshape(-1)
                targets = critic_targets(critic, traj, cfg.gamma, cfg.lam, cfg.fall_penalty).reshape(-1)
                explained = 1.0 - float((targets - v).var() / targets.var().clamp(min=1e-12))
            iteration += 1
            samples += n
            wall_time_s += time.monotonic() - t0
            metrics = {
                "iteration": iteration,
                "samples": samples,
                "wall_time_s": wall_time_s,
                "updates": updates,
                "loss": loss_sum / max(steps, 1),
                "explained_variance": explained,
                "mean_value": float(v.mean()),
                "mean_target": float(targets.mean()),
            }
            csv_log.write(metrics)
            bar.update(1)
            bar.set_postfix(loss=f"{metrics['loss']:.3g}", ev=f"{explained:.3f}")
            if cfg.save_interval > 0 and iteration % cfg.save_interval == 0:
                save(None)
    finally:
        bar.close()
    path = save(stopped_by)  # always (again) at the end, with the reason it stopped
    return CriticResult(critic.eval(), path, iteration, stopped_by, dict(metrics))


def adversarial_windows(critic: MotionCritic, x: torch.Tensor, bound: torch.Tensor, steps: int = 1) -> torch.Tensor:
    """The windows in the box |x' - x| <= bound (per feature column, (47,)) that raise the critic's pessimistic
    value most, by ``steps`` of signed-gradient ascent (Goodfellow et al.'s FGSM for 1 step, Madry et al.'s
    PGD for more); x: (N, K + 1, 47). The critic's parameters get no gradient; returns a detached tensor."""
    bound = bound.to(x.dtype)
    step = bound if steps == 1 else 2.5 * bound / steps
    xa = x.detach()
    for _ in range(steps):
        xa = xa.requires_grad_(True)
        (g,) = torch.autograd.grad(critic.pessimistic(xa).sum(), xa)
        xa = torch.minimum(torch.maximum(xa.detach() + step * g.sign(), x - bound), x + bound)
    return xa.detach()


def load_critic(
    path: str | Path, device: str | torch.device = "cpu", frozen: bool = True, legacy_normalization: bool = False
) -> MotionCritic:
    """A trained critic from its checkpoint; ``frozen``: eval mode, parameters without gradients
    (gradients still flow to the input motion, for fine-tuning). The saved feature statistics are read
    under the shared normalisation rule (:mod:`robotmdm.learn.normalization`); ``legacy_normalization``:
    the rule the critic was trained with before it (unfloored, unclipped), to measure the difference."""
    state, _ = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    a = full_arch(state["arch"])
    critic = MotionCritic(a["future_frames"], tuple(a["hidden"]), a["activation"], a["members"], a["kappa"])
    check_shapes(path, critic, state["model"])
    critic.load_state_dict(state["model"])
    critic.normalizer.legacy = bool(legacy_normalization)
    critic.to(device)
    if frozen:
        critic.eval().requires_grad_(False)
    return critic
