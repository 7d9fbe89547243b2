"""Held-out paraphrased prompts per library family and the family-retrieval score of generated motions.

``paraphrases.json`` (beside this module) holds prompts written by hand for every family of the
procedural library (robot/library ``FAMILIES``), phrased as a user would (counts, sides, speeds,
synonyms) and never used in training. A generated motion is scored by the evaluator's retrieval
(Euclidean distance in the co-embedding, as the evaluator's R-precision), by one of two rules:

- ``nearest`` (the default since session 16): the family whose k nearest training captions are
  nearest on average, ``argmin_f mean_{j in kNN_f(m)} d(m, t_j)`` (k = 3): "which family's captions
  does the motion match best". A family is a union of variants (raise_arms: forward / sideways /
  overhead x one arm / both), so its captions form several clusters;
- ``centroid`` (sessions 9-15): the family whose mean caption embedding is nearest. The mean of a
  multi-cluster family lies between its clusters, so even the dataset's own test clips of raise_arms
  and swim_strokes were retrieved at 0.56 / 0.61 top-1 (nearest: 0.88 / 1.00).

Top-1 accuracy per family is the fraction of its prompts' motions predicted as it.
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


RETRIEVAL_RULES = ("nearest", "centroid")


def retrieve_family_nearest(motion_emb: np.ndarray, text_emb: np.ndarray, families: list[str], k: int = 3) -> list[str]:
    """The family whose ``k`` nearest captions are nearest on average (Euclidean), for each motion.

    ``motion_emb`` (m, d), ``text_emb`` (n, d) caption embeddings labelled by ``families`` (n,). A family
    with fewer than ``k`` captions is scored over all of them."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    d = euclidean_distance_matrix(np.asarray(motion_emb, np.float64), np.asarray(text_emb, np.float64))
    labels = np.asarray(families)
    names = sorted(set(families))
    score = np.stack([np.sort(d[:, labels == f], axis=1)[:, :k].mean(axis=1) for f in names], axis=1)  # (m, F)
    return [names[i] for i in score.argmin(axis=1)]


class FamilyRetriever:
    """Predicts a motion's family from the evaluator's caption embeddings, by ``rule`` (module docstring)."""

    def __init__(self, text_emb: np.ndarray, families: list[str], rule: str = "nearest", k: int = 3):
        if rule not in RETRIEVAL_RULES:
            raise ValueError(f"retrieval rule must be one of {RETRIEVAL_RULES}, got {rule!r}")
        self.rule, self.k = rule, k
        self.text_emb, self.families = np.asarray(text_emb, np.float64), list(families)
        self.names, self.centroids = family_centroids(self.text_emb, self.families)

    def __call__(self, motion_emb: np.ndarray) -> list[str]:
        if self.rule == "centroid":
            return retrieve_family(motion_emb, self.names, self.centroids)
        return retrieve_family_nearest(motion_emb, self.text_emb, self.families, self.k)


def per_family_top1(truth: list[str], predicted: list[str]) -> dict[str, float]:
    """{family: fraction of its items predicted as itself}, for every family in ``truth``."""
    out: dict[str, list[bool]] = {}
    for t, p in zip(truth, predicted, strict=True):
        out.setdefault(t, []).append(t == p)
    return {f: float(np.mean(v)) for f, v in sorted(out.items())}
