"""RobotMDM: physical alignment of MDM with the frozen motion critic (Serifi et al. 2024, Sec. 4, Eq. 7).

Per step, exactly as MDM's training step (learn/diffusion/train_mdm.py, Eq. 6) plus the critic term:

    M_d = sqrt(alpha_bar_d) M_0 + sqrt(1 - alpha_bar_d) eps,      d ~ U{0..T-1}
    M^  = p(M_d, d, c)                                             (the single-step x_0 prediction)
    L   = L_MDM - beta * (1 / B) sum_b sum_t v(m_t(M^_b))          (Eq. 7)

where v is the frozen critic of Alg. 1 (learn/rl/critic.py) and m_t the window of frames t .. t + K of
the prediction, in robot features: M^ is de-normalised with the MDM's own :class:`Normalizer`; the
critic applies its own normalisation inside :meth:`MotionCritic.objective`. Windows touching padded frames
are masked out, so only valid frames contribute. The critic's parameters are frozen; gradients flow
through it into the denoiser.

Beyond the paper (issue #16), an optional anchor to a frozen teacher MDM q (by default the starting checkpoint):

    L  += lambda * sum_{valid frames, columns in C} (M^ - q(M_d, d, c))^2 / (valid frames x |C|)

at the same noised M_d, step d and caption drop as the student, in the student's normalised units (the units of
L_MDM). With C the arm and neck columns ('upper'), the fine-tune may change the root and legs, where the critic
and the clean data act, while the arms stay where the teacher puts them (sessions 19-21: the FID every fine-tune
adds sits in the arm-gesture families, which L_MDM on the clean clips alone moves off the data).

Logged per step (CSV beside the checkpoint, ``<out>.csv``, and the card's ``metrics``): L_MDM, the
critic term (1 / B) sum_b sum_t v(m_t), the batch Realism (mean over motions of the mean window
value, :func:`critic.realism_per_motion`) and the total loss.

Checkpoints are of kind 'mdm' with the same state layout as train-mdm's, so :func:`load_mdm` and
``robotmdm generate`` load them unchanged; the card adds ``finetuned_from`` (path, SHA-256 and steps
of the starting checkpoint, and its card's ``lineage`` and ``data_filter`` where it has them) and ``critic`` (path and
SHA-256). Exact resume: model, EMA, optimiser,
step counter and both RNG states.

Several GPUs (``torchrun``): as train-mdm (learn/distributed.py), each rank takes its rows of the same
global batch and its random numbers; the shard's L_MDM and critic term are reweighted to their share of
the global means, DDP averages the gradients, and rank 0 keeps the EMA, the log and the checkpoints.
"""

from __future__ import annotations

import csv
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.learn import distributed as ddp
from robotmdm.learn.checkpoint import check_shapes, load_checkpoint, refuse_slim_resume, save_checkpoint
from robotmdm.learn.diffusion.mdm import MDM, MDMConfig
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, SchedulerConfig
from robotmdm.learn.diffusion.text_encoder import TextEmbedder, checkpoint_text_cache
from robotmdm.learn.diffusion.train_mdm import (
    CHECKPOINT_KIND,
    TrainClip,
    clean_clips,
    clips_from_dataset,
    clips_hash,
    draw_step_noise,
    embed_captions,
    filtered_data_hash,
    loss_counts,
    training_loss,
)
from robotmdm.learn.rl.critic import MotionCritic, load_critic, realism_of_motions, realism_per_motion
from robotmdm.learn.training import EMA, MotionBatcher, TrainerConfig, WallClock
from robotmdm.robot.config_fields import added_later
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import sha256_file
from robotmdm.robot.motion import feature_columns

LOG_FIELDS = ("step", "loss", "l_mdm", "critic_term", "realism", "wall_time_s", "anchor")
DATA_FILTERS = ("all", "clean", "critic", "tracked")
CRITIC_COLUMNS = ("all", "lower")
ANCHOR_COLUMNS = ("upper", "all")


def critic_gradient_columns(columns: str) -> torch.Tensor | None:
    """Bool (47,) mask of the feature columns that ``critic_columns`` lets the critic term's gradient reach (None:
    every column). 'lower': the root block and the leg DoFs' JOINT_POS and JOINT_VEL columns
    (robot/motion.py :func:`feature_columns`)."""
    if columns not in CRITIC_COLUMNS:
        raise InputError(f"critic_columns must be one of {', '.join(CRITIC_COLUMNS)}, got {columns!r}")
    return None if columns == "all" else torch.from_numpy(feature_columns(columns))


