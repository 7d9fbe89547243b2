"""Text -> motion: sample the trained MDM with classifier-free guidance and write motion files.

Sampling (DDPM ancestral by default, DDIM on request) starts from x_T ~ N(0, I) in the normalised
feature space, calls the guided x_0 prediction x0 = x0_u + s (x0_c - x0_u) at every step
(:meth:`MDM.guided_x0`) and the scheduler's posterior step, and de-normalises the result.
Motions of different lengths share one padded batch: the denoiser's key-padding mask keeps padded
frames out of every attention, so the padding never influences a motion's valid frames.
Each motion's meta holds the prompt, seed, guidance, steps, checkpoint and the fraction of frames
with a joint position outside the robot's joint range (``joint_limit_violation``).

Guidance in a limited interval (Kynkaanniemi et al. 2024, "Applying Guidance in a Limited Interval Improves Sample
and Distribution Quality in Diffusion Models"): with ``guidance_interval=(lo, hi)`` the scale s applies only at the
steps t whose noise fraction u = (t + 1) / T lies in (lo, hi]; elsewhere x0 is the conditional prediction alone
(s = 1: one forward pass instead of two). On the paper's image models guidance at high noise costs variety; on
our MDM the prompt is settled at high noise, and the clean half of the chain can go unguided (docs/RESULTS.md,
"Session 23 (CPU)").

Prompts the model does not know: a checkpoint's caption index (:class:`CaptionIndex`, the training
captions and their sentence embeddings, ``<checkpoint>.captions.npz`` or ``captions.npz`` beside it)
gives every prompt its nearest training captions and their cosine similarity; a prompt whose best
cosine is below ``caption_index.KNOWN_PROMPT_COSINE`` is reported with one line on stderr, and each motion's meta
records the neighbours, the similarity and the verdict.

Progress: :func:`generate` shows a tqdm bar on stderr over all reverse steps of all its batches; it
appears only once sampling has run for a second (``tqdm(delay=1)``), so short generations print nothing.
"""

from __future__ import annotations

import contextlib
import re
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.learn.diffusion.caption_index import CaptionIndex, caption_index_path, prompt_familiarity
from robotmdm.learn.diffusion.mdm import MDM
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, check_guidance_interval, guidance_at, reverse_loop
from robotmdm.learn.diffusion.text_encoder import TextEmbedder, check_texts, checkpoint_text_cache
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.robot.devices import check_device
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_json
from robotmdm.robot.motion import JOINT_POS, Motion


def joint_limit_violation(features: np.ndarray, joint_range: np.ndarray) -> float:
    """Fraction of frames in which any joint position lies outside joint_range (j, 2) [rad]."""
    q = np.asarray(features)[:, JOINT_POS]
    outside = (q < joint_range[:, 0]) | (q > joint_range[:, 1])
    return float(outside.any(axis=1).mean()) if q.shape[0] else 0.0


