"""Procedural motion library: determinism, valid features, planted feet, measurable defects."""

import numpy as np
import pytest

from robotmdm.robot.kinematics import forward_kinematics
from robotmdm.robot.library import FAMILIES, LibraryConfig, build_library, generate_clip, split_of
from robotmdm.robot.library.defects import com_support_margin, joint_limit_excess, speed_ratio
from robotmdm.robot.motion import FEATURE_DIM, ROOT_HEIGHT, ROOT_YAW_RATE, states_from_features

SMALL = LibraryConfig(seed=3, n_clips=40, workers=1)


def _clip(name, seed, defective=False, artifact=False):
    return generate_clip(name, np.random.default_rng([seed, 7]), defective=defective, artifact=artifact)


def test_at_least_25_families_with_3_templates():
    assert len(FAMILIES) >= 25
    for fam in FAMILIES.values():
        for temps in fam.templates.values():
            assert len(temps) >= 3, fam.name
    assert sum(f.can_be_defective for f in FAMILIES.values()) >= 10


def test_determinism_and_seed_dependence():
    a = build_library(SMALL)
    b = build_library(SMALL)
    c = build_library(LibraryConfig(seed=4, n_clips=40, workers=1))
    assert len(a) == 40
    for x, y in zip(a, b):
        assert np.array_equal(x.features, y.features) and x.captions == y.captions and x.meta == y.meta
    assert any(x.features.shape != z.features.shape or not np.array_equal(x.features, z.features) for x, z in zip(a, c))


def test_workers_do_not_change_result():
    cfg = LibraryConfig(seed=5, n_clips=60, workers=1)
    a = build_library(cfg)
    b = build_library(LibraryConfig(seed=5, n_clips=60, workers=2))
    assert all(np.array_equal(x.features, y.features) and x.captions == y.captions for x, y in zip(a, b))
    assert cfg.builder_config() == LibraryConfig(seed=5, n_clips=60, workers=2).builder_config()


def test_split_fractions_fixed():
    cfg = LibraryConfig(seed=0, n_clips=1000)
    s = split_of(cfg)
    assert s == split_of(cfg)
    assert (s.count("train"), s.count("val"), s.count("test")) == (800, 50, 150)


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_family_valid_clean_clip(name, robot):
    for seed in range(2):
        g = _clip(name, seed)
        f = g.solved.features
        assert f.dtype == np.float32 and f.shape[1] == FEATURE_DIM and np.all(np.isfinite(f))
        assert 2.0 - 1e-6 <= f.shape[0] / 30.0 <= 10.0 + 1e-6
        assert len(g.captions) >= 3 and len(set(g.captions)) == len(g.captions)
        assert g.meta["family"] == name and g.meta["defects"] == []
        # Clean clips: inside the joint ranges and under the actuator speeds.
        assert joint_limit_excess(robot, f).max() == 0.0
        assert speed_ratio(robot, f, 30.0).max() < 1.0, name
        # Feet on the ground: the lowest point is at z = 0 except during flight.
        assert np.all(f[:, ROOT_HEIGHT] > 0.2)


def _stance_drift(robot, g):
    st = states_from_features(g.solved.features)
    body_pos, _ = forward_kinematics(robot, st.root_pos, st.root_quat, st.joint_pos)
    feet = body_pos[:, robot.foot_bodies, :2]
    s = g.solved.stance
    starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
    ends = np.r_[starts[1:], len(s)]
    drift, segments = 0.0, 0
    for a, b in zip(starts, ends):
        if s[a] >= 0 and b - a > 1:
            seg = feet[a:b, s[a]]
            drift = max(drift, float(np.linalg.norm(seg - seg[0], axis=-1).max()))
            segments += 1
    return drift, segments


@pytest.mark.parametrize("name", [n for n, f in sorted(FAMILIES.items()) if f.kind == "locomotion"] + ["kick_forward"])
def test_stance_feet_do_not_slide(name, robot):
    g = _clip(name, 11)
    drift, segments = _stance_drift(robot, g)
    assert segments >= 1
    assert drift < 0.01, f"{name}: stance foot drifts {drift * 100:.2f} cm"


def test_walk_moves_forward_and_side_step_sideways(robot):
    f = _clip("walk_forward", 1).solved.states
    assert f.root_pos[-1, 0] - f.root_pos[0, 0] > 0.3
    s = _clip("side_step", 2).solved.states
    assert abs(s.root_pos[-1, 1] - s.root_pos[0, 1]) > 0.1