def anchor_column_mask(columns: str) -> torch.Tensor:
    """Bool (47,) mask of the feature columns the teacher anchor holds (:attr:`FinetuneConfig.anchor_columns`):
    'upper', the arm and neck DoFs' JOINT_POS and JOINT_VEL columns (every column that
    ``critic_gradient_columns('lower')`` leaves out); 'all', every column."""
    if columns not in ANCHOR_COLUMNS:
        raise InputError(f"anchor_columns must be one of {', '.join(ANCHOR_COLUMNS)}, got {columns!r}")
    return torch.from_numpy(feature_columns(columns))


@dataclass
class FinetuneConfig(TrainerConfig):
    """``robotmdm finetune``: RobotMDM fine-tuning of a trained MDM with the frozen critic (Eq. 7); shared fields:
    TrainerConfig."""

    mdm: str = ""
    """Starting MDM checkpoint (kind 'mdm', from train-mdm); its EMA weights are fine-tuned."""
    critic: str = ""
    """Frozen motion-critic checkpoint (kind 'motion_critic', from the critic stage)."""
    out: str = "checkpoints/robotmdm.pt"
    """Output checkpoint (kind 'mdm', JSON card beside it, log '<out>.csv'); resumed from when it exists."""
    text_cache: str | None = None
    """Caption embedding cache (.npz); default: the per-user cache, seeded from '<mdm>.texts.npz'."""
    lr: float = 1e-5
    """AdamW learning rate. The paper's lr_f 0.003 over 400k steps is for its Adam setup on ~40 h of data;
    on our procedural library (a few hours) and MDM trained at 1e-4, 1e-5 (a tenth of the pre-training
    rate) keeps L_MDM within a few percent while Realism rises; raise it for short runs."""
    beta: float = 0.001
    """Weight of the critic term (paper: 0.001), applied to the per-motion sum over windows."""
    value_cap: float | str | None = 10.0
    """The critic term sums min(v(m_t), value_cap). The tracking reward lies in [0, 1] and gamma is
    0.9, so no motion's true value exceeds 1 / (1 - 0.9) = 10; a larger v is the MLP extrapolating
    off its data, and without the cap Eq. 7 rewards pushing the motion further there (the tiny
    pipeline's Realism ran to ~1e3). The cap removes that gradient and leaves Eq. 7 unchanged below
    it. The logged Realism is uncapped. None: the paper's Eq. 7 as written. 'data': the critic's data
    range, the highest Realism of any training clip under this critic (:func:`data_value_cap`; issue #16:
    'no motion above the best dataset clip'). 'data:Q' (0 < Q <= 1): the Q-quantile of the training clips'
    Realism instead of their maximum, which one outlier clip sets (session 18: the best training clip, 9.865,
    sat above the best test clip, 9.859; the 0.999-quantile is 9.853). The card records the resolved cap."""
    critic_guidance: float | None = None
    """Where the critic term scores (issue #16 scope 4). None: the conditional prediction p(M_d, d, c),
    as the paper. A scale s: the classifier-free-guided prediction x0_u + s (x0_c - x0_u) at the same
    noised M_d and step d (what each step of the sampler actually produces with guidance s; one more
    unconditional forward per step). L_MDM stays on the conditional prediction either way."""
    critic_max_step_fraction: float | None = None
    """Apply the critic term only to motions noised at a step d < fraction * T (the clean end of the chain);
    the others contribute L_MDM alone. What a motion shows (walk or turn, which hand) is settled at high noise
    and its physical detail at low noise (beyond the paper, issue #16: the Eq. 7 fine-tune trades the prompt's
    content for trackability when it scores every step). None: every d, as the paper."""
    critic_columns: str = added_later("all")
    """Which feature columns the critic term's gradient reaches (beyond the paper, issue #16). 'all': every column,
    as Eq. 7. 'lower': the root (height, planar velocity, yaw rate, tilt) and the leg joints' positions and velocities
    only; the arm and neck columns still enter the critic, but detached, so Eq. 7 cannot move them (sessions 19-20:
    the FID that the fine-tune adds sits mostly in the arm-gesture families, where the critic pulls the arms off the
    data). The critic still scores the whole motion; only where its gradient may act changes."""
    data_filter: str = added_later("all")
    """Which training clips L_MDM learns from (beyond the paper, issue #16). 'all': every clip, as the paper. 'clean':
    only clips without a defect label (the procedural library labels the infeasible variants it injects under the
    same captions as the feasible ones: MDM learnt to reproduce them); unlabelled data keeps every clip. 'critic': the
    ``data_keep_fraction`` of clips with the highest Realism under the frozen critic (any data, labels or not). The
    generator then learns the feasible part of the data as data, instead of only through the critic's gradient.
    'tracked': the same fraction ranked by one simulated tracking with ``policy``."""
    data_keep_fraction: float = added_later(0.7)
    """With ``data_filter='critic'`` or ``'tracked'``: the fraction of training clips kept (the best ranked)."""
    policy: str | None = added_later(None)
    """Tracking policy for ``data_filter='tracked'``: every training clip is tracked once in our simulator (nominal
    robot, from its first frame, its first max_frames frames), the clips are ranked (no fall first, then by mean
    tracking reward) and the top ``data_keep_fraction`` kept: the physics itself as the filter, for data without
    defect labels such as imported mocap."""
    anchor_coef: float = added_later(0.0)
    """Weight lambda of the teacher anchor (beyond the paper, issue #16; module docstring): the mean squared
    distance, in MDM's normalised units, between the fine-tune's x_0 prediction and the frozen teacher's at the same
    noised motion, step and caption drop, over ``anchor_columns``. 0: off (the paper)."""
    anchor: str | None = added_later(None)
    """Teacher MDM checkpoint of the anchor (kind 'mdm'; its EMA weights). None: the starting checkpoint ``mdm``
    (e.g. start from a clean-data MDM and anchor its arms to the shipped MDM with ``anchor='checkpoints/mdm.pt'``)."""
    anchor_columns: str = added_later("upper")
    """Columns the anchor holds: 'upper' (the arm and neck DoFs, the columns ``critic_columns='lower'`` keeps the
    critic from moving) or 'all'."""
    batch_size: int = 256
    """Motions per step (paper: 256)."""
    weight_decay: float = 0.0
    """AdamW weight decay."""
    grad_clip: float = 1.0
    """Gradient-norm clip (0: off)."""
    ema_decay: float = 0.9999
    """EMA decay of the weights used for generation (paper: EMA as in MDM); the EMA starts at the
    starting weights and warms up as in train-mdm."""
    conditional_only: bool = False
    """Never drop the caption (False: drop it with the model's cond_drop_prob, which keeps classifier-free
    guidance working after fine-tuning)."""
    progress: bool = True
    """Show a tqdm progress bar."""


