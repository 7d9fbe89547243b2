"""learn/evaluation/sides.py against the procedural library's own parameters (the trusted reference: the side each
clip was built with)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import load_bench

from robotmdm.learn.evaluation.sides import ARM_JOINTS, LEG_JOINTS, RULES, side_named_in, side_of_motion
from robotmdm.robot.description import load_robot
from robotmdm.robot.library import FAMILIES, generate_clip
from robotmdm.robot.mirror import mirror_features


def test_the_rules_read_the_robots_limbs():
    names = load_robot().joint_names
    for side in ("left", "right"):
        arm = [names[i] for i in ARM_JOINTS[side]]
        assert arm == [f"{side}_shoulder_pitch", f"{side}_shoulder_roll", f"{side}_shoulder_yaw", f"{side}_elbow"]
        assert [names[i] for i in LEG_JOINTS[side]] == [f"{side}_hip_pitch", f"{side}_knee"]
    assert set(RULES) <= set(FAMILIES)


@pytest.mark.parametrize("family", sorted(RULES))
def test_every_side_of_every_family_reads_as_built(family):
    seen, checked = set(), 0
    rng = np.random.default_rng(7)
    for _ in range(16):
        clip = generate_clip(family, rng, defective=False, artifact=False)
        p = clip.meta["params"]
        if p.get("both"):  # both arms: no side to read
            continue
        f = clip.solved.features
        assert side_of_motion(f, family) == p["side"], (family, p)
        other = "left" if p["side"] == "right" else "right"
        assert side_of_motion(mirror_features(f), family) == other, (family, p)
        seen.add(p["side"])
        checked += 1
    assert seen == {"left", "right"} and checked >= 6, (family, seen, checked)


def test_side_named_in_captions():
    assert side_named_in("a person kicks with the left foot") == "left"
    assert side_named_in("someone spins around counterclockwise") == "left"
    assert side_named_in("someone spins around anti-clockwise") == "left"
    assert side_named_in("a man turns clockwise twice") == "right"
    assert side_named_in("the woman waves her Right hand") == "right"
    assert side_named_in("a person waves") is None
    assert side_named_in("steps left, then right") is None
    assert side_named_in("a bright leftover") is None  # words, not substrings


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="no side rule"):
        side_of_motion(np.zeros((10, 47)), "clap")
    with pytest.raises(ValueError, match="expected shape"):
        side_of_motion(np.zeros((10, 46)), "jab")


def test_side_accuracy_bench_picks_prompts_that_name_a_side():
    """bench/side_accuracy.py's prompt choice and scoring on library clips: one-arm variants only, captions that name
    a side, at most N per family, the real clips read as built; accuracy is the share of matches per family."""

    from robotmdm.robot.clip import Clip

    bench = load_bench("side_accuracy")
    rng = np.random.default_rng(3)
    clips = []
    for family in ("raise_arms", "spin", "clap"):
        for _ in range(6):
            g = generate_clip(family, rng, defective=False, artifact=False)
            clips.append(Clip(g.solved.features, g.captions, "test", g.meta))
    items = bench.side_prompts(clips, per_family=3)
    assert {it["family"] for it in items} <= {"raise_arms", "spin"} and 2 <= len(items) <= 6
    for it in items:
        src = next(c for c in clips if c.captions[0] == it["prompt"])
        assert not src.meta["params"].get("both") and side_named_in(it["prompt"]) is not None
        assert it["read"]["real"] == it["side"] == src.meta["params"]["side"]
    fake = [dict(it, read={"model": "left" if k % 2 else "right"}) for k, it in enumerate(items)]
    acc = bench.per_family_accuracy(fake, "model")
    for fam, a in acc.items():
        mine = [it["read"]["model"] == it["side"] for it in fake if it["family"] == fam]
        assert a == pytest.approx(sum(mine) / len(mine))
    assert bench.per_family_accuracy(items, "real") == {f: 1.0 for f in acc}