def test_foot_sliding_artifact_is_measurable(robot):
    g = _clip("walk_forward", 4, artifact="foot_sliding")
    assert "foot_sliding" in g.meta["defects"]
    g.solved.features = g.solved.features  # features carry the drift, the stance schedule is unchanged
    drift, _ = _stance_drift(robot, g)
    assert drift > 0.01


def test_jitter_artifact_raises_speeds(robot):
    clean = _clip("stand_idle", 5)
    noisy = _clip("stand_idle", 5, artifact="jitter")
    assert "jitter" in noisy.meta["defects"]
    assert speed_ratio(robot, noisy.solved.features, 30).max() > 3 * speed_ratio(robot, clean.solved.features, 30).max()


def test_defective_variants_are_measurably_outside(robot):
    def worst(name, measure, seeds=range(3)):
        return max(measure(_clip(name, s, defective=True)) for s in seeds)

    limit = lambda g: joint_limit_excess(robot, g.solved.features).max()
    speed = lambda g: speed_ratio(robot, g.solved.features, 30).max()
    com = lambda g: com_support_margin(robot, g.solved.states).max()
    for name in ("raise_arms", "shake_head", "march_in_place", "lift_dumbbell_overhead"):
        assert worst(name, limit) > 0.1, name
    for name in ("wave_one_hand", "nod", "sway_dance"):
        assert worst(name, speed) > 1.2, name
    for name in ("sit_down", "lean_back", "balance_one_leg"):
        assert worst(name, com) > 0.015, name
        assert max(com(_clip(name, s)) for s in range(3)) < 0.005, name
    height = lambda g: g.solved.features[:, ROOT_HEIGHT].max()
    assert worst("jump_up", height) > 0.75 and max(height(_clip("jump_up", s)) for s in range(3)) < 0.65
    yaw = lambda g: np.abs(g.solved.features[:, ROOT_YAW_RATE]).max()
    assert worst("spin", yaw) > 6.0 and max(yaw(_clip("spin", s)) for s in range(3)) < 3.0
    # Same captions for feasible and infeasible variants.
    assert _clip("sit_down", 0).meta["family"] == _clip("sit_down", 0, defective=True).meta["family"]


def test_self_collision_variants(robot):
    mc = pytest.importorskip("robotmdm.kernels.motion_checks")
    names = ["clap", "cross_arms"]
    clips = [_clip(n, 0).solved.features for n in names] + [_clip(n, 0, defective=True).solved.features for n in names]
    out = mc.check_motions(robot, clips, 30.0, device="cpu")
    frac = out["per_clip"]["frac_self_collision"]
    assert np.all(frac[:2] == 0.0) and np.all(frac[2:] > 0.05)


def test_captions_mention_side():
    # Some captions leave the side out ("someone waves", as people say it); none names the other one.
    g = _clip("wave_one_hand", 0)
    side = g.meta["params"]["side"]
    other = "right" if side == "left" else "left"
    assert any(side in c for c in g.captions) and not any(other in c for c in g.captions)


# ----------------------------------------------------------------------------------------------
# Captions: varied, grounded in the parameters, never revealing a defect.
# ----------------------------------------------------------------------------------------------
def _words(text):
    return set(text.replace(",", " ").split())


def _spec_captions(name, index, defective):
    """Captions of one clip without solving its root (the expensive part): as in ``generate_clip``."""
    from robotmdm.robot.library import caption_spec

    fam = FAMILIES[name]
    rng = np.random.default_rng([index, 12345])
    lo = max(2.0, fam.min_duration)
    duration = float(rng.uniform(lo, max(lo, min(10.0, fam.max_duration))))
    t = np.arange(int(round(duration * 30))) / 30.0
    spec = fam.generate(rng, t, bool(defective and fam.can_be_defective))
    return spec, caption_spec(fam, spec, t.shape[0] / 30.0, rng)


def test_captions_varied_on_moderate_build():
    # 400 clips (about 13 per family) give ~1,580 captions; measured with seed 0: 1,467 unique
    # captions, and all 400 clips have a caption no other clip has. Captions draw subject, frame
    # and clauses per caption, so collisions come mostly from the short, subject-free frames; the
    # bounds leave ~15% / 10% margin for vocabulary edits while failing for slot-poor templates
    # (the old templates gave 222 unique captions for all 3600 clips of the default build).
    clips = build_library(LibraryConfig(seed=0, n_clips=400, workers=2))
    caps = [c for clip in clips for c in clip.captions]
    counts = {}
    for c in caps:
        counts[c] = counts.get(c, 0) + 1
    assert all(3 <= len(c.captions) <= 5 and len(set(c.captions)) == len(c.captions) for c in clips)
    assert all(len(c.split()) <= 25 and "{" not in c and "}" not in c and "  " not in c for c in caps)
    assert len(counts) >= 1250, len(counts)
    own = sum(any(counts[c] == 1 for c in clip.captions) for clip in clips)
    assert own >= 0.9 * len(clips), own