def _validate(config: FinetuneConfig) -> None:
    if not config.mdm:
        raise InputError("finetune: no starting MDM checkpoint given (--mdm)")
    if not config.critic:
        raise InputError("finetune: no critic checkpoint given (--critic)")
    config.validate()
    if not np.isfinite(config.beta) or config.beta < 0:
        raise InputError(f"beta must be finite and >= 0, got {config.beta}")
    cap = config.value_cap
    if isinstance(cap, str):
        data_cap_quantile(cap)  # raises on anything but 'data' or 'data:Q'
    elif cap is not None and not np.isfinite(cap):
        raise InputError(f"value_cap must be finite, 'data', 'data:Q' or None, got {cap!r}")
    if config.critic_guidance is not None and not np.isfinite(config.critic_guidance):
        raise InputError(f"critic_guidance must be finite or None, got {config.critic_guidance}")
    f = config.critic_max_step_fraction
    if f is not None and not (np.isfinite(f) and 0 < f <= 1):
        raise InputError(f"critic_max_step_fraction must be in (0, 1], got {f}")
    critic_gradient_columns(config.critic_columns)  # raises on an unknown choice
    anchor_column_mask(config.anchor_columns)
    if not np.isfinite(config.anchor_coef) or config.anchor_coef < 0:
        raise InputError(f"anchor_coef must be finite and >= 0, got {config.anchor_coef}")
    if config.anchor and config.anchor_coef == 0:
        raise InputError(f"anchor {config.anchor!r} given with anchor_coef 0: set --anchor-coef > 0 or drop --anchor")
    if config.data_filter not in DATA_FILTERS:
        raise InputError(f"data_filter must be one of {', '.join(DATA_FILTERS)}, got {config.data_filter!r}")
    k = config.data_keep_fraction
    if not (np.isfinite(k) and 0 < k <= 1):
        raise InputError(f"data_keep_fraction must be in (0, 1], got {k}")
    if config.data_filter == "tracked" and not config.policy:
        raise InputError("data_filter 'tracked' needs a tracking policy (--policy)")
    if Path(config.out).resolve() == Path(config.mdm).resolve():
        raise InputError(f"{config.out}: the output must differ from the starting checkpoint")


@dataclass
class FinetuneLoss:
    """One evaluation of Eq. 7; tensors are part of the autograd graph."""

    loss: torch.Tensor
    """L = L_MDM - beta * critic_term (scalar)."""
    l_mdm: torch.Tensor
    """Eq. 6 over the valid frames (scalar)."""
    critic_term: torch.Tensor
    """(1 / B) sum_b sum_t v(m_t) over each motion's valid windows (scalar)."""
    realism: torch.Tensor
    """Batch Realism: mean over motions of their mean window value (scalar)."""
    features: torch.Tensor
    """The prediction p(M_d, d, c) de-normalised to robot features, (B, n, 47)."""
    anchor: torch.Tensor
    """Teacher anchor: mean squared distance to the teacher's prediction over the valid frames and the anchored
    columns (scalar; 0 without a teacher). ``loss`` holds it times the anchor coefficient."""


