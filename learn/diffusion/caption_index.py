"""The training captions of a text-to-motion model, for telling a user when a prompt is unlike them.

:class:`CaptionIndex` holds a model's distinct training captions and their unit sentence embeddings
(train-mdm writes ``<checkpoint>.captions.npz``; the shipped MDM and RobotMDM share
``checkpoints/captions.npz``). :func:`prompt_familiarity` gives each prompt its nearest captions by
cosine similarity and flags a prompt whose best cosine is below :data:`KNOWN_PROMPT_COSINE`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from robotmdm.learn.checkpoint import int8_rows
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_save_npz

KNOWN_PROMPT_COSINE = 0.55
"""Best cosine similarity (sentence-embedding space) to a training caption below which a prompt is
reported as far from everything the model was trained on. Measured by bench/prompt_novelty.py
(docs/bench/prompt_novelty_cpu.json): held-out paraphrases of the library's families against
unrelated prompts ("a cat jumps onto the table")."""


class CaptionIndex:
    """The training captions of a model and their unit sentence embeddings (stored as int8 rows with a
    per-row scale, v ~ q * scale, cosine error ~1e-2), for nearest-caption look-ups of prompts."""

    def __init__(self, texts: Sequence[str], vectors: np.ndarray):
        v = np.asarray(vectors, np.float32)
        if v.ndim != 2 or v.shape[0] != len(texts):
            raise InputError(f"caption index: {len(texts)} captions but vectors of shape {v.shape}")
        self.texts = list(texts)
        self.vectors = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)

    def save(self, path: str | Path) -> Path:
        q, scale = int8_rows(torch.from_numpy(self.vectors))
        return atomic_save_npz(path, texts=np.array(self.texts, dtype=str), q=q.numpy(), scale=scale.numpy())

    @classmethod
    def load(cls, path: str | Path) -> CaptionIndex:
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls([str(t) for t in z["texts"]], z["q"].astype(np.float32) * z["scale"][:, None])
        except (OSError, ValueError, KeyError) as err:
            raise InputError(f"{path}: not a caption index ({err})") from None

    def nearest(self, emb: np.ndarray, k: int = 3) -> list[list[tuple[str, float]]]:
        """For each row of ``emb`` (p, 384): its ``k`` most similar captions as (text, cosine), best first."""
        e = np.asarray(emb, np.float32)
        e = e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)
        sim = e @ self.vectors.T
        top = np.argsort(-sim, axis=1)[:, :k]
        return [[(self.texts[j], float(sim[i, j])) for j in row] for i, row in enumerate(top)]


def caption_index_path(model_ckpt: str | Path) -> Path | None:
    """``<checkpoint>.captions.npz``, else ``captions.npz`` in the checkpoint's folder (shared by models
    trained on the same captions, e.g. the shipped MDM and RobotMDM), else None."""
    own = Path(str(model_ckpt) + ".captions.npz")
    shared = Path(model_ckpt).with_name("captions.npz")
    return own if own.is_file() else (shared if shared.is_file() else None)


def prompt_familiarity(
    prompts: Sequence[str], emb: np.ndarray, index: CaptionIndex | None, threshold: float = KNOWN_PROMPT_COSINE,
    warn: bool = True,
) -> list[dict]:  # fmt: skip
    """Per prompt: {'nearest_captions': [[text, cosine], ...], 'prompt_cosine', 'prompt_known'} (cosine None
    and known None without an index); one stderr line per distinct prompt below ``threshold`` when ``warn``."""
    if index is None:
        return [{"nearest_captions": [], "prompt_cosine": None, "prompt_known": None} for _ in prompts]
    out, warned = [], set()
    for p, near in zip(prompts, index.nearest(emb, 3)):
        best = near[0][1]
        known = best >= threshold
        if warn and not known and p not in warned:  # once per distinct prompt, however often it repeats
            warned.add(p)
            print(
                f"warning: prompt {p!r} is far from every training caption (best cosine {best:.2f} < "
                f"{threshold:.2f}, nearest: {near[0][0]!r}); the motion may not follow it",
                file=sys.stderr,
            )
        out.append({"nearest_captions": [[t, round(c, 4)] for t, c in near], "prompt_cosine": round(best, 4),
                    "prompt_known": bool(known)})  # fmt: skip
    return out