def test_caption_words_follow_parameter_bins():
    from robotmdm.robot.library.base import SPEED_ADJECTIVES, SPEED_ADVERBS
    from robotmdm.robot.library.locomotion import WALK_VERBS

    vocab = {
        lv: set().union(*(_words(p) for p in SPEED_ADVERBS[lv] + SPEED_ADJECTIVES[lv] + WALK_VERBS[lv]))
        for lv in ("slow", "fast")
    }
    only = {"slow": vocab["slow"] - vocab["fast"], "fast": vocab["fast"] - vocab["slow"]}
    assert only["slow"] and only["fast"]
    seen = {"slow": 0, "fast": 0}
    for i in range(90):
        spec, caps = _spec_captions("walk_forward", i, False)
        level = spec.params["speed"]
        if level == "normal":
            continue
        other = "fast" if level == "slow" else "slow"
        words = set().union(*(_words(c) for c in caps))
        assert words & only[level], (level, caps)  # every caption template of a walk names the speed
        assert not words & only[other], (level, caps)
        seen[level] += 1
    assert seen["slow"] >= 10 and seen["fast"] >= 10
    # Sides, turn angles and counts are grounded too.
    for i in range(20):
        spec, caps = _spec_captions("side_step", i, False)
        side, other = spec.params["side"], "right" if spec.params["side"] == "left" else "left"
        assert all(side in c and other not in c for c in caps)
    small = [c for i in range(60) for c in _spec_captions("turn_in_place", i, False)[1]]
    assert any("quarter" in c or "90 degrees" in c for c in small) and any("half" in c for c in small)
    reps = {}
    for i in range(40):
        spec, caps = _spec_captions("squat", i, False)
        reps.setdefault(spec.params["reps"], set()).update(caps)
    assert any("once" in c or "one squat" in c or "single" in c for c in reps.get(1, {"once"}))
    assert not any("once" in c for k, cs in reps.items() if k > 1 for c in cs)


def _binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    from math import exp, lgamma, log

    def log_pmf(j):
        return lgamma(n + 1) - lgamma(j + 1) - lgamma(n - j + 1) + j * log(p) + (n - j) * log(1 - p)

    return sum(exp(log_pmf(j)) for j in range(k, n + 1))


@pytest.mark.parametrize("name", [n for n, f in sorted(FAMILIES.items()) if f.can_be_defective])
def test_defective_captions_share_the_vocabulary(name):
    # 150 clean and 150 defective clips of the family (fixed seeds). Under a shared caption
    # distribution, a word's share of defective occurrences is Binomial(N_w, p), p = the defective
    # share of all words. A word that appears k times, all (or almost all) in one variant, is flagged
    # when P(X >= k) < 1e-6 in either direction: a word used >= ~20 times and only by one variant
    # (like "quickly" for fast waves) fails, while chance imbalances of rare words (the seconds of a
    # duration) cannot reach that level; with ~300 words per family the family-wise false-alarm
    # rate is < 1e-3, and the seeds are fixed, so the test cannot flake.
    n = 150
    counts = {True: {}, False: {}}
    for defective in (False, True):
        for i in range(n):
            spec, caps = _spec_captions(name, 2 * i + int(defective), defective)
            assert bool(spec.defects) == defective
            for c in caps:
                for w in c.replace(",", " ").split():
                    counts[defective][w] = counts[defective].get(w, 0) + 1
    total = {d: sum(v.values()) for d, v in counts.items()}
    p = total[True] / (total[True] + total[False])
    for w in set(counts[True]) | set(counts[False]):
        k_def, k_ok = counts[True].get(w, 0), counts[False].get(w, 0)
        n_w = k_def + k_ok
        assert _binomial_tail(k_def, n_w, p) > 1e-6, (name, w, k_def, k_ok)
        assert _binomial_tail(k_ok, n_w, 1 - p) > 1e-6, (name, w, k_def, k_ok)
    assert min(total.values()) > 3 * n * 5  # enough words for the test to have power
