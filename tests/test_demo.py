"""``robotmdm demo`` end to end with tiny MDM / RobotMDM checkpoints trained here, the shipped policy and
critic (checkpoints/policy.pt, checkpoints/critic.pt), a 1-s motion and tiny video tiles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import train_tiny_mdm

import cli
from robotmdm.learn.app.demo import DEMO_PROMPT

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "checkpoints" / "policy.pt"
CRITIC = REPO / "checkpoints" / "critic.pt"
CAPTIONS = [DEMO_PROMPT, "a robot squats", "a robot waves"]


@pytest.fixture(scope="module")
def models(tmp_path_factory) -> dict[str, str]:
    """A tiny MDM (a few steps) and its RobotMDM fine-tuning with the shipped critic; the caption cache is
    shipped beside the MDM checkpoint as ``mdm.pt.texts.npz`` (the demo reads it from there)."""
    from robotmdm.learn.diffusion.finetune import FinetuneConfig, finetune

    if not (POLICY.is_file() and CRITIC.is_file()):
        pytest.skip("shipped checkpoints/policy.pt and checkpoints/critic.pt are needed")
    tmp = tmp_path_factory.mktemp("demo")
    mdm, clips, cache_path = train_tiny_mdm(tmp, CAPTIONS)
    ft = FinetuneConfig(
        mdm=mdm.out, critic=str(CRITIC), out=str(tmp / "robotmdm.pt"), text_cache=str(cache_path),
        allow_encoder=False, minutes=None, max_steps=2, batch_size=4, lr=1e-3, ema_decay=0.9, progress=False,
    )  # fmt: skip
    finetune(ft, clips=clips)
    return {"mdm": mdm.out, "robotmdm": ft.out, "dir": str(tmp)}


def test_demo_end_to_end(models, tmp_path, capsys):
    out = tmp_path / "demo"
    argv = ["demo", "--out", str(out), "--mdm", models["mdm"], "--robotmdm", models["robotmdm"], "--seconds", "1"]
    argv += ["--width", "64", "--height", "48", "--steps", "5", "--seed", "1"]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert DEMO_PROMPT in printed
    table = [line for line in printed.splitlines() if line.startswith(("Realism", "root", "upper", "lower", "fell"))]
    assert len(table) == 7 and all(len(line.split()) >= 3 for line in table)
    summary = json.loads((out / "demo.json").read_text())
    assert set(summary["models"]) == {"MDM", "RobotMDM"}
    for row in summary["models"].values():
        assert np.isfinite(row["realism"])
        assert set(row["tracking_errors"]) == {
            "root_lin_vel_mps", "root_ang_vel_radps", "root_rot_deg", "upper_dof_deg", "lower_dof_deg",
        }  # fmt: skip
    from robotmdm.render.usd_export import read_usd_body_positions
    from robotmdm.render.video import video_frame_count
    from robotmdm.robot.motion import Motion

    assert video_frame_count(out / "compare.webm") == 30  # VP8 WebM: plays in browsers
    motion = Motion.load(out / "robotmdm.npz")
    assert motion.n_frames == 30 and motion.texts == [DEMO_PROMPT]
    assert read_usd_body_positions(out / "robotmdm.usda").shape[0] == 30
    # The shipped cache was read, not written (no encoder was needed).
    assert (out / "texts.npz").is_file()


def test_demo_missing_checkpoints_is_one_line(tmp_path, capsys):
    argv = ["demo", "--out", str(tmp_path / "d"), "--mdm", str(tmp_path / "mdm.pt")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "mdm.pt" in err[0] and "robotmdm pipeline --config full" in err[0]
    (tmp_path / "mdm.pt").write_bytes(b"x")
    argv = ["demo", "--out", str(tmp_path / "d"), "--mdm", str(tmp_path / "mdm.pt")]
    argv += ["--robotmdm", str(tmp_path / "r.pt")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "r.pt" in err[0] and "finetune" in err[0]


def test_demo_prompt_not_cached_without_encoder_is_one_line(models, tmp_path):
    from robotmdm.learn.app.demo import DemoConfig, run_demo
    from robotmdm.robot.errors import InputError

    cfg = DemoConfig(prompt="a robot juggles", out=str(tmp_path / "d"), mdm=models["mdm"],
                     robotmdm=models["robotmdm"], allow_encoder=False)  # fmt: skip
    with pytest.raises(InputError, match="not in the embedding cache"):
        run_demo(cfg)