def finetune_loss(
    model: MDM,
    scheduler: DiffusionScheduler,
    critic: MotionCritic,
    x0: torch.Tensor,
    text_emb: torch.Tensor,
    mask: torch.Tensor,
    beta: float,
    generator: torch.Generator | None = None,
    t: torch.Tensor | None = None,
    noise: torch.Tensor | None = None,
    keep_cond: torch.Tensor | None = None,
    value_cap: float | None = None,
    critic_guidance: float | None = None,
    critic_max_step: int | None = None,
    critic_column_mask: torch.Tensor | None = None,
    teacher: MDM | None = None,
    anchor_coef: float = 0.0,
    anchor_columns: torch.Tensor | None = None,
) -> FinetuneLoss:
    """Eq. 7 for one batch of normalised motions ``x0`` (B, n, 47) with mask (B, n), see the module docstring;
    ``value_cap``: sum min(v, cap) over the windows (see :attr:`FinetuneConfig.value_cap`);
    ``critic_guidance``: score the guided prediction at that scale (see :attr:`FinetuneConfig.critic_guidance`);
    ``critic_max_step``: only motions noised at d < this score (see :attr:`FinetuneConfig.critic_max_step_fraction`);
    ``critic_column_mask``: (47,) bool, the columns the critic term's gradient reaches
    (:func:`critic_gradient_columns`); ``teacher``, ``anchor_coef``, ``anchor_columns`` ((47,) bool, default every
    column): the teacher anchor (:attr:`FinetuneConfig.anchor_coef`), evaluated without gradient through the teacher.
    """
    out = training_loss(model, scheduler, x0, text_emb, mask, generator, t=t, noise=noise, keep_cond=keep_cond)
    scored = out.x0_pred
    if critic_guidance is not None:  # x0 = x0_u + s (x0_c - x0_u) at the same M_d, d (Ho & Salimans Eq. 6)
        scored = model.guided_x0(out.x_t, out.t, text_emb, mask, float(critic_guidance))
    features = model.normalizer.denormalize(scored)  # robot features; padded frames are masked below
    scored_features = features
    if critic_column_mask is not None:  # the same values; d v / d x is zero in the detached columns
        scored_features = torch.where(critic_column_mask.to(features.device), features, features.detach())
    v, valid = critic.objective(scored_features, mask)  # the (pessimistic, for an ensemble) v of each window
    if value_cap is not None:
        v = v.clamp(max=value_cap) * valid.to(v.dtype)  # zero gradient above the cap; masked windows stay 0
    per_motion = v.sum(-1)
    if critic_max_step is not None:  # (1 / B) sum over the motions noised at d < d_max
        per_motion = per_motion * (out.t < critic_max_step).to(per_motion.dtype)
    critic_term = per_motion.mean()
    r = realism_per_motion(critic, features, mask)
    realism = r[~torch.isnan(r)].mean() if bool((~torch.isnan(r)).any()) else r.new_zeros(())
    anchor = out.l_mdm.new_zeros(())
    if teacher is not None:
        q_args = (out.x0_pred, out.x_t, out.t, text_emb, mask, out.keep_cond)
        anchor = teacher_anchor(teacher, *q_args, anchor_columns)
    loss = out.l_mdm + anchor_coef * anchor - beta * critic_term
    return FinetuneLoss(loss, out.l_mdm, critic_term, realism, features, anchor)


def teacher_anchor(
    teacher: MDM,
    x0_pred: torch.Tensor,
    x_t: torch.Tensor,
    t: torch.Tensor,
    text_emb: torch.Tensor,
    mask: torch.Tensor,
    keep_cond: torch.Tensor,
    columns: torch.Tensor | None = None,
) -> torch.Tensor:
    """sum_{valid frames, columns} (x0_pred - q(x_t, t, c))^2 / (valid frames x columns): the student's prediction
    ``x0_pred`` (B, n, 47, the student's normalised units) against the frozen ``teacher``'s at the same ``x_t``, steps
    ``t`` (B,) and caption drop ``keep_cond`` (B,), over the (47,) bool ``columns`` (None: all). The teacher runs
    without gradient, as given (:func:`finetune` loads it frozen in eval mode). Both models must share one normaliser
    (:func:`check_same_normalizer`): the noised input means the same motion to both only then."""
    with torch.no_grad():
        q = teacher(x_t, t, text_emb, mask, keep_cond)
    m = mask.to(x0_pred.dtype)[..., None]
    sq = (x0_pred - q) ** 2 * m
    width = x0_pred.shape[-1]
    if columns is not None:
        sq = sq[..., columns.to(x0_pred.device)]
        width = int(columns.sum())
    return sq.sum() / (m.sum() * width).clamp(min=1.0)


