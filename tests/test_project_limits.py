"""generate --project-limits: generated motions projected onto the robot's joint ranges, speeds and accelerations
(learn/diffusion/generate.py ``project_onto_limits``, the import projection of robot/mocap/feasibility.py): a joint
past its range comes back inside it, a motion well inside the limits barely moves, the meta reports the change, and
the plain sampler's, the timeline's and the CLI's motions are the projected ones."""

from __future__ import annotations

import json

import numpy as np
from test_mdm import PROMPTS, tiny_sampler

import cli
from robotmdm.learn.diffusion.generate import generate, joint_limit_violation, project_onto_limits
from robotmdm.robot.description import load_robot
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
