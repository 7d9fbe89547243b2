"""robot/plant_feet.py against the library, whose roots are solved from the stance foot (finalize)."""

import numpy as np
import pytest

from robotmdm.robot import plant_feet as plant_feet_module
from robotmdm.robot.library import LibraryConfig, generate_clip
from robotmdm.robot.library.defects import add_foot_sliding
from robotmdm.robot.motion import JOINT_POS, ROOT_HEIGHT, ROOT_ROT, ROOT_YAW_RATE, states_from_features
from robotmdm.robot.plant_feet import PlantConfig, foot_slide, foot_slide_many, plant_feet, plant_feet_many

FPS = 30.0
CFG = LibraryConfig(min_duration=5.0, max_duration=5.0)


def _clip(family: str, seed: int = 1):
    return generate_clip(family, np.random.default_rng(seed), CFG, defective=False).solved


def test_a_drifting_stand_gets_its_feet_back():
    """The library's foot-sliding artifact drifts a standing clip's root by up to ~0.9 m while its feet
    should stay planted: planting undoes it exactly (both feet on the ground in every frame)."""
    solved = _clip("stand_idle")
    drifted, info = add_foot_sliding(np.random.default_rng(0), solved.states)
    assert foot_slide(drifted, FPS)["planted_speed_mps"] > 0.05
    out, rep = plant_feet(drifted, FPS)
    assert rep["slide_before_mps"] > 0.05 and rep["slide_after_mps"] < 1e-6
    s0, s1 = solved.states, states_from_features(out, FPS)
    np.testing.assert_allclose(s1.root_pos, s0.root_pos, atol=1e-5)
    for cols in (ROOT_HEIGHT, ROOT_YAW_RATE, ROOT_ROT, JOINT_POS):
        np.testing.assert_allclose(out[:, cols], drifted[:, cols], atol=1e-6)  # only the path changes


@pytest.mark.parametrize("family", ["walk_forward", "walk_circle", "turn_in_place", "march_in_place"])
def test_library_motion_keeps_its_path(family):
    """Clips whose root already follows the stance foot change little: the same heading, the root within
    7 cm of its path over 5 s, the distance covered within 5 %."""
    solved = _clip(family)
    out, rep = plant_feet(solved.features, FPS)
    s0, s1 = solved.states, states_from_features(out, FPS)
    shift = np.linalg.norm(s1.root_pos[:, :2] - s0.root_pos[:, :2], axis=1)
    assert shift.max() < 0.07, shift.max()
    np.testing.assert_allclose(out[:, ROOT_YAW_RATE], solved.features[:, ROOT_YAW_RATE], atol=1e-6)
    d0 = np.linalg.norm(s0.root_pos[-1, :2] - s0.root_pos[0, :2])
    d1 = np.linalg.norm(s1.root_pos[-1, :2] - s1.root_pos[0, :2])
    assert abs(d1 - d0) <= 0.05 * d0 + 0.01
    assert rep["slide_after_mps"] <= rep["slide_before_mps"] + 1e-9


def test_a_low_shuffling_step_still_moves_the_root():
    """A walk lowered so that the swing foot never leaves the contact band: the feet move against each
    other, only the slower one is planted, and the root still covers the walk's distance."""
    solved = _clip("walk_forward")
    cfg = PlantConfig(contact_height=0.5)  # every foot counts as low
    out, _ = plant_feet(solved.features, FPS, cfg=cfg)
    s0, s1 = solved.states, states_from_features(out, FPS)
    d0 = np.linalg.norm(s0.root_pos[-1, :2] - s0.root_pos[0, :2])
    d1 = np.linalg.norm(s1.root_pos[-1, :2] - s1.root_pos[0, :2])
    assert d0 > 0.5 and d1 > 0.8 * d0, (d0, d1)
    frozen, _ = plant_feet(solved.features, FPS, cfg=PlantConfig(contact_height=0.5, step_speed=1e9))
    s2 = states_from_features(frozen, FPS)
    assert np.linalg.norm(s2.root_pos[-1, :2] - s2.root_pos[0, :2]) < 0.5 * d0  # both planted: the walk stalls


def test_plant_feet_short_and_airborne():
    solved = _clip("jump_up")
    out, rep = plant_feet(solved.features[:1], FPS)
    assert out.shape == (1, 47) and rep["max_root_shift_m"] == 0.0
    out, rep = plant_feet(solved.features, FPS)
    assert np.isfinite(out).all() and rep["planted_frac"] < 1.0  # in the air for part of the jump


def test_plant_feet_many_matches_one_at_a_time_in_order():
    """The process-parallel batch gives each motion exactly what plant_feet gives it, in input order."""
    motions = [_clip(f, s).features for s, f in enumerate(["walk_forward", "stand_idle", "turn_in_place"] * 6)]
    motions[4] = motions[4][:1]  # a one-frame motion among them
    serial = [plant_feet(m, FPS) for m in motions]
    for workers in (1, 2):
        batch = plant_feet_many(motions, FPS, workers=workers)
        assert len(batch) == len(motions)
        for (a, ra), (b, rb) in zip(serial, batch):
            np.testing.assert_array_equal(a, b)
            assert ra == rb


def test_foot_slide_many_matches_one_at_a_time(monkeypatch):
    """The batched forward kinematics of foot_slide_many gives every motion what foot_slide gives it, in order,
    also where a pass boundary falls between motions (FRAMES_PER_PASS shrunk) and for a one-frame motion."""
    motions = [_clip(f, s).features for s, f in enumerate(["walk_forward", "stand_idle", "jump_up"] * 3)]
    motions[4] = motions[4][:1]
    drifted, _ = add_foot_sliding(np.random.default_rng(0), _clip("stand_idle").states)
    motions.append(drifted)
    serial = [foot_slide(m, FPS) for m in motions]
    assert len({round(r["planted_speed_mps"], 6) for r in serial}) > 3  # the motions differ in what is measured
    assert foot_slide_many(motions, FPS, workers=1) == serial
    monkeypatch.setattr(plant_feet_module, "FRAMES_PER_PASS", 2 * len(motions[0]) + 1)
    assert foot_slide_many(motions, FPS, workers=1) == serial


def test_cross_matches_numpy():
    from robotmdm.robot.rotations import cross

    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 4, 3)), rng.normal(size=(4, 3))
    np.testing.assert_allclose(cross(a, b), np.cross(a, b), rtol=1e-12, atol=1e-12)
