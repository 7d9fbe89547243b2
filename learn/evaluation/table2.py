"""Table 2 of RobotMDM (``robotmdm evaluate table2``): text-to-motion metrics of four motion sets.

Rows: Dataset (the test split's motions), MDM, PhysDiff (MDM sampled with one physics projection,
learn/diffusion/physdiff.py) and RobotMDM (the fine-tuned MDM). Columns: R-precision top-3, FID,
MultiModal distance, Diversity, MultiModality (learn/evaluation/metrics.py, on the evaluator's embeddings of
learn/evaluation/evaluator.py) and Realism (the critic's mean window value, learn/rl/critic.py), each as
mean +- 1.96 std / sqrt(R) over R replications (:func:`metrics.replicate`).

One replication (the HumanML3D protocol): every test clip draws one of its captions; each model
generates one motion per clip from that caption, with the clip's length (cropped to the models'
``max_frames``); R-precision, FID (against the test motions), MultiModal distance, Diversity and
Realism are computed on this set; for MultiModality, ``mm_texts`` clips (drawn per replication)
get ``mm_generations`` motions each. Generation is re-drawn in every replication (seeded from the
replication's generator). The Dataset row uses the test motions themselves (its MultiModality does
not apply: null). Without a tracking policy the PhysDiff row is written as "not run" with the
reason in the note, never dropped.

Outputs: ``<out>.json`` (schema of render/figures.py: ``rows`` -> {column: {mean, ci95}} or
"not run", plus ``note``, ``details`` (all metrics, top-1/2 included), ``replicates`` (each row's metrics per
replication), ``config``, checkpoints and their hashes) and ``<out>.md`` (the markdown table), both written
atomically after every replication: a cut-off run keeps what finished and ``resume`` continues it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from robotmdm.learn.diffusion.generate import (
    fast_matmul,
    finish_motions,
    resolve_guidance_interval,
    resolve_project_limits,
    sample_motions,
    sampling_generator,
)
from robotmdm.learn.diffusion.physdiff import Projection, policy_projection, sample_physdiff
from robotmdm.learn.diffusion.scheduler import check_guidance_interval
from robotmdm.learn.diffusion.text_encoder import TextEmbedder, checkpoint_text_cache
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.learn.evaluation import metrics
from robotmdm.learn.evaluation.evaluator import load_evaluator
from robotmdm.learn.rl.critic import MotionCritic, load_critic, realism_of_motions
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_save_npz, atomic_write_bytes, atomic_write_json, sha256_file

ROWS = ("Dataset", "MDM", "PhysDiff", "RobotMDM")
"""Table rows in the paper's order."""
COLUMNS = ("r_precision_top3", "fid", "multimodal_dist", "diversity", "multimodality", "realism")
"""Table columns (JSON keys, as render/figures.py reads them)."""
NOT_RUN = "not run"
PENDING = "pending"
"""A row not computed yet in a file written mid-run (``complete`` is false)."""


