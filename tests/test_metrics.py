"""HumanML3D-protocol metrics on hand-made embeddings, and the evaluator's training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robotmdm.learn.evaluation import metrics as M
from robotmdm.learn.evaluation.evaluator import (
    Evaluator,
    EvaluatorConfig,
    TrainEvaluatorConfig,
    contrastive_margin_loss,
    evaluate_sets,
    load_evaluator,
    train_evaluator,
)
from robotmdm.robot.errors import InputError


def test_distance_matrix():
    a = np.array([[0.0, 0.0], [3.0, 4.0]])
    np.testing.assert_allclose(M.euclidean_distance_matrix(a, a), [[0, 5], [5, 0]], atol=1e-12)


def test_fid_identical_and_shifted_gaussians():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 8))
    assert abs(M.fid(x, x)) < 1e-6
    shift = np.array([1.0, -2.0, 0.5, 0, 0, 0, 0, 3.0])
    # Equal covariances: FID = |mu1 - mu2|^2 exactly (the trace terms cancel).
    assert M.fid(x, x + shift) == pytest.approx(shift @ shift, rel=1e-6)
    # Analytic Gaussians: S1 = I, S2 = 4 I -> tr(I + 4I - 2 * 2I) = e.
    e = 5
    assert M.frechet_distance(np.zeros(e), np.eye(e), np.ones(e), 4 * np.eye(e)) == pytest.approx(e + e)
    # Singular covariances fall back to the regularised square root.
    z = np.zeros((10, 3))
    assert M.fid(z, z) == pytest.approx(0.0, abs=1e-4)


def test_r_precision_aligned_and_random():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(96, 16))
    np.testing.assert_allclose(M.r_precision(t, t + 1e-3 * rng.normal(size=t.shape)), [1, 1, 1])
    # Unrelated embeddings: chance level k / 32.
    m = rng.normal(size=(32 * 200, 16))
    top = M.r_precision(rng.normal(size=m.shape), m, rng=rng)
    np.testing.assert_allclose(top, np.array([1, 2, 3]) / 32, atol=0.01)
    # Incomplete last batch is dropped; fewer than 32 pairs is an error.
    assert M.r_precision(t[:40], t[:40]).shape == (3,)
    with pytest.raises(InputError, match="at least 32"):
        M.r_precision(t[:31], t[:31])


def test_r_precision_known_ranks():
    # Motion i is nearest to text (i + 1) % 32 and second-nearest to its own: top1 0, top2 1.
    n = 32
    angles = 2 * np.pi * np.arange(n) / n
    texts = np.stack([np.cos(angles), np.sin(angles)], 1)
    motions = np.stack([np.cos(angles + 0.6 * 2 * np.pi / n), np.sin(angles + 0.6 * 2 * np.pi / n)], 1)
    np.testing.assert_allclose(M.r_precision(texts, motions), [0, 1, 1])


def test_multimodal_distance_diversity_multimodality():
    t = np.zeros((4, 3))
    m = np.array([[3.0, 4, 0], [0, 0, 1], [0, 2, 0], [0, 0, 0]])
    assert M.multimodal_distance(t, m) == pytest.approx((5 + 1 + 2 + 0) / 4)
    # Points alternating on two antipodal poles at distance 2: pair distances are 0 or 2, mean over
    # random pairs ~ 2 * P(different pole) = 2 * 1/2.
    rng = np.random.default_rng(0)
    poles = np.array([[1.0, 0], [-1.0, 0]])[np.arange(20000) % 2]
    vals = [M.diversity(poles, 300, rng) for _ in range(200)]
    assert np.mean(vals) == pytest.approx(1.0, abs=0.02)
    # A regular simplex: every pair of distinct vertices at distance sqrt(2) (unit basis vectors).
    assert M.diversity(np.eye(300), 300, np.random.default_rng(1)) <= np.sqrt(2)
    # MultiModality: each text's generations on a circle of radius r around a centre; the distance of
    # a random pair of distinct points is not needed: all generations identical -> 0; shifted halves -> known.
    same = np.repeat(np.arange(5.0)[:, None, None], 20, axis=1) * np.ones((5, 20, 4))
    assert M.multimodality(same, 10, rng) == 0.0
    two = np.zeros((3, 10, 2))
    two[:, :, 0] = np.arange(10)  # generations on a line
    a = M.multimodality(two, 10, np.random.default_rng(2))
    r = np.random.default_rng(2)
    ia, ib = r.choice(10, 10, replace=False), r.choice(10, 10, replace=False)
    assert a == pytest.approx(np.abs(ia - ib).mean())
    with pytest.raises(InputError):
        M.diversity(np.eye(10), 300)


def test_confidence_interval_and_replicate():
    mean, half = M.confidence_interval(np.array([1.0, 2.0, 3.0, 4.0]))
    assert mean == 2.5 and half == pytest.approx(1.96 * np.std([1, 2, 3, 4]) / 2)
    out = M.replicate(lambda rng: {"x": float(rng.normal())}, replications=400, seed=0)
    assert abs(out["x"][0]) < 3 * out["x"][1] and out["x"][1] == pytest.approx(1.96 / 20, rel=0.15)


def test_protocol_metrics_dataset_row():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(320, 8))
    m = t + 0.01 * rng.normal(size=t.shape)
    res = M.protocol_metrics(t, m, m, rng, mm_emb=rng.normal(size=(4, 12, 8)))
    assert res["r_precision_top3"] == 1.0 and abs(res["fid"]) < 1e-6 and res["multimodal_dist"] < 0.05
    assert set(res) >= {"diversity", "multimodality", "r_precision_top1"}


def test_margin_loss_zero_when_separated():
    t = torch.tensor([[0.0, 0], [100.0, 0]])
    assert float(contrastive_margin_loss(t, t.clone(), torch.tensor([0, 1]), 10.0)) == 0.0
    # Same caption: not a negative even if close.
    assert float(contrastive_margin_loss(t[:1].repeat(2, 1), t[:1].repeat(2, 1), torch.tensor([0, 0]), 10.0)) == 0.0


def test_train_evaluator_learns_and_round_trips(tmp_path):
    from test_mdm import CAPTIONS, fake_cache, synthetic_clips

    fake_cache(tmp_path / "texts.npz")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = TrainEvaluatorConfig(
            out=str(tmp_path / "ev.pt"),
            text_cache=str(tmp_path / "texts.npz"),
            allow_encoder=False,
            minutes=None,
            max_steps=120,
            batch_size=8,
            lr=1e-3,
            model=EvaluatorConfig(hidden=32, embed_dim=16, max_frames=90),
        )
        res = train_evaluator(cfg, clips=synthetic_clips())
        assert np.mean(res["losses"][-10:]) < 0.5 * np.mean(res["losses"][:10])
        ev, card = load_evaluator(cfg.out)
        assert card["steps"] == 120
        clips = synthetic_clips()
        from robotmdm.learn.diffusion.text_encoder import TextEmbedder

        emb = TextEmbedder(cfg.text_cache, allow_encoder=False).embed(CAPTIONS)
        z = ev.embed_motions([c.features for c in clips])
        assert z.shape == (4, 16)
        # Each motion is nearest to its own caption after training.
        d = M.euclidean_distance_matrix(z, ev.embed_texts(emb))
        assert (d.argmin(1) == np.arange(4)).mean() >= 0.75
        reps = 8
        text = np.repeat(emb, 8, axis=0)
        motions = [c.features for c in clips for _ in range(8)]
        out = evaluate_sets(ev, text, motions, motions, replications=reps)
        assert out["fid"][0] == pytest.approx(0.0, abs=1e-3) and 0 <= out["r_precision_top3"][0] <= 1
    finally:
        torch.set_num_threads(n)


def test_evaluator_masks_padding():
    torch.manual_seed(0)
    ev = Evaluator(EvaluatorConfig(hidden=16, embed_dim=8)).eval()
    a = np.random.default_rng(0).normal(size=(64, 47)).astype(np.float32)
    b = np.random.default_rng(1).normal(size=(100, 47)).astype(np.float32)
    alone = ev.embed_motions([a])
    np.testing.assert_allclose(ev.embed_motions([a, b])[0], alone[0], atol=1e-5)
