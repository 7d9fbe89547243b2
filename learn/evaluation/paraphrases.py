"""Held-out paraphrased prompts per library family and the family-retrieval score of generated motions.

``paraphrases.json`` (beside this module) holds prompts written by hand for every family of the
procedural library (robot/library ``FAMILIES``), phrased as a user would (counts, sides, speeds,
synonyms) and never used in training. A generated motion is scored by the evaluator's retrieval:
its motion embedding is compared with the mean evaluator text embedding of each family's training
captions, and the nearest family (Euclidean distance, as the evaluator's R-precision) is its
prediction; top-1 accuracy per family is the fraction of its prompts' motions predicted as it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from robotmdm.learn.evaluation.metrics import euclidean_distance_matrix
from robotmdm.robot.errors import InputError

PARAPHRASES_PATH = Path(__file__).with_name("paraphrases.json")


def load_paraphrases(path: str | Path = PARAPHRASES_PATH) -> dict[str, list[str]]:
    """{family: [prompt, ...]} from the JSON file (its ``families`` object)."""
    path = Path(path)
    try:
        families = json.loads(path.read_text())["families"]
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"{path}: not a paraphrase file ({err})") from None
    if not families or any(not isinstance(v, list) or not v for v in families.values()):
        raise InputError(f"{path}: every family needs a non-empty list of prompts")
    return {k: [str(p) for p in v] for k, v in families.items()}


def load_unrelated(path: str | Path = PARAPHRASES_PATH) -> list[str]:
    """Prompts outside every family (the JSON file's ``unrelated`` list), for the unknown-prompt threshold."""
    try:
        return [str(p) for p in json.loads(Path(path).read_text())["unrelated"]]
    except (OSError, ValueError, KeyError) as err:
        raise InputError(f"{path}: no 'unrelated' prompts ({err})") from None


def family_centroids(text_emb: np.ndarray, families: list[str]) -> tuple[list[str], np.ndarray]:
    """Mean embedding per family: ``text_emb`` (n, d) rows labelled by ``families`` (n,) ->
    (sorted family names, (F, d) centroids)."""
    names = sorted(set(families))
    labels = np.asarray(families)
    emb = np.asarray(text_emb, np.float64)
    return names, np.stack([emb[labels == f].mean(axis=0) for f in names])


def retrieve_family(motion_emb: np.ndarray, names: list[str], centroids: np.ndarray) -> list[str]:
    """The family whose caption centroid is nearest (Euclidean) to each motion embedding (m, d)."""
    d = euclidean_distance_matrix(np.asarray(motion_emb, np.float64), centroids)
    return [names[i] for i in d.argmin(axis=1)]


def per_family_top1(truth: list[str], predicted: list[str]) -> dict[str, float]:
    """{family: fraction of its items predicted as itself}, for every family in ``truth``."""
    out: dict[str, list[bool]] = {}
    for t, p in zip(truth, predicted, strict=True):
        out.setdefault(t, []).append(t == p)
    return {f: float(np.mean(v)) for f, v in sorted(out.items())}