@dataclass
class Table2Config:
    """``robotmdm evaluate table2``: Table 2 for Dataset, MDM, PhysDiff and RobotMDM."""

    dataset: str = ""
    """Dataset folder; its 'test' split gives the captions and the reference motions."""
    mdm: str = ""
    """MDM checkpoint (train-mdm); also the denoiser of the PhysDiff row."""
    robotmdm: str = ""
    """Fine-tuned RobotMDM checkpoint (finetune)."""
    extra_models: dict[str, str] = field(default_factory=dict)
    """Further rows after the paper's four: row name -> diffusion checkpoint (e.g. the pipeline's
    ``RobotMDM+refresh``), sampled exactly as the RobotMDM row."""
    critic: str = ""
    """Motion-critic checkpoint for the Realism column."""
    evaluator: str = ""
    """Text/motion evaluator checkpoint (train-evaluator)."""
    policy: str | None = None
    """Tracking-policy checkpoint for the PhysDiff projection; None: the row is 'not run'."""
    out: str = "runs/table2"
    """Output prefix: writes '<out>.json' and '<out>.md'."""
    text_cache: str | None = None
    """Caption embedding cache (.npz); default: the per-user cache, seeded from '<mdm>.texts.npz'."""
    allow_encoder: bool = True
    """Run the sentence encoder for captions missing from the cache."""
    replications: int = 20
    """Replications R of the protocol (paper: 20); intervals are 1.96 std / sqrt(R)."""
    max_motions: int | None = None
    """Use at most this many test clips (None: all); R-precision needs >= 32."""
    mm_texts: int = 100
    """Clips (captions) per replication for MultiModality (HumanML3D: 100), capped at the test size."""
    mm_generations: int = 30
    """Generations per caption for MultiModality (HumanML3D: 30; at least 10)."""
    guidance: float = 2.5
    """Classifier-free guidance scale."""
    guidance_interval: tuple[float, float] | None = None
    """Noise fractions (lo, hi] where the guidance applies, the conditional prediction elsewhere
    (learn/diffusion/scheduler.py :func:`guidance_at`), for every generated row, PhysDiff's too; None: each row's
    model card recommendation (generate's default), else every step."""
    project_limits: bool | None = None
    """Project every generated row's motions onto the robot's joint limits (generate's ``project_limits``); None:
    each row's model card recommendation (generate's default), else off. PhysDiff follows MDM."""
    steps: int | None = None
    """Sampling steps (None: all diffusion steps, 50)."""
    sampler: str | None = None
    """Reverse process of every generated row: 'ddpm', 'ddim' or None (each model's own, DDPM as trained)."""
    physdiff_timestep: int = 1
    """Diffusion timestep d of PhysDiff's single projection (see learn/diffusion/physdiff.py)."""
    batch_size: int = 256
    """Motions per generation batch."""
    seed: int = 0
    """Seed of caption choice, generation and the metrics' random pairs."""
    save_embeddings: bool = False
    """Also write '<out>.embeddings.npz': the evaluator's motion embeddings of the test clips ('reference', (n, d)),
    their library families ('family', (n,) str, '' where the dataset has none) and, per generated row, those of the
    first replication's motions ('motions/<row>', (n, d), in test-clip order), for analyses after the run
    (bench/fid_by_family.py)."""
    device: str = "cpu"
    """Torch device of the models (the simulator picks its own unless the policy runs there too)."""
    progress: bool = True
    """Show a tqdm progress bar over replications."""
    resume: bool = False
    """Continue '<out>.json' if it exists: keep its replications (the file is rewritten after every replication,
    ``replicates``) and run only the missing ones; a larger ``replications`` extends the run (replication i's
    generator does not depend on R, :func:`metrics.replication_runs`). Refused when the file was written with other
    checkpoints, test set, captions or settings (``fingerprint``)."""


@dataclass
class EvalClip:
    """One test clip: (n, 47) features and its captions."""

    features: np.ndarray
    captions: list[str]
    family: str = ""
    """The clip's library family (meta 'family'; '' if the dataset has none)."""


def _validate(c: Table2Config) -> None:
    for name in ("mdm", "robotmdm", "critic", "evaluator"):
        if not getattr(c, name):
            raise InputError(f"evaluate table2: no {name} checkpoint given (--{name})")
    if c.replications < 1:
        raise InputError(f"replications must be >= 1, got {c.replications}")
    if c.mm_generations < metrics.MULTIMODALITY_PAIRS:
        raise InputError(f"mm_generations must be >= {metrics.MULTIMODALITY_PAIRS}, got {c.mm_generations}")
    if c.mm_texts < 1:
        raise InputError(f"mm_texts must be >= 1, got {c.mm_texts}")
    if c.batch_size < 1:
        raise InputError(f"batch_size must be >= 1, got {c.batch_size}")
    if c.sampler not in (None, "ddpm", "ddim"):
        raise InputError(f"sampler must be 'ddpm', 'ddim' or None, got {c.sampler!r}")
    check_guidance_interval(c.guidance_interval, "--guidance-interval")


def load_test_clips(dataset: str) -> list[EvalClip]:
    """The dataset's test clips that have captions, in dataset order."""
    from robotmdm.robot.dataset import load_dataset

    ds = load_dataset(dataset)
    return [
        EvalClip(np.asarray(c.features, np.float32), list(c.captions), str(c.meta.get("family", "")))
        for c in ds.split("test")
        if c.captions
    ]


Sampler = Callable[[torch.Tensor, int, torch.Generator, np.ndarray], torch.Tensor]
"""(text embeddings (B, 384), frames n, generator, lengths (B,) ints in [1, n]) -> de-normalised motions
(B, n, 47), motion b valid on its first lengths[b] frames."""


