"""Text-to-motion metrics of the HumanML3D protocol (Guo et al. 2022, "Generating Diverse and Natural
3D Human Motions from Text", Sec. 5), computed on evaluator embeddings.

All functions take plain numpy arrays of embeddings (rows = samples) and a numpy Generator where
randomness enters. Distances are Euclidean.

- R-precision (top-k): the motions are split into batches of 32 (an incomplete last batch is
  dropped, as in the reference protocol); within a batch, each motion ranks the 32 texts (its own
  and 31 others) by distance; top-k accuracy = fraction whose own text is among the k nearest.
- FID: Frechet distance between Gaussians fitted to two embedding sets,
  |mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2)).
- MultiModal distance: mean distance between each motion and its own text.
- Diversity: mean distance between 300 random pairs of motions (two index sets drawn without
  replacement).
- MultiModality: per text, 10 random pairs among its 10-30 generations; mean distance over texts.
- Confidence intervals: each metric is computed R times (default 20) and reported as
  mean +- 1.96 std / sqrt(R).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

import numpy as np
from scipy import linalg

from robotmdm.robot.errors import InputError

R_PRECISION_BATCH = 32
DIVERSITY_PAIRS = 300
MULTIMODALITY_PAIRS = 10


def euclidean_distance_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """D[i, j] = |a_i - b_j| for a (n, e), b (m, e): (n, m)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d2 = (a**2).sum(1)[:, None] - 2.0 * a @ b.T + (b**2).sum(1)[None, :]
    return np.sqrt(np.maximum(d2, 0.0))


