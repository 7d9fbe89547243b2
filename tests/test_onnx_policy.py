"""ONNX export of the tracking policy: onnxruntime agrees with torch, the JSON describes the layout."""

import json

import numpy as np
import pytest
import torch

from robotmdm.learn.checkpoint import shipped

ort = pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from robotmdm.learn.rl.onnx_policy import export_onnx

    out = tmp_path_factory.mktemp("onnx") / "policy.onnx"
    return export_onnx(shipped("policy.pt"), out)


def _pair(exported):
    from robotmdm.learn.rl.onnx_policy import OnnxPolicy
    from robotmdm.learn.rl.ppo.runner import load_policy

    return load_policy(shipped("policy.pt")), OnnxPolicy(exported[0])


def test_random_observations_agree(exported):
    ac, onnx_policy = _pair(exported)
    n = ac.obs_normalizer
    g = torch.Generator().manual_seed(0)
    # Observations drawn around the training distribution: mean + std N(0, 1), column by column.
    x = (n.mean + n.std * torch.randn(512, ac.num_obs, generator=g, dtype=torch.float64)).float()
    a_torch, a_onnx = ac.policy(x), onnx_policy.policy(x)
    assert a_onnx.shape == (512, 20)
    assert float(a_torch.abs().max()) > 0.5  # not a trivial zero output
    assert float((a_torch - a_onnx).abs().max()) <= 1e-5


def test_real_observations_agree(exported, robot):
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.tracking_env import make_tracking_env
    from robotmdm.robot.library import generate_clip

    ac, onnx_policy = _pair(exported)
    rng = np.random.default_rng(0)
    clips = [generate_clip(f, rng, defective=False).solved.features for f in ("walk_forward", "wave_one_hand", "squat")]
    env = make_tracking_env(clips, 30.0, TrackingConfig(), 3, "cpu", False, 0)
    obs = env.reset()
    worst = 0.0
    for _ in range(10):
        a = ac.policy(obs)
        worst = max(worst, float((a - onnx_policy.policy(obs)).abs().max()))
        obs, *_ = env.step(a)
    assert worst <= 1e-5


def test_description_matches_the_graph(exported):
    import onnx

    path, meta_path = exported
    meta = json.loads(meta_path.read_text())
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    assert model.opset_import[0].version == meta["opset"]
    cols = meta["observation"]
    assert cols[0]["start"] == 0 and cols[-1]["stop"] == meta["input"]["shape"][1] == 348
    assert all(a["stop"] == b["start"] for a, b in zip(cols, cols[1:], strict=False))
    assert meta["action"]["action_scale_rad"] == 0.25 and meta["control"]["policy_rate_hz"] == 50.0
    assert len(meta["joints"]) == 20


def test_bad_out_suffix(tmp_path):
    from robotmdm.learn.rl.onnx_policy import export_onnx
    from robotmdm.robot.errors import InputError

    with pytest.raises(InputError, match="--out"):
        export_onnx(shipped("policy.pt"), tmp_path / "policy.pt")


def test_cli_export_then_track_in_mujoco_with_the_onnx_file(tmp_path, capsys):
    import cli
    from robotmdm.robot.library import generate_clip
    from robotmdm.robot.motion import Motion

    out = tmp_path / "policy.onnx"
    assert cli.main(["export-onnx", "--out", str(out)]) == 0
    assert out.is_file() and (tmp_path / "policy.onnx.json").is_file()
    g = generate_clip("wave_one_hand", np.random.default_rng(0), defective=False)
    motion = Motion(g.solved.features, 30.0, g.captions, g.meta).save(tmp_path / "wave.npz")
    argv = ["track", "--motion", str(motion), "--engine", "mujoco", "--policy", str(out), "--seconds", "1"]
    assert cli.main(argv) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "lower_dof_deg" in line and "fell no" in line
    assert cli.main([*argv[:-2], "--randomize"]) == 2