def sample_in_length_order(
    sampler: Sampler, emb: torch.Tensor, lengths: np.ndarray, batch: int, g: torch.Generator
) -> list[np.ndarray]:
    """One motion (lengths[i], 47) float32 per row i of ``emb`` (B, 384), in input order.

    Rows are sorted by length (less padding) and sampled in chunks of ``batch``, one sampler call per
    chunk, padded to the chunk's longest motion.
    """
    order = np.argsort(lengths, kind="stable")
    out: list[np.ndarray | None] = [None] * len(lengths)
    for s in range(0, len(order), batch):
        chunk = order[s : s + batch]
        lens = lengths[chunk]
        feats = sampler(emb[torch.from_numpy(chunk).to(emb.device)], int(lens.max()), g, lens).float().cpu().numpy()
        for k, i in enumerate(chunk):
            out[i] = feats[k, : lens[k]]
    return out


@torch.no_grad()
def _realism(critic: MotionCritic, motions: list[np.ndarray], batch: int = 256) -> float:
    return float(realism_of_motions(critic, motions, batch).mean())


def _row_cells(result: dict[str, tuple[float, float]]) -> dict[str, Any]:
    return {k: ({"mean": result[k][0], "ci95": result[k][1]} if k in result else None) for k in COLUMNS}


RESUME_FREE_FIELDS = frozenset(
    {"dataset", "mdm", "robotmdm", "extra_models", "critic", "evaluator", "policy", "out", "text_cache"}
    | {"allow_encoder", "replications", "save_embeddings", "progress", "resume"}
)
"""Config fields a resumed run may change: paths (their contents are compared by hash instead), R, what else is
written and the display."""


def _arrays_sha256(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _mismatch(old: Any, new: Any) -> list[str]:
    """Keys whose values differ between two fingerprints (dicts of JSON values)."""
    if not isinstance(old, dict):
        return ["fingerprint (none in the file)"]
    return sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))


def _resumed_replicates(cfg: Table2Config, fingerprint: dict[str, Any], order: tuple[str, ...]) -> dict[str, list]:
    """The finished replications per row of '<out>.json' when ``cfg.resume`` and it matches ``fingerprint``."""
    path = Path(cfg.out).with_name(Path(cfg.out).name + ".json")
    if not cfg.resume or not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path}: cannot resume from it ({e}); remove it or run without --resume") from e
    differs = _mismatch(doc.get("fingerprint") if isinstance(doc, dict) else None, fingerprint)
    if differs:
        raise InputError(
            f"{path}: written with other inputs or settings ({', '.join(differs)}); remove it or run without --resume"
        )
    reps = doc.get("replicates") or {}
    return {name: list(reps[name]) for name in order if isinstance(reps.get(name), list)}


