"""The procedural, text-annotated motion library (DESIGN.md: the dataset the paper trains on).

``build_library(LibraryConfig(...)) -> list[Clip]`` draws clips from more than 25 motion families
(``FAMILIES``), each with parameters and paraphrased captions grounded in them (subject, frame
and optional clauses drawn per caption; speed, side, counts, turn angles and duration from the
clip). Several families mix feasible and
infeasible variants under the same captions; a fraction of clips carries retargeting-like
artifacts. Each clip's family, parameters and defects are recorded in ``clip.meta``.

Determinism: clip i is generated from ``np.random.default_rng([seed, i])`` alone, so the result
does not depend on the number of worker processes.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import asdict, dataclass

import numpy as np

from robotmdm.robot.clip import Clip
from robotmdm.robot.library import gestures, locomotion, whole_body  # noqa: F401  (register families)
from robotmdm.robot.library.base import (
    FAMILIES,
    Family,
    Solved,
    Spec,
    duration_words,
    finalize,
    render_captions,
)
from robotmdm.robot.library.defects import ARTIFACT_KINDS, DEFECT_KINDS, add_foot_sliding, add_jitter
from robotmdm.robot.motion import MOTION_FPS

__all__ = [
    "ARTIFACT_KINDS",
    "DEFECT_KINDS",
    "FAMILIES",
    "Family",
    "GeneratedClip",
    "LibraryConfig",
    "Spec",
    "build_library",
    "caption_spec",
    "generate_clip",
    "split_of",
]


@dataclass(frozen=True)
class LibraryConfig:
    """Configuration of :func:`build_library`."""

    seed: int = 0
    """Seed of every random choice (families, parameters, captions, defects, split)."""
    n_clips: int = 3600
    """Number of clips."""
    min_duration: float = 2.0
    """Shortest clip [s]."""
    max_duration: float = 10.0
    """Longest clip [s]."""
    fraction_defective: float = 0.3
    """Probability that a clip of a family with infeasible variants uses one."""
    fraction_artifacts: float = 0.15
    """Probability that a clip gets a retargeting artifact (jitter or foot sliding)."""
    fps: float = MOTION_FPS
    """Frame rate [Hz]."""
    split_fractions: tuple[float, float, float] = (0.80, 0.05, 0.15)
    """Train / val / test fractions, by clip."""
    workers: int = 2
    """Worker processes (results do not depend on it)."""

    def builder_config(self) -> dict:
        """The fields that determine the content (everything but ``workers``)."""
        d = asdict(self)
        d.pop("workers")
        d["split_fractions"] = list(d["split_fractions"])
        return d


@dataclass
class GeneratedClip:
    """One generated clip with the extra information tests use (stance feet, world states)."""

    solved: Solved
    captions: list[str]
    meta: dict


def _family_order(config: LibraryConfig) -> list[str]:
    """Family of each clip: every family equally often, in a seeded order."""
    names = sorted(FAMILIES)
    reps = -(-config.n_clips // len(names))
    order = np.array(names * reps)[: config.n_clips]
    rng = np.random.default_rng([config.seed, 1 << 30])
    return list(order[rng.permutation(config.n_clips)])


def split_of(config: LibraryConfig) -> list[str]:
    """The fixed train/val/test split by clip index, deterministic for the seed."""
    rng = np.random.default_rng([config.seed, (1 << 30) + 1])
    perm = rng.permutation(config.n_clips)
    n_train = int(round(config.split_fractions[0] * config.n_clips))
    n_val = int(round(config.split_fractions[1] * config.n_clips))
    out = ["test"] * config.n_clips
    for rank, i in enumerate(perm):
        out[i] = "train" if rank < n_train else ("val" if rank < n_train + n_val else "test")
    return out


def generate_clip(
    family: str | Family,
    rng: np.random.Generator,
    config: LibraryConfig = LibraryConfig(),
    defective: bool | None = None,
    artifact: str | None | bool = False,
) -> GeneratedClip:
    """One clip of a family. ``defective``/``artifact``: None draws them from the config fractions."""
    from robotmdm.robot.description import load_robot

    fam = FAMILIES[family] if isinstance(family, str) else family
    robot = load_robot()
    lo = max(config.min_duration, fam.min_duration)
    hi = max(lo, min(config.max_duration, fam.max_duration))
    duration = float(rng.uniform(lo, hi))
    n = int(round(duration * config.fps))
    t = np.arange(n) / config.fps
    if defective is None:
        defective = fam.can_be_defective and bool(rng.random() < config.fraction_defective)
    defective = bool(defective and fam.can_be_defective)
    spec = fam.generate(rng, t, defective)
    if artifact is None:
        artifact = str(rng.choice(ARTIFACT_KINDS)) if rng.random() < config.fraction_artifacts else None
    artifact = artifact or None
    extra: dict = {}
    defects = list(spec.defects)
    if artifact == "jitter":
        spec.joint_pos, extra = add_jitter(rng, spec.joint_pos, config.fps)
        defects.append("jitter")
    if not defects:  # clean clips stay strictly inside the joint ranges
        r = robot.joint_range
        spec.joint_pos = np.clip(spec.joint_pos, r[:, 0] + 1e-3, r[:, 1] - 1e-3)
    solved = finalize(robot, spec, config.fps)
    if artifact == "foot_sliding":
        solved.features, extra = add_foot_sliding(rng, solved.states)
        defects.append("foot_sliding")
    captions = caption_spec(fam, spec, n / config.fps, rng)
    meta = {
        "family": fam.name,
        "kind": fam.kind,
        "variant": spec.variant,
        "params": spec.params | extra,
        "defects": defects,
        "source": "procedural",
        "duration": n / config.fps,
    }
    return GeneratedClip(solved, captions, meta)


def caption_spec(family: str | Family, spec: Spec, duration: float, rng: np.random.Generator) -> list[str]:
    """3-5 captions of a generated spec lasting ``duration`` [s] (the last draws of a clip's rng)."""
    fam = FAMILIES[family] if isinstance(family, str) else family
    variant = list(fam.templates)[0] if len(fam.templates) == 1 else spec.variant
    templates = fam.templates.get(variant, fam.templates[list(fam.templates)[0]])
    return render_captions(rng, templates, duration_words(duration) | spec.words)


def _make_clip(args):
    config, index, family, split = args
    rng = np.random.default_rng([config.seed, index])
    g = generate_clip(family, rng, config, defective=None, artifact=None)
    meta = g.meta | {"clip_id": f"proc_{config.seed}_{index:06d}"}
    return Clip(features=g.solved.features, captions=g.captions, split=split, meta=meta, fps=config.fps)


def build_library(config: LibraryConfig = LibraryConfig(), progress: bool = False) -> list:
    """Generate ``config.n_clips`` clips (``robotmdm.robot.clip.Clip``), deterministic for the seed."""
    families = _family_order(config)
    splits = split_of(config)
    jobs = [(config, i, families[i], splits[i]) for i in range(config.n_clips)]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="building motion library", unit="clip")
    clips = []
    if config.workers > 1 and len(jobs) > 50:
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
        with ctx.Pool(config.workers) as pool:
            for clip in pool.imap(_make_clip, jobs, chunksize=16):
                clips.append(clip)
                if bar is not None:
                    bar.update(1)
    else:
        for job in jobs:
            clips.append(_make_clip(job))
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return clips
