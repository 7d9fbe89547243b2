"""``render --sim``, ``export-usd --sim`` and ``compare`` end to end with tiny models trained here
(a random-init tracking policy after one PPO iteration, tiny MDMs, an untrained critic)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import cli
from robotmdm.learn.app.compare import CompareConfig, compare, track_motion
from robotmdm.render.annotate import TrackCaption, errors_text
from robotmdm.render.video import RenderConfig, video_frame_count
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import Motion

W, H = 64, 48
PROMPT = "a robot waves"


@pytest.fixture(scope="module")
def motion() -> Motion:
    from robotmdm.robot.library import LibraryConfig, generate_clip

    g = generate_clip("wave_one_hand", np.random.default_rng(0), LibraryConfig(min_duration=2.0, max_duration=2.0))
    return Motion(features=g.solved.features[:30], fps=30.0, texts=[PROMPT], meta={"model": "library"})


@pytest.fixture(scope="module")
def policy(tmp_path_factory, motion) -> str:
    """A random-init tracking policy after one tiny PPO iteration on the tracking task (2 worlds, CPU)."""
    from robotmdm.kernels.rollout import RolloutConfig
    from robotmdm.learn.rl.ppo.runner import OnPolicyRunner, RunnerConfig
    from robotmdm.learn.rl.tracking_env import TrackingEnv, TrackingEnvConfig

    d = tmp_path_factory.mktemp("policy")
    env = TrackingEnv(
        [motion.features], motion.fps, TrackingEnvConfig(rollout=RolloutConfig(world_count=2, device="cpu"))
    )
    cfg = RunnerConfig(max_iterations=1, num_steps_per_env=4, log_dir=str(d), progress=False, tensorboard=False)
    runner = OnPolicyRunner(env, cfg)
    runner.learn()
    return str(runner.save(d / "policy.pt"))


def test_errors_text_and_caption():
    errs = {"root_lin_vel_mps": 0.123, "root_ang_vel_radps": 0.3, "root_rot_deg": 8.54, "lower_dof_deg": 1.0}
    text = errors_text(errs, fell=True, fall_time_s=1.25)
    assert text == "v 0.12 m/s  w 0.30 rad/s  rot 8.5 deg  low 1.0 deg  FELL at 1.2 s"
    cap = TrackCaption(prompt="p", model="MDM", realism=5.0, extra="v 0.1 m/s")
    assert cap.text(0.5).startswith('v 0.1 m/s  |  "p"  |  MDM  |  Realism 5.00')


def test_track_motion_and_render_sim(policy, motion, tmp_path, capsys):
    import cv2

    r = track_motion(policy, motion, device="cpu")
    assert r.states.n_frames == motion.n_frames and r.features.shape == motion.features.shape
    assert set(r.errors) >= {"root_lin_vel_mps", "lower_dof_deg"}
    out = tmp_path / "sim.png"
    argv = ["render", "--motion", str(motion.save(tmp_path / "m.npz")), "--out", str(out), "--sim", policy]
    code = cli.main(argv + ["--width", str(W), "--height", str(H), "--sheet", "2", "--device", "cpu"])
    assert code == 0 and f"wrote {out}" in capsys.readouterr().out
    img = cv2.imread(str(out))
    assert img.shape[0] == H and img.shape[1] == 2 * W + 4
    usd = tmp_path / "sim.usda"
    assert cli.main(["export-usd", "--motion", str(tmp_path / "m.npz"), "--out", str(usd), "--sim", policy]) == 0
    from robotmdm.render.usd_export import read_usd_body_positions

    pos = read_usd_body_positions(usd)
    np.testing.assert_allclose(pos[:, 0], r.states.root_pos, atol=1e-4)  # the simulated root, not the reference
    from pxr import Usd

    stage = Usd.Stage.Open(str(usd))
    meta = json.loads(stage.GetRootLayer().customLayerData["robotmdm:meta"])
    assert meta["simulated"] is True and "tracking_errors" in meta


def test_sim_bad_inputs(motion, tmp_path, capsys):
    path = str(motion.save(tmp_path / "m.npz"))
    missing = str(tmp_path / "nope.pt")
    for argv in (
        ["render", "--motion", path, "--out", str(tmp_path / "a.png"), "--sim", missing],
        ["export-usd", "--motion", path, "--out", str(tmp_path / "a.usda"), "--sim", missing],
        ["render", "--motion", path, "--out", str(tmp_path / "a.png"), "--sim", missing, "--ghost", path],
    ):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ("nope.pt" in err or "--ghost" in err), err


def _tiny_models(tmp_path):
    """Two tiny MDM checkpoints (the 'RobotMDM' one just trained a little longer) and a critic."""
    from robotmdm.learn.checkpoint import save_checkpoint
    from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache
    from robotmdm.learn.diffusion.train_mdm import TrainClip, train_mdm
    from robotmdm.learn.rl.critic import CHECKPOINT_KIND, MotionCritic
    from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL

    rng = np.random.default_rng(0)
    captions = [PROMPT, "a robot squats"]
    v = rng.normal(size=(len(captions), EMBED_DIM)).astype(np.float32)
    cache = EmbeddingCache(tmp_path / "texts.npz")
    cache.put(captions, v / np.linalg.norm(v, axis=1, keepdims=True))
    cache.save()
    cache = tmp_path / "texts.npz"
    clips = []
    for k, cap in enumerate(captions):
        t = np.arange(45) / 30.0
        f = np.zeros((45, FEATURE_DIM), np.float32)
        f[:, 0] = 0.45
        q = 0.2 * np.sin(2 * np.pi * (0.5 + 0.5 * k) * t[:, None] + rng.uniform(0, 6, 20))
        f[:, JOINT_POS], f[:, JOINT_VEL] = q, np.gradient(q, 1 / 30.0, axis=0)
        clips.append(TrainClip(f, [cap]))
    paths = {}
    for name, steps in (("mdm", 2), ("robotmdm", 4)):
        cfg = _tiny_mdm_config(tmp_path / f"{name}.pt", cache, steps)
        train_mdm(cfg, clips=clips)
        paths[name] = cfg.out
    torch.manual_seed(0)
    critic = MotionCritic(future_frames=5, hidden=(16,))
    paths["critic"] = str(
        save_checkpoint(
            tmp_path / "critic.pt", CHECKPOINT_KIND, {"model": critic.state_dict(), "arch": critic.arch()}, {}
        )
    )
    paths["cache"] = str(cache)
    return paths


def _tiny_mdm_config(out, cache, steps):
    from robotmdm.learn.diffusion.mdm import MDMConfig
    from robotmdm.learn.diffusion.scheduler import SchedulerConfig
    from robotmdm.learn.diffusion.train_mdm import TrainMDMConfig

    return TrainMDMConfig(
        out=str(out),
        text_cache=str(cache),
        allow_encoder=False,
        minutes=None,
        max_steps=steps,
        batch_size=4,
        lr=1e-3,
        ema_decay=0.9,
        model=MDMConfig(d_model=32, num_layers=1, num_heads=2, ff_dim=64, dropout=0.0, max_frames=60),
        diffusion=SchedulerConfig(num_train_timesteps=10),
    )


def test_compare_end_to_end(policy, tmp_path, capsys):
    m = _tiny_models(tmp_path)
    out = tmp_path / "cmp.mp4"
    argv = ["compare", "--prompt", PROMPT, "--out", str(out), "--mdm", m["mdm"], "--robotmdm", m["robotmdm"]]
    argv += ["--policy", policy, "--critic", m["critic"], "--seed", "3", "--seconds", "0.5"]
    argv += ["--text-cache", m["cache"], "--no-encoder", "--width", str(W), "--height", str(H), "--device", "cpu"]
    assert cli.main(argv) == 0 and f"wrote {out}" in capsys.readouterr().out
    assert video_frame_count(out) == 15
    import cv2

    cap = cv2.VideoCapture(str(out))
    ok, frame = cap.read()
    cap.release()
    assert ok and frame.shape == (2 * H, 2 * W, 3)  # 2 x 2 grid: kinematic on top, simulated below
    summary = json.loads(out.with_suffix(".json").read_text())
    assert set(summary["models"]) == {"MDM", "RobotMDM"}
    for row in summary["models"].values():
        assert np.isfinite(row["realism"]) and set(row["tracking_errors"]) >= {"root_rot_deg"}
    # Kinematic only (no policy, no critic): one row, no Realism; same seed -> same motions.
    cfg = CompareConfig(
        prompt=PROMPT,
        out=str(tmp_path / "k.mp4"),
        mdm=m["mdm"],
        robotmdm=m["robotmdm"],
        policy=None,  # the default is the shipped policy and critic
        critic=None,
        seed=3,
        seconds=0.5,
        text_cache=m["cache"],
        allow_encoder=False,
        render=RenderConfig(width=W, height=H, device="cpu"),
    )
    s = compare(cfg)
    assert s["models"]["MDM"]["realism"] is None and "tracking_errors" not in s["models"]["MDM"]
    assert s["models"]["MDM"]["joint_limit_violation"] == summary["models"]["MDM"]["joint_limit_violation"]
    # A .png still: one labelled row of 4 frames per tile (kinematic MDM, kinematic RobotMDM).
    png = tmp_path / "k.png"
    s = compare(dataclasses.replace(cfg, out=str(png), still_frames=4))
    import cv2

    still = cv2.imread(str(png))
    assert s["output"] == str(png) and still.shape == (2 * H + 6, 4 * W + 3 * 4, 3)
    assert still[:H].std() > 0 and still[H + 6 :].std() > 0
    # --guidance-interval reaches both models' sampling (each motion is generate's with it) and the summary.
    from robotmdm.learn.app.compare import generate_pair
    from robotmdm.learn.diffusion.generate import generate

    gi = dataclasses.replace(cfg, guidance_interval=(0.5, 1.0))
    pair = generate_pair(gi, {"MDM": Path(m["mdm"]), "RobotMDM": Path(m["robotmdm"])})
    for name, ckpt in (("MDM", m["mdm"]), ("RobotMDM", m["robotmdm"])):
        (ref,) = generate(
            ckpt, [PROMPT], seconds=0.5, seed=3, text_cache=m["cache"], allow_encoder=False, guidance_interval=(0.5, 1)
        )
        np.testing.assert_array_equal(pair[name].features, ref.features)
        assert pair[name].meta["guidance_interval"] == [0.5, 1.0]
    s = compare(dataclasses.replace(gi, out=str(tmp_path / "gi.png"), still_frames=2))
    assert s["guidance_interval"] == [0.5, 1.0] and summary["guidance_interval"] is None
    assert {v["project_limits"] for v in s["models"].values()} == {False}  # the tiny models' cards say nothing


def test_still_frame_indices():
    from robotmdm.learn.app.compare import still_frame_indices

    np.testing.assert_array_equal(still_frame_indices(31, 4, None, 30.0), [0, 10, 20, 30])
    # 1 s and 1.5 s segments, 4 frames: 2 + 2 at the centres of equal parts of each segment.
    segs = [(0.0, 1.0, "a"), (1.0, 2.5, "b")]
    np.testing.assert_array_equal(still_frame_indices(75, 4, segs, 30.0), [7, 22, 41, 63])
    # A short segment still gets a frame.
    segs = [(0.0, 0.2, "a"), (0.2, 10.0, "b")]
    idx = still_frame_indices(300, 3, segs, 30.0)
    assert idx[0] == 3 and len(idx) == 4


def test_compare_timeline(policy, tmp_path, capsys):
    """``compare --timeline``: both models render the timeline, the still has frames from every segment and
    the captions follow the segments; the summary holds the segments."""
    from robotmdm.render.video import Caption

    m = _tiny_models(tmp_path)
    timeline = f"0-1: {PROMPT}; 1-2.5: a robot squats"
    out = tmp_path / "tl.png"
    argv = ["compare", "--timeline", timeline, "--out", str(out), "--mdm", m["mdm"], "--robotmdm", m["robotmdm"]]
    argv += ["--policy", policy, "--critic", m["critic"], "--seed", "1", "--still-frames", "4", "--steps", "3"]
    argv += ["--text-cache", m["cache"], "--no-encoder", "--width", str(W), "--height", str(H), "--device", "cpu"]
    assert cli.main(argv) == 0 and f"wrote {out}" in capsys.readouterr().out
    import cv2

    still = cv2.imread(str(out))  # 2 x 2 rows (kinematic, simulated), 4 frames: 2 per segment
    assert still.shape == (4 * H + 3 * 6, 4 * W + 3 * 4, 3)
    summary = json.loads(out.with_suffix(".json").read_text())
    assert [s["text"] for s in summary["timeline"]] == [PROMPT, "a robot squats"]
    assert summary["seconds"] == pytest.approx(2.5) and set(summary["models"]) == {"MDM", "RobotMDM"}
    for row in summary["models"].values():
        assert set(row["tracking_errors"]) >= {"root_rot_deg"}
    segs = [(s["start_s"], s["end_s"], s["text"]) for s in summary["timeline"]]
    cap = Caption(segments=segs)
    assert PROMPT in cap.text(22 / 30.0) and "squats" in cap.text(41 / 30.0)
    # Exactly one of --prompt / --timeline; a bad timeline fails before any work.
    base = ["compare", "--out", str(tmp_path / "x.png"), "--mdm", m["mdm"], "--robotmdm", m["robotmdm"]]
    for extra in ([], ["--prompt", PROMPT, "--timeline", timeline], ["--timeline", "0-1 a robot waves"]):
        assert cli.main(base + extra) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ("--timeline" in err or "--prompt" in err), err


def test_compare_missing_checkpoints(tmp_path, capsys):
    base = ["compare", "--prompt", PROMPT, "--out", str(tmp_path / "c.mp4")]
    assert cli.main(base + ["--mdm", str(tmp_path / "mdm.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--mdm" in err and "mdm.pt: MDM checkpoint not found" in err
    (tmp_path / "mdm.pt").write_bytes(b"x")
    assert cli.main(base + ["--mdm", str(tmp_path / "mdm.pt"), "--robotmdm", str(tmp_path / "r.pt")]) == 2
    assert "--robotmdm" in capsys.readouterr().err
    with pytest.raises(InputError, match="--policy .*nope.pt"):
        compare(
            CompareConfig(
                prompt=PROMPT,
                out=str(tmp_path / "c.mp4"),
                mdm=str(tmp_path / "mdm.pt"),
                robotmdm=str(tmp_path / "mdm.pt"),
                policy=str(tmp_path / "nope.pt"),
            )
        )
    with pytest.raises(InputError, match=".mp4"):
        compare(CompareConfig(prompt=PROMPT, out=str(tmp_path / "c.gif")))