def evaluate_table2(
    config: Table2Config,
    clips: list[EvalClip] | None = None,
    embedder: TextEmbedder | None = None,
    projection: Projection | None = None,
) -> dict[str, Any]:
    """Compute Table 2 and write '<out>.json' and '<out>.md'. Returns {'paths', 'rows', 'details', 'note'}.

    ``clips`` overrides the dataset's test split; ``embedder`` the text cache; ``projection`` the
    PhysDiff projection (a list of (n_i, 47) motions -> their projections; default: built from
    ``config.policy``).
    """
    cfg = config
    _validate(cfg)
    t_start = time.monotonic()
    device = torch.device(cfg.device)
    if clips is None:
        if not cfg.dataset:
            raise InputError("evaluate table2: no dataset given (--dataset)")
        clips = load_test_clips(cfg.dataset)
    for name in cfg.extra_models:
        if name in ROWS:
            raise InputError(f"extra_models: row name {name!r} is one of the paper's rows {ROWS}")
    # The generated rows' denoisers: MDM (also PhysDiff's), RobotMDM, then the extra rows.
    paths = {"MDM": cfg.mdm, "RobotMDM": cfg.robotmdm, **cfg.extra_models}
    generators = {name: load_mdm(path, device) for name, path in paths.items()}
    mdm, sched_mdm, _ = generators["MDM"]
    card_rmdm = generators["RobotMDM"][2]
    critic = load_critic(cfg.critic, device)
    evaluator, _ = load_evaluator(cfg.evaluator, device)
    fps = mdm.config.fps
    for name, (model, _, _) in generators.items():
        if model.config.fps != fps:
            raise InputError(f"{paths[name]}: frame rate {model.config.fps} differs from the MDM's {fps}")
    max_frames = min(evaluator.config.max_frames, *(m.config.max_frames for m, _, _ in generators.values()))
    min_frames = max(4, critic.window)
    clips = [
        EvalClip(c.features[:max_frames], c.captions, c.family) for c in clips if c.features.shape[0] >= min_frames
    ]
    if cfg.max_motions is not None:
        clips = clips[: cfg.max_motions]
    n = len(clips)
    if n < metrics.R_PRECISION_BATCH:
        raise InputError(
            f"evaluate table2: {n} test clips with >= {min_frames} frames and captions; "
            f"R-precision needs at least {metrics.R_PRECISION_BATCH}"
        )
    embedder = embedder or TextEmbedder(checkpoint_text_cache(cfg.mdm, cfg.text_cache), allow_encoder=cfg.allow_encoder)
    unique = list(dict.fromkeys(c for clip in clips for c in clip.captions))
    row_of = {c: i for i, c in enumerate(unique)}
    text_table = torch.from_numpy(embedder.embed(unique, "caption")).to(device)
    caption_rows = [[row_of[c] for c in clip.captions] for clip in clips]
    lengths = np.array([c.features.shape[0] for c in clips])
    reference = [c.features for c in clips]
    ref_emb = evaluator.embed_motions(reference)
    mm_texts = min(cfg.mm_texts, n)
    # Each row's interval: --guidance-interval for all, else its model card's recommendation (what generate uses).
    intervals = {
        name: resolve_guidance_interval(cfg.guidance_interval, card, paths[name], "--guidance-interval")
        for name, (_, _, card) in generators.items()
    }
    intervals["PhysDiff"] = intervals["MDM"]
    projected = {
        name: resolve_project_limits(cfg.project_limits, card, paths[name]) for name, (_, _, card) in generators.items()
    }
    projected["PhysDiff"] = projected["MDM"]

    def finish(name: str, motions: list[np.ndarray]) -> list[np.ndarray]:
        """A row's motions as generate returns them (projected onto the joint limits where the row is; feet as
        sampled), over the host's cores."""
        if not projected[name][0]:
            return motions
        return [f for f, _ in finish_motions(motions, fps, True, False, workers=None)]

    def model_sampler(model, sched, interval) -> Sampler:
        return lambda e, f, g, ln: sample_motions(
            model, sched, e, f, cfg.guidance, g, cfg.steps, cfg.sampler, lengths=ln, guidance_interval=interval
        )

    samplers: dict[str, Sampler] = {
        name: model_sampler(m, sched, intervals[name][0]) for name, (m, sched, _) in generators.items()
    }
    status = {"Dataset": "run", **dict.fromkeys(samplers, "run")}
    if projection is None and cfg.policy is not None:
        projection = policy_projection(cfg.policy, fps)
    if projection is not None:
        proj = projection
        samplers["PhysDiff"] = lambda e, f, g, ln: sample_physdiff(
            mdm, sched_mdm, e, f, proj, (cfg.physdiff_timestep,), cfg.guidance, g, cfg.steps, cfg.sampler, lengths=ln,
            guidance_interval=intervals["PhysDiff"][0],
        )  # fmt: skip
        status["PhysDiff"] = "run"
    else:
        status["PhysDiff"] = f"{NOT_RUN}: no tracking policy given (--policy)"

    dataset_realism = _realism(critic, reference)
    first_replication: dict[str, np.ndarray] = {}  # row -> (n, d) motion embeddings of its first replication
    bar = tqdm(total=cfg.replications * (1 + len(samplers)), desc="table2", disable=None if cfg.progress else True)

    def run_row(name: str) -> Callable[[np.random.Generator], dict[str, float]]:
        def once(rng: np.random.Generator) -> dict[str, float]:
            pick = np.array([rows[rng.integers(len(rows))] for rows in caption_rows])
            text_emb = text_table[torch.from_numpy(pick).to(device)]
            t_eval = evaluator.embed_texts(text_emb.cpu().numpy())
            if name == "Dataset":
                out = metrics.protocol_metrics(t_eval, ref_emb, ref_emb, rng)
                out["realism"] = dataset_realism
                bar.update(1)
                return out
            g = sampling_generator(int(rng.integers(2**62)), device)
            motions = sample_in_length_order(samplers[name], text_emb, lengths, cfg.batch_size, g)
            mm_idx = rng.choice(n, mm_texts, replace=False)
            mm_emb_text = text_emb[torch.from_numpy(np.repeat(mm_idx, cfg.mm_generations)).to(device)]
            mm_motions = sample_in_length_order(
                samplers[name], mm_emb_text, np.repeat(lengths[mm_idx], cfg.mm_generations), cfg.batch_size, g
            )
            done = finish(name, motions + mm_motions)  # one pass (one process pool) for both sets
            motions, mm_motions = done[:n], done[n:]
            m_eval = evaluator.embed_motions(motions)
            first_replication.setdefault(name, m_eval)
            mm = evaluator.embed_motions(mm_motions).reshape(mm_texts, cfg.mm_generations, -1)
            out = metrics.protocol_metrics(t_eval, m_eval, ref_emb, rng, mm)
            out["realism"] = _realism(critic, motions)
            bar.update(1)
            return out

        return once

    def where(interval) -> str:
        return "" if interval is None else f" at noise fractions ({interval[0]:g}, {interval[1]:g}] (1 elsewhere)"

    shared = check_guidance_interval(cfg.guidance_interval)
    notes = [f"{n} test motions, R = {cfg.replications} replications, guidance {cfg.guidance}{where(shared)}."]
    from_card = [f"{name}{where(i)}" for name, (i, src) in intervals.items() if src == "model card" and name in status]
    if from_card:
        notes.append(f"Guidance interval from the model card: {', '.join(from_card)}.")
    on = [name for name, (p, _) in projected.items() if p and name in status and status[name] == "run"]
    if on:
        notes.append(f"Projected onto the joint limits (generate --project-limits): {', '.join(on)}.")
    notes.append("Dataset MultiModality does not apply (one motion per caption).")
    if status["PhysDiff"] != "run":
        notes.append(f"PhysDiff {status['PhysDiff']}.")
    note = " ".join(notes)

    def ckpt(path: str | None) -> dict[str, Any] | None:
        return None if path is None else {"path": str(path), "sha256": sha256_file(path)}

    checkpoints: dict[str, Any] = {
        "mdm": ckpt(cfg.mdm),
        "robotmdm": ckpt(cfg.robotmdm),
        **{name: ckpt(path) for name, path in cfg.extra_models.items()},
        "critic": ckpt(cfg.critic),
        "evaluator": ckpt(cfg.evaluator),
        "policy": ckpt(cfg.policy) if cfg.policy and Path(cfg.policy).is_file() else None,
    }
    out = Path(cfg.out)
    order = (*ROWS, *cfg.extra_models)
    # What a resumed run must share with the file it continues: every setting but paths and R, the checkpoints',
    # test set's and captions' contents. JSON round trip: tuples compare as the lists read back.
    fingerprint = json.loads(
        json.dumps(
            {
                **{k: v for k, v in dataclasses.asdict(cfg).items() if k not in RESUME_FREE_FIELDS},
                "rows": list(order),
                "checkpoints": {k: None if v is None else v["sha256"] for k, v in checkpoints.items()},
                "test_set_sha256": _arrays_sha256([*reference, lengths]),
                "captions_sha256": _arrays_sha256([text_table.cpu().numpy(), *map(np.asarray, caption_rows)]),
                "physdiff": status["PhysDiff"],
                # What the cards resolved to (a card may change beside an unchanged checkpoint).
                "guidance_intervals": {k: None if i is None else list(i) for k, (i, _) in intervals.items()},
                "projected_onto_limits": {k: on for k, (on, _) in projected.items()},
            }
        )
    )
    replicates: dict[str, list[dict[str, float]]] = _resumed_replicates(cfg, fingerprint, order)
    reused = {name: min(len(v), cfg.replications) for name, v in replicates.items() if v}
    if reused:
        notes.append(
            f"Resumed from {out.name}.json: "
            + ", ".join(f"{name} {k} of {cfg.replications}" for name, k in reused.items())
            + " replications kept."
        )
        note = " ".join(notes)
    if cfg.save_embeddings and reused:  # the first replication's embeddings of the rows resumed past it
        emb_path = out.with_name(out.name + ".embeddings.npz")
        if emb_path.is_file():
            with np.load(emb_path) as z:
                first_replication.update({k[len("motions/") :]: z[k] for k in z.files if k.startswith("motions/")})

    def write(rows: dict[str, Any], details: dict[str, Any]) -> list[Path]:
        """Both files with the rows so far; rows still to run are "pending" (a cut-off run keeps what finished)."""
        doc = {
            "rows": {name: rows.get(name, PENDING) for name in order},
            "note": note,
            "status": status,
            "details": details,
            "complete": len(rows) == len(order),
            "n_motions": n,
            "replications": cfg.replications,
            "replicates": replicates,
            "fingerprint": fingerprint,
            "config": dataclasses.asdict(cfg),
            "guidance_intervals": {  # per row: the interval used and where from (argument, model card, default)
                name: {"interval": None if i is None else list(i), "from": src} for name, (i, src) in intervals.items()
            },
            "projected_onto_limits": {  # per row: projected or not, and where from (argument, model card, default)
                name: {"on": p, "from": src} for name, (p, src) in projected.items()
            },
            "checkpoints": checkpoints,
            "robotmdm_finetuned_from": card_rmdm.get("finetuned_from"),
            # blend-models / compose-models checkpoints: their base, fine-tune and alpha or switch step
            "robotmdm_derived_from": card_rmdm.get("blend") or card_rmdm.get("composite"),
            "wall_time_s": time.monotonic() - t_start,
            "device": str(device),
        }
        if cfg.save_embeddings:
            atomic_save_npz(
                out.with_name(out.name + ".embeddings.npz"),
                reference=np.asarray(ref_emb, np.float32),
                family=np.array([c.family for c in clips], dtype=str),
                **{f"motions/{k}": np.asarray(v, np.float32) for k, v in first_replication.items()},
            )
        json_path = atomic_write_json(out.with_name(out.name + ".json"), doc)
        md_path = atomic_write_bytes(out.with_name(out.name + ".md"), table_markdown(doc).encode())
        return [json_path, md_path]

    rows: dict[str, Any] = {name: NOT_RUN for name in order if status[name] != "run"}
    details: dict[str, Any] = dict(rows)
    for name in order:
        if name in rows:
            continue
        done = replicates.get(name, [])[: cfg.replications]
        replicates[name] = list(done)
        bar.update(len(done))

        def checkpoint(i: int, result: dict[str, float], name: str = name) -> None:
            replicates[name].append(result)
            write(rows, details)

        # The same seed for every row: the same caption draws per replication across rows.
        with fast_matmul(device):
            runs = metrics.replication_runs(run_row(name), cfg.replications, cfg.seed, done, checkpoint)
        replicates[name] = runs
        res = metrics.summarize(runs)
        rows[name] = _row_cells(res)
        details[name] = {m: {"mean": v[0], "ci95": v[1]} for m, v in res.items()}
        write(rows, details)
    bar.close()
    json_path, md_path = write(rows, details)
    return {"paths": [json_path, md_path], "rows": rows, "details": details, "note": note}


def table_markdown(doc: dict[str, Any], digits: int = 3) -> str:
    """Markdown of a Table 2 document (the dict written to '<out>.json')."""
    headers = ("R-precision top-3 ↑", "FID ↓", "MultiModal dist ↓", "Diversity →", "MultiModality ↑", "Realism ↑")
    lines = ["**Table 2: text-to-motion metrics (mean ± 95% interval)**", ""]
    lines += ["| | " + " | ".join(headers) + " |", "|---|" + "---:|" * len(headers)]
    for name in doc["rows"]:  # the paper's rows first (the order they were computed in), then the extras
        row = doc["rows"][name]
        if isinstance(row, str):  # NOT_RUN or PENDING
            cells = [row] * len(COLUMNS)
        else:
            cells = [
                "-" if row[k] is None else f"{row[k]['mean']:.{digits}f} ± {row[k]['ci95']:.{digits}f}" for k in COLUMNS
            ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", doc["note"]]
    return "\n".join(lines) + "\n"