def check_lengths(lengths: Sequence[int] | np.ndarray | None, batch: int, n_frames: int) -> np.ndarray:
    """Motion lengths as an int64 array (B,), each in [1, n_frames]; None: every motion has n_frames."""
    if lengths is None:
        return np.full(batch, n_frames, dtype=np.int64)
    arr = np.asarray(lengths)
    if arr.shape != (batch,):
        raise InputError(f"lengths: expected {batch} motion lengths (one per text embedding), got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        raise InputError(f"lengths: expected integer frame counts, got dtype {arr.dtype}")
    if arr.size and (arr.min() < 1 or arr.max() > n_frames):
        raise InputError(f"lengths must be in [1, {n_frames}] frames, got {arr.min()}..{arr.max()}")
    return arr.astype(np.int64)


def sampling_generator(seed: int, device: torch.device | str) -> torch.Generator:
    """The generator of a sampling run's noise, on the device that samples.

    On CUDA the noise is drawn on the card: a CPU generator there makes every reverse step copy the
    whole batch (B, frames, 47) to the host and back. Runs are reproducible per device type; CUDA
    and CPU draw different noise for the same seed.
    """
    dev = torch.device(device)
    return torch.Generator(device=dev if dev.type == "cuda" else "cpu").manual_seed(int(seed))


SAMPLING_CARD_KEY = "sampling"
"""The model card's recommended sampling settings: ``{"guidance_interval": [lo, hi], "project_limits": true,
"measured": "..."}`` (each setting optional), written by ``robotmdm recommend-sampling``; each is read when a caller
does not give that setting."""


def card_guidance_interval(card: dict[str, Any], path: str | Path = "checkpoint") -> tuple[float, float] | None:
    """The guidance interval that the model card of ``path`` recommends (``sampling.guidance_interval``), or None."""
    rec = card.get(SAMPLING_CARD_KEY)
    if rec is None:
        return None
    if not isinstance(rec, dict):
        raise InputError(f"{path}: model card '{SAMPLING_CARD_KEY}' must be a JSON object, got {type(rec).__name__}")
    return check_guidance_interval(rec.get("guidance_interval"), f"{path}: model card '{SAMPLING_CARD_KEY}'")


def card_project_limits(card: dict[str, Any], path: str | Path = "checkpoint") -> bool | None:
    """Whether the model card of ``path`` recommends projecting samples onto the joint limits
    (``sampling.project_limits``), or None where it says nothing."""
    rec = card.get(SAMPLING_CARD_KEY)
    if rec is None:
        return None
    if not isinstance(rec, dict):
        raise InputError(f"{path}: model card '{SAMPLING_CARD_KEY}' must be a JSON object, got {type(rec).__name__}")
    value = rec.get("project_limits")
    if value is not None and not isinstance(value, bool):
        raise InputError(
            f"{path}: model card '{SAMPLING_CARD_KEY}.project_limits' must be true or false, got {value!r}"
        )
    return value


def resolve_project_limits(
    requested: bool | None, card: dict[str, Any], path: str | Path = "checkpoint"
) -> tuple[bool, str]:
    """Whether a sampling run projects onto the joint limits and where that came from: ``requested`` when given
    ("argument"), else the model card's recommendation ("model card"), else off ("default")."""
    if requested is not None:
        return bool(requested), "argument"
    rec = card_project_limits(card, path)
    return (rec, "model card") if rec is not None else (False, "default")


def resolve_guidance_interval(
    requested: Sequence[float] | None,
    card: dict[str, Any],
    path: str | Path = "checkpoint",
    name: str = "guidance_interval",
) -> tuple[tuple[float, float] | None, str]:
    """The interval a sampling run uses and where it came from: ``requested`` when given ("argument"; (0, 1) is
    every step), else the model card's recommendation ("model card"), else None, every step ("default")."""
    interval = check_guidance_interval(requested, name)
    if interval is not None:
        return interval, "argument"
    rec = card_guidance_interval(card, path)
    return (rec, "model card") if rec is not None else (None, "default")


def recommend_sampling(
    path: str | Path,
    guidance_interval: Sequence[float] | None = None,
    measured: str | None = None,
    project_limits: bool | None = None,
    clear: bool = False,
) -> dict[str, Any]:
    """Record sampling recommendations in the model card of the MDM / RobotMDM checkpoint ``path``: the guidance
    interval (lo, hi) and whether to project onto the joint limits, each kept as it was when None; ``clear`` removes
    the whole recommendation. ``measured``: where the settings were measured (a docs reference). The checkpoint file
    and its hash are untouched. Returns the card."""
    from robotmdm.learn.checkpoint import read_card, update_card

    if not Path(path).is_file():
        raise InputError(f"{path}: checkpoint not found")
    card = read_card(path)
    if card.get("kind") != "mdm":
        raise InputError(f"{path}: is a {card.get('kind')!r} checkpoint, expected an MDM or RobotMDM ('mdm')")
    if clear:
        if guidance_interval is not None or project_limits is not None:
            raise InputError("recommend-sampling: --clear removes every setting; give it alone")
        return update_card(path, **{SAMPLING_CARD_KEY: None})
    if guidance_interval is None and project_limits is None:
        raise InputError("recommend-sampling: give --guidance-interval LO HI, --project-limits / --no-project-limits, "
                         "or --clear")  # fmt: skip
    card_project_limits(card, path)  # an existing recommendation must be well-formed before it is extended
    rec = dict(card.get(SAMPLING_CARD_KEY) or {})
    if guidance_interval is not None:
        rec["guidance_interval"] = list(check_guidance_interval(guidance_interval, "--guidance-interval"))
    if project_limits is not None:
        rec["project_limits"] = bool(project_limits)
    if measured is not None or "measured" not in rec:
        rec["measured"] = measured
    return update_card(path, **{SAMPLING_CARD_KEY: rec})


@contextlib.contextmanager
def fast_matmul(device: torch.device | str) -> Iterator[None]:
    """TF32 matrix products on CUDA inside the block (about 3x the float32 rate on H100), restored after.

    Sampling only: a denoiser's x0 prediction changes by ~1e-3 relative, far below the sampling noise.
    """
    if torch.device(device).type != "cuda":
        yield
        return
    old = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("high")
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(old)


def bf16_autocast(device: torch.device | str, enabled: bool = True) -> contextlib.AbstractContextManager:
    """bfloat16 autocast of the denoiser's matrix products on ``device`` (CPU or CUDA) when ``enabled``.

    Sampling only, and opt-in (``generate --bf16``): bfloat16 keeps 8 bits of mantissa. On the 2-core development CPU
    (AVX-512 BF16) the shipped models' motions came out within 1.2 % RMS of float32's from the same draws, sampled
    1.3-1.9x faster (docs/RESULTS.md, "bf16 sampling on the CPU"); CPUs without native bf16 may be slower.
    """
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)


