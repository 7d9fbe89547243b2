"""The held-out paraphrase set, its family retrieval, and generate's nearest-caption report."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import load_bench

from robotmdm.learn.diffusion.caption_index import CaptionIndex, caption_index_path, prompt_familiarity
from robotmdm.learn.evaluation.paraphrases import (
    FamilyRetriever,
    family_centroids,
    load_paraphrases,
    load_unrelated,
    per_family_top1,
    retrieve_family,
    retrieve_family_nearest,
)
from robotmdm.robot.errors import InputError
from robotmdm.robot.library import FAMILIES, LibraryConfig, build_library
from robotmdm.robot.library.caption_language import families_that_can_caption

REPO = Path(__file__).resolve().parents[1]


def test_every_family_has_held_out_prompts_unlike_the_library_captions():
    para = load_paraphrases()
    assert set(para) == set(FAMILIES)
    assert all(len(p) >= 4 and len(set(p)) == len(p) for p in para.values())
    unrelated = load_unrelated()
    assert len(unrelated) >= 20 and not set(unrelated) & {p for v in para.values() for p in v}
    # Not only the captions of one built library: no draw of any template may render a held-out prompt.
    producible = {p: fams for v in para.values() for p in v if (fams := families_that_can_caption(p))}
    assert not producible, f"held-out prompts that a caption template can render: {producible}"


def test_caption_patterns_accept_every_library_caption_and_reject_others():
    """The check above can fail: every caption of a built library matches its own family's pattern,
    and a sentence one word away from a template does not."""
    clips = build_library(LibraryConfig(n_clips=4 * len(FAMILIES), workers=1))
    for clip in clips:
        for caption in clip.captions:
            assert clip.meta["family"] in families_that_can_caption(caption), caption
    assert families_that_can_caption("a man looks around curiously") == ["look_around"]
    assert families_that_can_caption("a person waves") == ["wave_one_hand"]
    assert families_that_can_caption("a man looks around curiously twice") == []
    assert families_that_can_caption("a cat looks around curiously") == []


def test_family_retrieval_by_nearest_centroid():
    emb = np.array([[0.0, 0.0], [0.0, 2.0], [10.0, 0.0], [10.0, 2.0]])
    names, cent = family_centroids(emb, ["a", "a", "b", "b"])
    assert names == ["a", "b"] and np.allclose(cent, [[0, 1], [10, 1]])
    pred = retrieve_family(np.array([[1.0, 1.0], [9.0, 0.0], [4.0, 1.0]]), names, cent)
    assert pred == ["a", "b", "a"]
    assert per_family_top1(["a", "b", "b"], pred) == {"a": 1.0, "b": 0.5}


def test_nearest_caption_retrieval_respects_a_family_of_several_clusters():
    # Family a has two clusters (x = 0 and x = 20), so its centroid (10, 0.5) lies between them; b sits at x = 12.
    emb = np.array([[0.0, 0.0], [0.0, 1.0], [20.0, 0.0], [20.0, 1.0], [12.0, 0.0], [12.0, 1.0]])
    fam = ["a", "a", "a", "a", "b", "b"]
    motions = np.array([[19.0, 0.5], [12.5, 0.5], [0.5, 0.5]])
    assert FamilyRetriever(emb, fam, "centroid")(motions) == ["b", "b", "a"]  # the centroid rule misses the first
    assert FamilyRetriever(emb, fam, "nearest", k=2)(motions) == ["a", "b", "a"]
    # k larger than a family's caption count averages over all of them: b's mean distance from (12.5, .5) is ~0.71.
    assert retrieve_family_nearest(motions[1:2], emb, fam, k=10) == ["b"]
    with pytest.raises(ValueError, match="rule"):
        FamilyRetriever(emb, fam, "median")
    with pytest.raises(ValueError, match="k must"):
        retrieve_family_nearest(motions, emb, fam, k=0)


def test_unknown_prompt_is_warned_once_however_often_it_repeats(capsys):
    """generate_for_prompts repeats prompts (one entry per motion): the warning comes once per distinct prompt."""
    rng = np.random.default_rng(1)
    v = rng.normal(size=(4, 384)).astype(np.float32)
    index = CaptionIndex([f"caption {i}" for i in range(4)], v)
    far = rng.normal(size=(1, 384))
    prompts = ["a cat jumps", "a robot waves", "a cat jumps"]
    info = prompt_familiarity(prompts, np.concatenate([far, v[[2]], far]), index, threshold=0.5)
    assert [i["prompt_known"] for i in info] == [False, True, False]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'a cat jumps' is far from every training caption" in err[0]


def test_caption_index_round_trip_nearest_and_warning(tmp_path, capsys):
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 384)).astype(np.float32)
    texts = [f"caption {i}" for i in range(5)]
    path = CaptionIndex(texts, v).save(tmp_path / "m.pt.captions.npz")
    assert caption_index_path(tmp_path / "m.pt") == path
    assert caption_index_path(tmp_path / "other.pt") is None
    (tmp_path / "captions.npz").write_bytes(path.read_bytes())
    assert caption_index_path(tmp_path / "other.pt") == tmp_path / "captions.npz"
    index = CaptionIndex.load(path)
    near = index.nearest(v[[3]] * 2.0, 2)[0]
    assert near[0][0] == "caption 3" and near[0][1] == pytest.approx(1.0, abs=1e-3) and near[1][1] < near[0][1]
    far = rng.normal(size=(1, 384))
    info = prompt_familiarity(["known", "far"], np.concatenate([v[[1]], far]), index, threshold=0.5)
    assert info[0]["prompt_known"] and not info[1]["prompt_known"]
    assert info[0]["nearest_captions"][0][0] == "caption 1"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'far'" in err[0] and "far from every training caption" in err[0]
    assert prompt_familiarity(["x"], far, None)[0]["prompt_cosine"] is None
    with pytest.raises(InputError, match="not a caption index"):
        CaptionIndex.load(tmp_path / "missing.npz")


def _paraphrase_eval():
    mod = load_bench("paraphrase_eval")
    return mod


def test_training_caption_control_draws_distinct_captions_of_each_family():
    mod = _paraphrase_eval()
    clip = lambda fam, caps: SimpleNamespace(meta={"family": fam}, captions=caps)  # noqa: E731
    train = [clip("a", ["a1", "a2"]), clip("a", ["a2", "a3"]), clip("b", ["b1", "b2"]), clip(None, ["x"])]
    got = mod.training_caption_prompts(train, ["a", "b"], 2, seed=0)
    assert set(got) == {"a", "b"} and len(set(got["a"])) == 2 and set(got["a"]) <= {"a1", "a2", "a3"}
    assert set(got["b"]) == {"b1", "b2"}
    assert got == mod.training_caption_prompts(train, ["a", "b"], 2, seed=0)  # the seed fixes the draw
    with pytest.raises(InputError, match="family 'b' has 2 training captions"):
        mod.training_caption_prompts(train, ["a", "b"], 3, seed=0)
