"""generate --project-limits: generated motions projected onto the robot's joint ranges, speeds and accelerations
(learn/diffusion/generate.py ``project_onto_limits``, the import projection of robot/mocap/feasibility.py): a joint
past its range comes back inside it, a motion well inside the limits barely moves, the meta reports the change, and
the plain sampler's, the timeline's and the CLI's motions are the projected ones."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_mdm import PROMPTS, tiny_sampler

import cli
from robotmdm.learn.diffusion.generate import (
    generate,
    joint_limit_violation,
    project_onto_limits,
    project_onto_limits_many,
)
from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import JOINT_POS, MotionStates, features_from_states, joint_velocities

FPS = 30.0


def _standing(n: int, q: np.ndarray) -> np.ndarray:
    """Features (n, 47) of the robot at 0.45 m root height, upright, with joint positions q (n, J) [rad]."""
    pos = np.zeros((n, 3))
    pos[:, 2] = 0.45
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    return features_from_states(MotionStates(pos, quat, q, joint_velocities(q, FPS), FPS)).astype(np.float32)


def test_a_joint_past_its_range_comes_back_and_a_feasible_motion_stays():
    robot = load_robot()
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    n, j = 90, 3
    q = np.tile((lo + hi) / 2, (n, 1))
    q[30:60, j] = hi[j] + 0.15  # held 0.15 rad past the upper limit for one second
    f = _standing(n, q)
    assert joint_limit_violation(f, robot.joint_range) > 0.3
    out, report = project_onto_limits(f, FPS)
    assert out.shape == f.shape and out.dtype == np.float32
    qo = out[:, JOINT_POS]
    assert (qo <= hi + 1e-6).all() and (qo >= lo - 1e-6).all()
    assert report["joint_limit_violation_before"] > 0.3 and report["joint_limit_violation_after"] == 0.0
    assert report["frames"] == n and report["frames_range_clipped"] == 30
    # The other joints, constant and mid-range, stay where they were.
    others = np.delete(np.arange(q.shape[1]), j)
    assert np.abs(qo[:, others] - q[:, others]).max() < 1e-3
    # A slow swing well inside the range: changed by well under a degree.
    t = np.arange(n) / FPS
    slow = np.tile((lo + hi) / 2, (n, 1))
    slow[:, j] += 0.2 * (hi[j] - lo[j]) * np.sin(2 * np.pi * 0.5 * t)
    same, rep = project_onto_limits(_standing(n, slow), FPS)
    assert rep["frames_range_clipped"] == 0 and np.degrees(np.abs(same[:, JOINT_POS] - slow).max()) < 0.5


def test_generate_timeline_and_cli_project_their_motions(tmp_path, capsys):
    cfg, kw = tiny_sampler(tmp_path)
    raw = generate(cfg.out, PROMPTS[:1], **kw)[0]
    proj = generate(cfg.out, PROMPTS[:1], project_limits=True, **kw)[0]
    ref, report = project_onto_limits(raw.features, raw.fps)  # planting is off: generate's default
    np.testing.assert_array_equal(proj.features, ref)
    assert proj.meta["limits_projection"] == report and "limits_projection" not in raw.meta
    assert report["joint_limit_violation_before"] == raw.meta["joint_limit_violation"]
    assert proj.meta["joint_limit_violation"] == report["joint_limit_violation_after"] == 0.0
    # Through the CLI, for a prompt and for a one-segment timeline of it (one window: the same sample).
    base = ["generate", "--checkpoint", cfg.out, "--seconds", "1", "--steps", "5", "--no-encoder", "--text-cache",
            cfg.text_cache, "--no-plant-feet", "--project-limits"]  # fmt: skip
    for name, extra in (("p", ["--prompt", PROMPTS[0]]), ("tl", ["--timeline", f"0-1: {PROMPTS[0]}"])):
        assert cli.main([*base, *extra, "--out", str(tmp_path / name)]) == 0
        (path,) = sorted((tmp_path / name).glob("*.npz"))
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["limits_projection"]["joint_limit_violation_after"] == 0.0 and meta["joint_limit_violation"] == 0
        np.testing.assert_allclose(np.load(path)["features"], proj.features, atol=1e-4)
    assert "0.0% of frames" in capsys.readouterr().out


def test_model_card_recommends_the_projection_and_arguments_override_it(tmp_path, capsys):
    """``recommend-sampling --project-limits``: generate and timelines project by default, the meta says the setting
    came from the card, ``--no-project-limits`` (False) gives the raw sample, and the guidance interval recorded
    before is kept beside it; a card value that is not a boolean is refused."""
    from robotmdm.learn.checkpoint import load_checkpoint, read_card
    from robotmdm.learn.diffusion.generate import card_project_limits, resolve_project_limits
    from robotmdm.learn.diffusion.timeline import ComposeConfig, generate_composed

    cfg, kw = tiny_sampler(tmp_path)
    raw = generate(cfg.out, PROMPTS[:1], **kw)[0]
    proj = generate(cfg.out, PROMPTS[:1], project_limits=True, **kw)[0]
    assert raw.meta["project_limits"] is False and raw.meta["project_limits_from"] == "default"
    assert cli.main(["recommend-sampling", cfg.out, "--guidance-interval", "0", "1", "--measured", "m1"]) == 0
    assert cli.main(["recommend-sampling", cfg.out, "--project-limits"]) == 0
    assert "joint-limit projection on" in capsys.readouterr().out
    card = read_card(cfg.out)
    assert card["sampling"] == {"guidance_interval": [0.0, 1.0], "project_limits": True, "measured": "m1"}
    load_checkpoint(cfg.out, "mdm")  # the checkpoint and its hash are untouched
    by_card = generate(cfg.out, PROMPTS[:1], **kw)[0]
    np.testing.assert_array_equal(by_card.features, proj.features)
    assert by_card.meta["project_limits"] is True and by_card.meta["project_limits_from"] == "model card"
    off = generate(cfg.out, PROMPTS[:1], project_limits=False, **kw)[0]
    np.testing.assert_array_equal(off.features, raw.features)
    assert off.meta["project_limits_from"] == "argument"
    tl = ComposeConfig(checkpoint=cfg.out, prompts=PROMPTS[:1], seconds=1.0, steps=5, text_cache=cfg.text_cache,
                       allow_encoder=False)  # fmt: skip
    (m,) = generate_composed(tl)
    assert m.meta["project_limits_from"] == "model card" and m.meta["joint_limit_violation"] == 0.0
    # Through the CLI: --no-project-limits wins over the card.
    base = ["generate", "--checkpoint", cfg.out, "--seconds", "1", "--steps", "5", "--no-encoder", "--text-cache",
            cfg.text_cache, "--no-plant-feet", "--prompt", PROMPTS[0]]  # fmt: skip
    assert cli.main([*base, "--no-project-limits", "--out", str(tmp_path / "raw")]) == 0
    (path,) = sorted((tmp_path / "raw").glob("*.npz"))
    np.testing.assert_allclose(np.load(path)["features"], raw.features, atol=1e-4)
    assert resolve_project_limits(None, {}) == (False, "default")
    card["sampling"]["project_limits"] = "yes"
    with pytest.raises(InputError, match="project_limits' must be true or false"):
        card_project_limits(card, cfg.out)


def test_many_motions_over_processes_equal_one_at_a_time():
    """project_onto_limits_many over two spawned processes (robot/parallel.py) returns, in order, what
    project_onto_limits gives motion by motion: the same features and reports."""
    robot = load_robot()
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    rng = np.random.default_rng(0)
    motions = []
    for k in range(16):
        n = 40 + 3 * k
        q = np.tile((lo + hi) / 2, (n, 1)) + rng.normal(0, 0.3, (n, len(lo))).cumsum(axis=0) * 0.1
        motions.append(_standing(n, q))
    many = project_onto_limits_many(motions, FPS, workers=2)
    assert [f.shape[0] for f, _ in many] == [m.shape[0] for m in motions]
    for m, (f, rep) in zip(motions, many):
        ref, ref_rep = project_onto_limits(m, FPS)
        np.testing.assert_array_equal(f, ref)
        assert rep == ref_rep
    assert any(rep["frames_range_clipped"] > 0 for _, rep in many)