def r_precision(
    text_emb: np.ndarray,
    motion_emb: np.ndarray,
    top_k: int = 3,
    batch_size: int = R_PRECISION_BATCH,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Top-1 .. top-k retrieval accuracy, shape (top_k,). Row i of both arrays is a matched pair.

    With ``rng`` the pairs are shuffled before batching (one replication of the protocol).
    """
    text_emb, motion_emb = np.asarray(text_emb), np.asarray(motion_emb)
    if text_emb.shape != motion_emb.shape:
        raise InputError(f"r_precision: text {text_emb.shape} and motion {motion_emb.shape} embeddings differ")
    n = text_emb.shape[0]
    if n < batch_size:
        raise InputError(f"r_precision: needs at least {batch_size} pairs, got {n}")
    order = rng.permutation(n) if rng is not None else np.arange(n)
    hits = np.zeros(top_k)
    count = 0
    for s in range(0, n - batch_size + 1, batch_size):
        idx = order[s : s + batch_size]
        d = euclidean_distance_matrix(motion_emb[idx], text_emb[idx])  # motion i against the batch's texts
        ranks = np.argsort(d, axis=1, kind="stable")
        correct = ranks == np.arange(batch_size)[:, None]
        hits += np.cumsum(correct[:, :top_k], axis=1).sum(axis=0)
        count += batch_size
    return hits / count


def multimodal_distance(text_emb: np.ndarray, motion_emb: np.ndarray) -> float:
    """Mean |f_text_i - f_motion_i| over matched pairs."""
    return float(np.linalg.norm(np.asarray(text_emb, np.float64) - np.asarray(motion_emb, np.float64), axis=1).mean())


def gaussian_stats(emb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (e,) and covariance (e, e) (unbiased, rows = samples)."""
    emb = np.asarray(emb, np.float64)
    if emb.shape[0] < 2:
        raise InputError(f"FID: needs at least 2 embeddings, got {emb.shape[0]}")
    return emb.mean(axis=0), np.cov(emb, rowvar=False)


def frechet_distance(
    mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray, eps: float = 1e-6
) -> float:
    """|mu1 - mu2|^2 + tr(S1 + S2 - 2 sqrtm(S1 S2)) (Frechet distance of two Gaussians)."""
    diff = mu1 - mu2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # singular products are handled below
        covmean = linalg.sqrtm(sigma1 @ sigma2)
    if not np.all(np.isfinite(covmean)):
        # Singular product: regularise both covariances slightly (as the FID reference code does).
        off = np.eye(sigma1.shape[0]) * eps
        covmean = linalg.sqrtm((sigma1 + off) @ (sigma2 + off))
    covmean = np.real(covmean)
    return float(diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(covmean))


def fid(emb_a: np.ndarray, emb_b: np.ndarray) -> float:
    """FID between two embedding sets (e.g. generated motions against the test set)."""
    return frechet_distance(*gaussian_stats(emb_a), *gaussian_stats(emb_b))


def diversity(emb: np.ndarray, pairs: int = DIVERSITY_PAIRS, rng: np.random.Generator | None = None) -> float:
    """Mean |x_i - x_j| over ``pairs`` random pairs (two index sets drawn without replacement)."""
    emb = np.asarray(emb, np.float64)
    if emb.shape[0] < pairs:
        raise InputError(f"diversity: needs at least {pairs} motions, got {emb.shape[0]}")
    rng = rng or np.random.default_rng()
    a = rng.choice(emb.shape[0], pairs, replace=False)
    b = rng.choice(emb.shape[0], pairs, replace=False)
    return float(np.linalg.norm(emb[a] - emb[b], axis=1).mean())


def multimodality(emb: np.ndarray, pairs: int = MULTIMODALITY_PAIRS, rng: np.random.Generator | None = None) -> float:
    """emb (n_texts, n_generations, e): per text, mean distance of ``pairs`` random pairs; mean over texts."""
    emb = np.asarray(emb, np.float64)
    if emb.ndim != 3 or emb.shape[1] < pairs:
        raise InputError(f"multimodality: expected (texts, >= {pairs} generations, e), got {emb.shape}")
    rng = rng or np.random.default_rng()
    a = rng.choice(emb.shape[1], pairs, replace=False)
    b = rng.choice(emb.shape[1], pairs, replace=False)
    return float(np.linalg.norm(emb[:, a] - emb[:, b], axis=-1).mean())


def confidence_interval(values: np.ndarray) -> tuple[float, float]:
    """(mean, 1.96 std / sqrt(R)) over R replications (population std, as the reference protocol)."""
    v = np.asarray(values, np.float64)
    return float(v.mean()), float(1.96 * v.std() / np.sqrt(len(v)))


def replication_runs(
    run_once: Callable[[np.random.Generator], dict[str, float]],
    replications: int = 20,
    seed: int = 0,
    done: Sequence[dict[str, float]] = (),
    on_run: Callable[[int, dict[str, float]], None] | None = None,
) -> list[dict[str, float]]:
    """The metrics of R replications, replication i run with the generator of ``SeedSequence(seed).spawn(R)[i]``.

    That generator is the same for every R > i, so an earlier run's first replications with this seed (``done``, in
    order) stand for replications 0..len(done) - 1 and only the rest run: a cut-off run resumes, a run at R = 10
    extends to R = 20. ``on_run(i, metrics)`` is called after each replication run here (to checkpoint).
    """
    if replications < 1:
        raise InputError(f"replications must be >= 1, got {replications}")
    seeds = np.random.SeedSequence(seed).spawn(replications)
    runs = [dict(r) for r in done[:replications]]
    for i in range(len(runs), replications):
        runs.append(run_once(np.random.default_rng(seeds[i])))
        if on_run is not None:
            on_run(i, runs[-1])
    return runs


def summarize(runs: Sequence[dict[str, float]]) -> dict[str, tuple[float, float]]:
    """{metric: (mean, 95% half-width)} over replications (:func:`confidence_interval`)."""
    return {k: confidence_interval([r[k] for r in runs]) for k in runs[0]}


def replicate(
    run_once: Callable[[np.random.Generator], dict[str, float]], replications: int = 20, seed: int = 0
) -> dict[str, tuple[float, float]]:
    """Run one replication R times with independent generators; {metric: (mean, 95% half-width)}."""
    return summarize(replication_runs(run_once, replications, seed))


def protocol_metrics(
    text_emb: np.ndarray,
    motion_emb: np.ndarray,
    reference_motion_emb: np.ndarray,
    rng: np.random.Generator,
    mm_emb: np.ndarray | None = None,
) -> dict[str, float]:
    """One replication of the table row: R-precision top 1-3, FID, MM-Dist, Diversity (and MModality).

    text_emb/motion_emb: matched (n, e) pairs of one generated set; reference_motion_emb: test-set
    motions for FID; mm_emb: (texts, generations, e) for MultiModality, optional.
    """
    top = r_precision(text_emb, motion_emb, 3, rng=rng)
    out = {
        "r_precision_top1": float(top[0]),
        "r_precision_top2": float(top[1]),
        "r_precision_top3": float(top[2]),
        "fid": fid(motion_emb, reference_motion_emb),
        "multimodal_dist": multimodal_distance(text_emb, motion_emb),
        "diversity": diversity(motion_emb, min(DIVERSITY_PAIRS, len(motion_emb)), rng),
    }
    if mm_emb is not None:
        out["multimodality"] = multimodality(mm_emb, MULTIMODALITY_PAIRS, rng)
    return out