def frame_mask(lengths: np.ndarray, n_frames: int, device: torch.device | str) -> torch.Tensor:
    """Key-padding mask (B, n_frames) bool: mask[b, f] = f < lengths[b] (True on valid frames)."""
    frames = torch.arange(n_frames, device=device)
    return frames[None, :] < torch.from_numpy(lengths).to(device)[:, None]


@torch.no_grad()
def sample_motions(
    model: MDM,
    scheduler: DiffusionScheduler,
    text_emb: torch.Tensor,
    n_frames: int,
    guidance: float = 2.5,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    lengths: Sequence[int] | np.ndarray | None = None,
    x_T: torch.Tensor | None = None,
    progress: tqdm | None = None,
    guidance_interval: tuple[float, float] | None = None,
    bf16: bool = False,
) -> torch.Tensor:
    """Sample B motions for text embeddings ``text_emb`` (B, 384) in one padded batch of ``n_frames``.

    ``lengths``: (B,) ints in [1, n_frames], motion b has ``lengths[b]`` valid frames (None: all
    ``n_frames``); the denoiser's key-padding mask hides the rest. ``x_T``: (B, n_frames, 47) initial
    noise in the normalised space (None: drawn from ``generator``). Returns de-normalised (B, n_frames, 47)
    features, zero on padded frames f >= lengths[b]. ``progress``: a tqdm bar advanced once per reverse step.
    ``guidance_interval``: (lo, hi) noise fractions where ``guidance`` applies (scheduler.guidance_at; None:
    every step). ``bf16``: the denoiser's passes under bfloat16 autocast (:func:`bf16_autocast`); the guidance
    combination and the reverse chain stay float32.
    """
    dev = text_emb.device
    B = text_emb.shape[0]
    mask = frame_mask(check_lengths(lengths, B, n_frames), n_frames, dev)
    interval = check_guidance_interval(guidance_interval)
    n_train = scheduler.config.num_train_timesteps

    def x0_fn(x: torch.Tensor, t: int) -> torch.Tensor:
        tt = torch.full((B,), t, dtype=torch.long, device=dev)
        with bf16_autocast(dev, bf16):
            return model.guided_x0(x, tt, text_emb, mask, guidance_at(t, n_train, guidance, interval))

    shape = (B, n_frames, model.config.feature_dim)
    x = reverse_loop(scheduler, x0_fn, shape, dev, generator, steps, sampler, x_T=x_T, progress=progress)
    return torch.where(mask[..., None], model.normalizer.denormalize(x), 0.0)


