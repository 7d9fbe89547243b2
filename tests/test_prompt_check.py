"""bench/prompt_check.py on a tiny MDM: one prompt, N motions per model, each retrieved to a family by the
shipped evaluator and rated for joint-limit frames; the JSON's counts agree with its per-motion rows and with
the motions `generate` makes from the same seed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench, train_tiny_mdm

REPO = Path(__file__).resolve().parents[1]
EVALUATOR = REPO / "checkpoints" / "evaluator.pt"
PROMPTS = ["a robot waves", "a robot squats"]


def _bench():
    mod = load_bench("prompt_check")
    return mod


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    if not EVALUATOR.is_file():
        pytest.skip("shipped checkpoints/evaluator.pt is needed")
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    tmp = tmp_path_factory.mktemp("prompt_check")
    cfg, clips, cache = train_tiny_mdm(tmp, PROMPTS)
    fams = ["wave_one_hand", "squat"]
    write_dataset(tmp / "ds", [Clip(c.features, [p], "train", {"clip_id": f"c{k}", "family": f})
                               for k, (c, p, f) in enumerate(zip(clips, PROMPTS, fams))], {})  # fmt: skip
    return {"mdm": cfg.out, "cache": str(cache), "ds": str(tmp / "ds"), "tmp": tmp}


def test_prompt_check_rows(setup):
    from robotmdm.learn.diffusion.generate import generate

    out = setup["tmp"] / "pc.json"
    argv = ["--dataset", setup["ds"], "--prompt", PROMPTS[0], "--family", "wave_one_hand", "--samples", "3",
            "--seconds", "1", "--steps", "3", "--models", f"a={setup['mdm']},b={setup['mdm']}",
            "--evaluator", str(EVALUATOR), "--text-cache", setup["cache"], "--no-encoder",
            "--out", str(out)]  # fmt: skip
    assert _bench().main(argv) == 0
    doc = json.loads(out.read_text())
    assert set(doc["rows"]) == {"a", "b"}
    a, b = doc["rows"]["a"], doc["rows"]["b"]
    assert len(a["per_motion"]) == 3 and sum(a["families"].values()) == 3
    assert set(a["families"]) <= {"wave_one_hand", "squat"}
    hits = [m["family"] == "wave_one_hand" for m in a["per_motion"]]
    assert a["hit_rate"] == pytest.approx(np.mean(hits))
    motions = generate(setup["mdm"], [PROMPTS[0]], seconds=1.0, samples=3, seed=0, steps=3,
                       text_cache=setup["cache"], allow_encoder=False)  # fmt: skip
    rates = [float(m.meta["joint_limit_violation"]) for m in motions]
    assert [m["joint_limit_violation"] for m in a["per_motion"]] == pytest.approx(rates)
    assert a["joint_limit_violation_max"] == pytest.approx(max(rates))
    assert b["per_motion"] == a["per_motion"]  # same checkpoint, same seed: the same motions


def test_prompt_check_bad_family(setup):
    argv = ["--dataset", setup["ds"], "--prompt", PROMPTS[0], "--family", "juggling", "--models",
            f"a={setup['mdm']}", "--evaluator", str(EVALUATOR), "--text-cache", setup["cache"], "--no-encoder",
            "--out", str(setup["tmp"] / "x.json")]  # fmt: skip
    from robotmdm.robot.errors import InputError

    with pytest.raises(InputError, match="juggling"):
        _bench().main(argv)