def check_same_normalizer(path: str | Path, teacher: MDM, model: MDM) -> None:
    """InputError unless the teacher at ``path`` normalises features as the student does (same mean and std per
    column to 1e-6 of the std): a noised motion in one model's z-scores is another motion in the other's."""
    a, b = teacher.normalizer, model.normalizer
    scale = b.std.abs().clamp(min=1e-12)
    off = torch.maximum((a.mean - b.mean).abs() / scale, (a.std - b.std).abs() / scale).max()
    if float(off) > 1e-6:
        raise InputError(
            f"{path}: the anchor's normaliser differs from the starting MDM's (by {float(off):.3g} std); "
            "anchor to an MDM trained or continued from the same data statistics"
        )


def data_cap_quantile(cap: str) -> float:
    """The quantile that a value cap 'data' (1.0: the maximum) or 'data:Q' names; InputError for anything else."""
    name, sep, q_text = cap.partition(":")
    try:
        q = float(q_text) if sep else 1.0
    except ValueError:
        q = float("nan")
    if name != "data" or not (0.0 < q <= 1.0):
        raise InputError(f"value_cap must be finite, 'data', 'data:Q' (0 < Q <= 1) or None, got {cap!r}")
    return q


@torch.no_grad()
def data_value_cap(
    critic: MotionCritic, clips: list[TrainClip], max_frames: int, batch: int = 256, quantile: float = 1.0
) -> float:
    """The highest Realism (mean pessimistic window value, as :meth:`MotionCritic.objective`) of the clips' first
    ``max_frames`` frames under ``critic``, the top of the critic's data range; ``quantile`` < 1: that quantile of
    the clips' Realism (linear interpolation) instead of the maximum."""
    motions = [c.features[:max_frames] for c in clips]
    r = realism_of_motions(critic, motions, batch=batch, pessimistic=True)  # the v that Eq. 7 maximises
    return float(np.nanquantile(r, quantile))  # NaN: a clip shorter than a window (finetune refuses those before)


Tracker = Callable[[list[np.ndarray]], tuple[np.ndarray, np.ndarray]]
"""Motions (n_i, 47) -> (fell (N,) bool, mean tracking reward per policy step before any fall (N,)), one simulated
tracking of each (``data_filter='tracked'``)."""