MAX_MOTIONS_PER_CALL = 10_000
"""Most motions one :func:`generate` call makes (the paper's Table 3 uses 10,000 per model)."""


def generate(
    model_ckpt: str | Path,
    prompts: Sequence[str],
    seconds: float = 10.0,
    samples: int = 1,
    seed: int = 0,
    guidance: float = 2.5,
    device: str = "cpu",
    text_cache: str | Path | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    use_ema: bool = True,
    batch_size: int = 64,
    allow_encoder: bool = True,
    progress: bool = True,
    warn_unknown: bool = True,
    plant_feet: bool = False,
    guidance_interval: Sequence[float] | None = None,
    project_limits: bool | None = None,
    workers: int | None = 1,
    bf16: bool = False,
) -> list[Motion]:
    """``samples`` motions of ``seconds`` for every prompt (prompt-major order), as Motion objects.

    ``text_cache``: embedding cache file (default: the one written by training beside the checkpoint).
    ``progress``: a tqdm bar on stderr over the reverse steps, shown once sampling has taken 1 s.
    ``warn_unknown``: one stderr line per prompt far from every training caption (see the module docstring).
    ``plant_feet``: re-derive each motion's root path from its planted feet (robot/plant_feet.py); the
    report goes into the meta (``plant_feet``).
    ``guidance_interval``: (lo, hi) noise fractions where ``guidance`` applies (scheduler.guidance_at; None: the
    model card's recommendation, else every step; (0, 1): every step). The meta records the interval used and
    where it came from (``guidance_interval_from``: argument, model card or default).
    ``project_limits``: project each motion onto the robot's joint ranges, speeds and accelerations
    (:func:`project_onto_limits`) before planting its feet; the meta's ``limits_projection`` says what changed.
    None: the model card's recommendation, else off; the meta records where it came from (``project_limits_from``).
    ``workers``: host processes for the projection and the planting (:func:`finish_motions`; 1: this process; None:
    the usable cores, for many motions: the calling script then needs the ``if __name__ == "__main__":`` guard of
    spawned processes).
    ``bf16``: the denoiser under bfloat16 autocast (:func:`bf16_autocast`; the meta records it as ``bf16``).
    """
    prompts = check_texts(prompts, "prompt")
    if not prompts:
        raise InputError("generate: give at least one prompt")
    if samples < 1:
        raise InputError(f"samples must be >= 1, got {samples}")
    if len(prompts) * samples > MAX_MOTIONS_PER_CALL:
        raise InputError(
            f"--samples: {len(prompts)} prompt(s) x {samples} samples is more than {MAX_MOTIONS_PER_CALL} motions in "
            f"one call (each is held in memory and written as a file); split the job"
        )
    if not np.isfinite(seconds) or not seconds > 0:
        raise InputError(f"--seconds: must be a positive number, got {seconds}")
    if not np.isfinite(guidance):
        raise InputError(f"guidance must be finite, got {guidance}")
    check_guidance_interval(guidance_interval, "--guidance-interval")  # refused before the model loads
    check_device(device, "--device")
    model, scheduler, card = load_mdm(model_ckpt, device, use_ema=use_ema)
    interval, interval_from = resolve_guidance_interval(guidance_interval, card, model_ckpt, "--guidance-interval")
    project, project_from = resolve_project_limits(project_limits, card, model_ckpt)
    fps = model.config.fps
    n_frames = int(round(seconds * fps))
    if not 1 <= n_frames <= model.config.max_frames:
        raise InputError(f"seconds must be in (0, {model.config.max_frames / fps:g}] for this model, got {seconds}")
    cache = checkpoint_text_cache(model_ckpt, text_cache)
    emb = TextEmbedder(cache, allow_encoder=allow_encoder).embed(prompts, "prompt")
    index_path = caption_index_path(model_ckpt)
    index = CaptionIndex.load(index_path) if index_path is not None else None
    familiarity = prompt_familiarity(prompts, emb, index, warn=warn_unknown)
    text = torch.from_numpy(np.repeat(emb, samples, axis=0)).to(device)
    g = sampling_generator(seed, device)
    starts = range(0, text.shape[0], batch_size)
    scheduler.set_timesteps(steps)
    bar = tqdm(
        total=len(starts) * len(scheduler.timesteps), desc="sampling", unit="step", delay=1.0, file=sys.stderr,
        disable=not progress, leave=False,
    )  # fmt: skip
    with fast_matmul(device), bar:
        chunks = [
            sample_motions(
                model,
                scheduler,
                text[i : i + batch_size],
                n_frames,
                guidance,
                g,
                steps,
                sampler,
                progress=bar,
                guidance_interval=interval,
                bf16=bf16,
            )
            for i in starts
        ]
    feats = torch.cat(chunks).cpu().numpy().astype(np.float32)
    motions = []
    for k, (f, finished) in enumerate(finish_motions(list(feats), fps, project, plant_feet, workers)):
        prompt = prompts[k // samples]
        meta = {
            "prompt": prompt,
            "sample": k % samples,
            "seed": seed,
            "guidance": guidance,
            "guidance_interval": list(interval) if interval is not None else None,
            "guidance_interval_from": interval_from,
            "project_limits": project,
            "project_limits_from": project_from,
            "steps": int(len(scheduler.timesteps)),
            "sampler": sampler or scheduler.config.sampler,
            "bf16": bool(bf16),
            "checkpoint": str(model_ckpt),
            "checkpoint_steps": card.get("steps"),
            **finished,
            **familiarity[k // samples],
        }
        motions.append(Motion(features=f, fps=fps, texts=[prompt], meta=meta))
    return motions


def project_onto_limits(features: np.ndarray, fps: float) -> tuple[np.ndarray, dict]:
    """A generated motion (n, 47) projected onto the robot's joint ranges (kept 0.02 rad inside), per-class joint
    speeds and accelerations, zero-phase smoothed at 6 Hz, feet back on the ground: the projection that
    ``dataset import-bvh`` applies to mocap (robot/mocap/feasibility.py ``project_features``, default settings).
    Returns the float32 features and a report: its frame counts and changes, and the fraction of frames outside a
    joint range before and after."""
    return project_onto_limits_many([features], fps, workers=1)[0]


def project_onto_limits_many(
    motions: Sequence[np.ndarray], fps: float, workers: int | None = None
) -> list[tuple[np.ndarray, dict]]:
    """:func:`project_onto_limits` of every (n_i, 47) motion, in order, over ``workers`` processes (default: the
    usable cores, at most 16, spawned, so the calling script needs the ``__main__`` guard; 1: in this process;
    robot/parallel.py), the same result as one at a time."""
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.mocap.feasibility import project_features_many

    robot = load_robot()
    done = project_features_many(list(motions), fps, workers)  # float64 inside (states_from_features)
    out = []
    for f, (g, report) in zip(motions, done):
        g = np.asarray(g, np.float32)
        out.append((g, {
            **report,
            "joint_limit_violation_before": joint_limit_violation(f, robot.joint_range),
            "joint_limit_violation_after": joint_limit_violation(g, robot.joint_range),
        }))  # fmt: skip
    return out


def finish_motions(
    motions: Sequence[np.ndarray], fps: float, project_limits: bool, plant_feet: bool, workers: int | None = 1
) -> list[tuple[np.ndarray, dict]]:
    """What every generating command does to sampled motions (n_i, 47) before they are returned, in order: the optional
    projection onto the joint limits (:func:`project_onto_limits`), then the optional foot planting
    (robot/plant_feet.py), each over ``workers`` processes (robot/parallel.py; 1, the default: in this process;
    None: the usable cores for 8 motions and more, spawned: the calling script needs the ``__main__`` guard).
    Returns (features, meta entries) per motion: ``joint_limit_violation`` and the reports of the steps that ran
    (``limits_projection``, ``plant_feet``)."""
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.plant_feet import plant_feet_many

    feats = [np.asarray(f) for f in motions]
    metas: list[dict] = [{} for _ in feats]
    if project_limits:
        for k, (f, rep) in enumerate(project_onto_limits_many(feats, fps, workers)):
            feats[k], metas[k]["limits_projection"] = f, rep
    if plant_feet:
        for k, (f, rep) in enumerate(plant_feet_many(feats, fps, workers)):
            feats[k], metas[k]["plant_feet"] = f, rep
    joint_range = load_robot().joint_range
    return [(f, {"joint_limit_violation": joint_limit_violation(f, joint_range), **m}) for f, m in zip(feats, metas)]


def generate_for_prompts(
    ckpt: str | Path,
    prompts: list[str],
    seconds: float,
    seed: int,
    *,
    guidance: float = 2.5,
    steps: int | None = None,
    sampler: str | None = None,
    device: str = "cpu",
    batch_size: int = 64,
    text_cache: str | Path | None = None,
    allow_encoder: bool = False,
    guidance_interval: Sequence[float] | None = None,
    project_limits: bool | None = None,
    workers: int | None = None,
) -> list[Motion]:
    """One motion per entry of ``prompts`` (repeats allowed, each its own noise), in that order, sampled in
    batches of ``batch_size``.

    Exactly ``len(prompts)`` motions are sampled, in :func:`generate` calls of at most
    ``MAX_MOTIONS_PER_CALL`` (the first with ``seed``, chunk c > 0 with a seed derived from (seed, c)), so a
    benchmark can ask for the paper's 10,000 motions and more. A prompt far from every training caption is
    warned about once per call (prompt_familiarity), however often it repeats. (Until session 16 every
    distinct prompt got as many samples as the most repeated one had entries and the surplus was dropped:
    8,432 motions sampled for 4,000 asked from the 527 distinct test captions.) ``workers``: host processes of the
    projection and planting (default the usable cores: a benchmark's thousands of motions; see :func:`generate`).
    """
    out: list[Motion] = []
    for c, i in enumerate(range(0, len(prompts), MAX_MOTIONS_PER_CALL)):
        chunk_seed = seed if c == 0 else int(np.random.SeedSequence([seed, c]).generate_state(1)[0])
        out += generate(
            ckpt, prompts[i : i + MAX_MOTIONS_PER_CALL], seconds=seconds, samples=1, seed=chunk_seed,
            guidance=guidance, device=device, text_cache=text_cache, steps=steps, sampler=sampler,
            allow_encoder=allow_encoder, batch_size=batch_size, guidance_interval=guidance_interval,
            project_limits=project_limits, workers=workers,
        )  # fmt: skip
    return out


def _slug(text: str, n: int = 40) -> str:
    return re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")[:n] or "motion"


def save_motions(motions: Sequence[Motion], out_dir: str | Path) -> list[Path]:
    """Write ``NNN_<prompt>_<sample>.npz`` files atomically, each with its meta as ``.json`` beside it
    (prompt, seed, nearest training captions, ...); returns the .npz paths."""
    out_dir = Path(out_dir)
    paths = []
    for i, m in enumerate(motions):
        name = f"{i:03d}_{_slug(m.meta.get('prompt', ''))}_{m.meta.get('sample', 0)}.npz"
        paths.append(m.save(out_dir / name))
        atomic_write_json(paths[-1].with_suffix(".json"), m.meta)
    return paths