def policy_tracker(policy: str, device: str | None = None, batch: int = 1024) -> Tracker:
    """A :data:`Tracker` that tracks motions with ``policy`` in our simulator (nominal robot, first frame on),
    ``batch`` worlds at a time."""

    def track(motions: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

        cfg = TrackConfig(device=device)
        results = []
        for start in tqdm(range(0, len(motions), batch), desc="tracking the training clips", disable=None):
            results += simulate_tracking(policy, motions[start : start + batch], config=cfg)
        return np.array([r.fell for r in results], bool), np.array([r.mean_reward for r in results], np.float64)

    return track


def _best_fraction(clips: list[TrainClip], order: np.ndarray, keep_fraction: float) -> tuple[list[TrainClip], int]:
    """The first ``ceil(keep_fraction * N)`` clips of ``order`` (indices, best first), in dataset order, and the index
    of the last one kept."""
    top = order[: max(1, int(np.ceil(keep_fraction * len(clips) - 1e-9)))]
    return [clips[i] for i in sorted(top)], int(top[-1])


def filter_training_clips(
    clips: list[TrainClip],
    mode: str,
    critic: MotionCritic | None = None,
    max_frames: int = 0,
    keep_fraction: float = 1.0,
    tracker: Tracker | None = None,
) -> tuple[list[TrainClip], dict[str, Any]]:
    """The clips ``finetune --data-filter mode`` trains on, and what the filter did ({'mode', 'kept', 'of', and for
    'critic' 'keep_fraction' and 'min_realism': the lowest kept Realism}). 'all' keeps every clip; 'clean' those with
    no defect label; 'critic' the ``ceil(keep_fraction * N)`` clips of highest Realism (mean pessimistic window
    value of the first ``max_frames`` frames, as Eq. 7 scores it; ties keep the dataset order); 'tracked' the same
    fraction ranked by what the ``tracker`` measured on those frames: clips performed without a fall first, then by
    mean tracking reward (the physics that the critic learns to predict; info adds 'fell' and 'min_reward')."""
    info: dict[str, Any] = {"mode": mode, "of": len(clips)}
    if mode == "all":
        kept = list(clips)
    elif mode == "clean":
        kept = clean_clips(clips)
    elif mode == "critic":
        if critic is None:
            raise InputError("data_filter 'critic' needs the critic")
        r = realism_of_motions(critic, [c.features[:max_frames] for c in clips], pessimistic=True)
        r = np.where(np.isfinite(r), r, -np.inf)  # a clip shorter than the window never ranks first
        kept, last = _best_fraction(clips, np.argsort(-r, kind="stable"), keep_fraction)
        info |= {"keep_fraction": keep_fraction, "min_realism": float(r[last])}
    elif mode == "tracked":
        if tracker is None:
            raise InputError("data_filter 'tracked' needs a tracking policy (--policy)")
        fell, reward = tracker([c.features[:max_frames] for c in clips])
        order = np.lexsort((-reward, fell))  # not fallen first, then the highest reward; stable
        kept, last = _best_fraction(clips, order, keep_fraction)
        info |= {"keep_fraction": keep_fraction, "fell": int(fell.sum()), "min_reward": float(reward[last])}
    else:
        raise InputError(f"data_filter must be one of {', '.join(DATA_FILTERS)}, got {mode!r}")
    info["kept"] = len(kept)
    return kept, info


def _load_start(path: Path, device: torch.device) -> tuple[MDM, DiffusionScheduler, dict, dict]:
    state, card = load_checkpoint(path, CHECKPOINT_KIND, map_location=device)
    if "refiner" in state:
        raise InputError(f"{path}: a composed checkpoint (compose-models) is not fine-tuned; fine-tune its base MDM")
    model = MDM(MDMConfig.from_dict(state["model_config"]))
    weights = state["ema"]["model"]
    check_shapes(path, model, weights)
    model.load_state_dict(weights)
    return model.to(device), DiffusionScheduler(SchedulerConfig(**state["diffusion_config"])), state, card


def _append_log(path: Path, rows: list[dict[str, float]]) -> None:
    if not rows:
        return
    new = not path.is_file() or path.stat().st_size == 0
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(LOG_FIELDS), extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerows(rows)


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows past ``step`` (written after the checkpoint a resume starts from)."""
    if not path.is_file():
        return
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
    path.unlink()
    _append_log(path, rows)


def finetune(
    config: FinetuneConfig,
    clips: list[TrainClip] | None = None,
    embedder: TextEmbedder | None = None,
    data_hash: str | None = None,
    critic: MotionCritic | None = None,
) -> dict[str, Any]:
    """Fine-tune (or resume) MDM with Eq. 7. Returns {'path', 'steps', 'wall_time_s', 'log' (rows of this
    run: step, loss, l_mdm, critic_term, realism), 'metrics' (means of the last 100 steps)}.

    ``clips`` overrides ``config.dataset``; ``embedder`` the text cache; ``critic`` the critic file
    (tests; the card then records the file only if given).
    """
    _validate(config)
    if clips is None:
        if not config.dataset:
            raise InputError("finetune: no dataset given (--dataset)")
        clips, data_hash = clips_from_dataset(config.dataset)
    clips = [c for c in clips if c.captions]
    if not clips:
        raise InputError(f"{config.dataset or 'clips'}: no training clips with captions")
    data_hash = data_hash or clips_hash(clips)
    out, start_path = Path(config.out), Path(config.mdm)
    ctx, device = ddp.init_distributed(config.device)
    if ctx.enabled and config.critic_guidance is not None:
        raise InputError("critic_guidance: not supported with several processes yet (run finetune on one)")
    if ctx.enabled and config.data_filter == "tracked":  # every rank would simulate every clip
        raise InputError("data_filter 'tracked': not supported with several processes yet (run finetune on one)")
    ddp.check_batch(config.batch_size, ctx)

    model, scheduler, start_state, start_card = _load_start(start_path, device)
    if critic is None:
        critic = load_critic(config.critic, device, frozen=True)
    critic = critic.to(device).eval().requires_grad_(False)
    critic_hash = sha256_file(config.critic) if Path(config.critic).is_file() else None
    tracker = None
    if config.data_filter == "tracked":
        assert config.policy is not None  # _validate
        tracker = policy_tracker(config.policy, "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}")
    clips, data_filter = filter_training_clips(
        clips, config.data_filter, critic, model.config.max_frames, config.data_keep_fraction, tracker
    )
    if config.data_filter == "tracked":
        data_filter["policy"] = {"path": str(config.policy), "sha256": sha256_file(config.policy)}
    if not clips:
        raise InputError(f"{config.dataset or 'clips'}: --data-filter {config.data_filter} keeps no clip")
    if config.data_filter == "clean" and data_filter["kept"] == data_filter["of"] and ctx.is_main:
        print(f"finetune: --data-filter clean: no clip carries a defect label; all {data_filter['of']} kept",
              file=sys.stderr)  # fmt: skip
    data_hash = filtered_data_hash(data_hash, data_filter)  # resume only on the same filtered set
    if embedder is None:
        embedder = TextEmbedder(
            checkpoint_text_cache(start_path, config.text_cache), allow_encoder=config.allow_encoder
        )
    unique = list(dict.fromkeys(c for clip in clips for c in clip.captions))
    row = {c: i for i, c in enumerate(unique)}
    text_table = torch.from_numpy(embed_captions(embedder, unique, ctx)).to(device)
    batcher = MotionBatcher(clips, [[row[c] for c in clip.captions] for clip in clips], model.config.max_frames)
    too_short = [i for i, c in enumerate(clips) if min(c.features.shape[0], model.config.max_frames) < critic.window]
    if too_short:
        raise InputError(f"finetune: clip {too_short[0]} is shorter than the critic's window of {critic.window} frames")
    critic_max_step = None
    if config.critic_max_step_fraction is not None:
        critic_max_step = max(1, round(config.critic_max_step_fraction * scheduler.num_train_timesteps))
    column_mask = critic_gradient_columns(config.critic_columns)
    teacher, anchor_info, anchor_mask = None, None, None
    if config.anchor_coef > 0:
        teacher_path = Path(config.anchor or config.mdm)
        teacher = _load_start(teacher_path, device)[0].eval().requires_grad_(False)
        check_same_normalizer(teacher_path, teacher, model)
        anchor_mask = anchor_column_mask(config.anchor_columns).to(device)
        anchor_info = {
            "path": str(teacher_path), "sha256": sha256_file(teacher_path), "coef": float(config.anchor_coef),
            "columns": config.anchor_columns,
        }  # fmt: skip
    value_cap = config.value_cap
    if isinstance(value_cap, str):
        value_cap = data_value_cap(critic, clips, model.config.max_frames, quantile=data_cap_quantile(value_cap))

    torch.manual_seed(config.seed)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    ema = EMA(model, config.ema_decay)
    g = torch.Generator().manual_seed(config.seed)
    step, wall_prev = 0, 0.0
    log_path = out.with_name(out.name + ".csv")
    finetuned_from = {"path": str(start_path), "sha256": sha256_file(start_path), "steps": start_card.get("steps")}
    # The start's own history travels with the fine-tune (e.g. an MDM continued by `train-mdm --data-filter clean`).
    finetuned_from |= {k: start_card[k] for k in ("lineage", "data_filter") if start_card.get(k)}

    if config.resume and out.is_file():
        state, card = load_checkpoint(out, CHECKPOINT_KIND, map_location=device)
        refuse_slim_resume(out, state)
        ft = state.get("finetune")
        if ft is None:
            raise InputError(f"{out}: is not a fine-tuning checkpoint (use --no-resume to overwrite it)")
        if ft["start_sha256"] != finetuned_from["sha256"]:
            raise InputError(f"{out}: was fine-tuned from another MDM checkpoint; use --no-resume")
        if ft["critic_sha256"] != critic_hash:
            raise InputError(f"{out}: was fine-tuned with another critic; use --no-resume")
        if state["data_hash"] != data_hash:
            raise InputError(f"{out}: was fine-tuned on other data (hash {state['data_hash'][:12]}); use --no-resume")
        if ft.get("anchor_sha256") != (anchor_info or {}).get("sha256"):
            raise InputError(f"{out}: was fine-tuned with another teacher anchor (or none); use --no-resume")
        check_shapes(out, model, state["model"])
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        opt.load_state_dict(state["optimizer"])
        step, wall_prev = int(state["step"]), float(state["wall_time_s"])
        g.set_state(state["rng"]["generator"])
        torch.set_rng_state(state["rng"]["torch"])
        if ctx.is_main:
            _truncate_log(log_path, step)
    elif log_path.is_file() and ctx.is_main:
        log_path.unlink()
    net = ddp.wrap_ddp(model, ctx, device)  # the model itself for one process
    if ctx.enabled and not ctx.is_main:  # own dropout stream per rank
        torch.manual_seed(config.seed + 7919 * ctx.rank + step)
    shard = torch.from_numpy(ddp.shard_indices(config.batch_size, ctx.rank, ctx.world_size)).to(device)

    clock = WallClock(config.minutes, config.checkpoint_minutes, ctx, wall_prev)
    rows: list[dict[str, float]] = []
    unlogged: list[dict[str, float]] = []

    def summary() -> dict[str, float | None]:
        tail = rows[-100:]
        keys = ("loss", "l_mdm", "critic_term", "realism", "anchor")
        return {k: (float(np.mean([r[k] for r in tail])) if tail else None) for k in keys}

    def checkpoint() -> None:
        nonlocal unlogged
        if not ctx.is_main:
            return
        _append_log(log_path, unlogged)
        unlogged = []
        wall = clock.wall_time_s()
        st = {
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "wall_time_s": wall,
            "rng": {"generator": g.get_state(), "torch": torch.get_rng_state()},
            "model_config": model.config.to_dict(),
            "diffusion_config": asdict(scheduler.config),
            "data_hash": data_hash,
            "finetune": {
                "start_sha256": finetuned_from["sha256"],
                "critic_sha256": critic_hash,
                "anchor_sha256": (anchor_info or {}).get("sha256"),
            },  # fmt: skip
        }
        card = {
            "config": asdict(config),
            "data_hash": data_hash,
            "steps": step,
            "wall_time_s": wall,
            "device": str(device),
            "train_clips": len(clips),
            "data_filter": data_filter,
            "finetuned_from": finetuned_from,
            "critic": {"path": str(config.critic), "sha256": critic_hash, "window": critic.window},
            "value_cap": value_cap,
            "anchor": anchor_info,
            "metrics": summary(),
        }
        save_checkpoint(out, CHECKPOINT_KIND, st, card)

    model.train()
    bar = tqdm(
        total=config.max_steps,
        initial=step,
        desc="finetune",
        unit="step",
        disable=None if config.progress and ctx.is_main else True,
    )
    keep_all = torch.ones(config.batch_size, dtype=torch.bool, device=device) if config.conditional_only else None
    while (config.max_steps is None or step < config.max_steps) and not clock.out_of_time():
        x, mask, caps = batcher.sample(config.batch_size, g)
        mask_t = torch.from_numpy(mask).to(device)
        x = model.normalizer.normalize(torch.from_numpy(x).to(device)) * mask_t[..., None]
        text = text_table[torch.from_numpy(caps).to(device)]
        if ctx.enabled:  # the global batch's random numbers, then this rank's rows
            p_drop = None if config.conditional_only else model.config.cond_drop_prob
            rn = draw_step_noise(g, x, scheduler.num_train_timesteps, p_drop)
            keep = keep_all if rn.keep_cond is None else rn.keep_cond
            assert keep is not None
            res = finetune_loss(
                net, scheduler, critic, x[shard], text[shard], mask_t[shard], config.beta, t=rn.t[shard],
                noise=rn.noise[shard], keep_cond=keep[shard], value_cap=value_cap, critic_max_step=critic_max_step,
                critic_column_mask=column_mask, teacher=teacher, anchor_coef=config.anchor_coef,
                anchor_columns=anchor_mask,
            )  # fmt: skip
            # Shares of the global means: L_MDM and the anchor over valid frames (x columns), the critic term
            # and the Realism over motions (every clip is longer than the critic's window, so no motion is NaN).
            w_mdm = ddp.shard_weight(loss_counts(mask_t[shard], x.shape[-1])[0], loss_counts(mask_t, x.shape[-1])[0], 1)
            w_b = ddp.shard_weight(float(shard.numel()), float(config.batch_size), 1)
            parts = torch.stack([res.l_mdm * w_mdm, res.critic_term * w_b, res.realism * w_b, res.anchor * w_mdm])
            loss = ctx.world_size * (parts[0] + config.anchor_coef * parts[3] - config.beta * parts[1])
            l_mdm, critic_term, realism, anchor = ddp.all_reduce_sum(parts.detach().clone()).tolist()
            total = l_mdm + config.anchor_coef * anchor - config.beta * critic_term
        else:
            res = finetune_loss(
                model, scheduler, critic, x, text, mask_t, config.beta, g, keep_cond=keep_all,
                value_cap=value_cap, critic_guidance=config.critic_guidance, critic_max_step=critic_max_step,
                critic_column_mask=column_mask, teacher=teacher, anchor_coef=config.anchor_coef,
                anchor_columns=anchor_mask,
            )  # fmt: skip
            loss = res.loss
            total, l_mdm, anchor = float(res.loss.detach()), float(res.l_mdm.detach()), float(res.anchor.detach())
            critic_term, realism = float(res.critic_term.detach()), float(res.realism.detach())
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if config.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        opt.step()
        if ctx.is_main:
            ema.update(model)
        step += 1
        r = {
            "step": step,
            "loss": total,
            "l_mdm": l_mdm,
            "critic_term": critic_term,
            "realism": realism,
            "wall_time_s": clock.wall_time_s(),
            "anchor": anchor,
        }
        rows.append(r)
        unlogged.append(r)
        bar.update(1)
        bar.set_postfix(l_mdm=f"{r['l_mdm']:.4f}", realism=f"{r['realism']:.3f}", refresh=False)
        if clock.checkpoint_due():
            checkpoint()
    bar.close()
    checkpoint()
    ddp.barrier()  # the checkpoint exists for every rank once this returns
    return {
        "path": out,
        "steps": step,
        "wall_time_s": clock.wall_time_s(),
        "log": rows,
        "metrics": summary(),
    }
