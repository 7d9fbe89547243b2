"""The frozen tracking policy as an ONNX graph, and a runner for it (deployment, sim-to-sim).

:func:`export_onnx` writes one graph ``obs (B, 348) float32 -> action (B, 20) float32`` that is the
deterministic actor of :class:`~robotmdm.learn.rl.ppo.networks.ActorCritic` with its observation
normaliser inside it:

    y  = (obs - mean) / sqrt(var + eps)                    (EmpiricalNormalizer, float32 constants)
    a  = mu(y)                                             (actor MLP; motion encoder on y[:, 66:])
    PD target = q_ref(t) + action_scale * a                (kernels/tracking.py, apply_action_kernel)

The normaliser is kept as explicit Sub / Div nodes, not merged into the first layer's weights:
columns with near-zero variance (std ~ 1e-4) would give weights of ~1e4 whose float32 rounding
breaks the 1e-5 parity with torch. Beside the graph, ``<out>.json`` describes the observation
layout (column ranges and meaning), the action scaling, the control rate, the joint order and the
actuator gains, so that a robot-side runtime needs nothing but the two files.

:class:`OnnxPolicy` runs such a file with onnxruntime behind the ``policy(obs)`` face that
:mod:`robotmdm.learn.rl.track` uses, so ``track`` and ``evaluate tracking`` accept ``.onnx`` files.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from robotmdm.kernels.rollout import RolloutConfig
from robotmdm.kernels.tracking import PROPRIO_DIM, TrackingConfig
from robotmdm.learn.checkpoint import read_card
from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import InputError, require_file
from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json, sha256_file
from robotmdm.robot.motion import FEATURE_DIM, MOTION_FPS

OPSET = 17
"""ONNX opset of the exported graph (onnxruntime >= 1.12 runs it)."""

LAYOUT_VERSION = 1
"""Version of the JSON description beside the graph."""

FEATURE_COLUMNS = (
    ("root_height_m", 1),
    ("root_lin_vel_heading_xy_mps", 2),
    ("root_yaw_rate_radps", 1),
    ("root_rot_rel_heading_rotvec_rad", 3),
    ("joint_pos_rad", 20),
    ("joint_vel_radps", 20),
)
"""The 47 columns of one motion frame (robot/motion.py), in order."""


class DeployedActor(nn.Module):
    """Raw observation -> mean action: the normaliser, the motion encoder and the actor MLP."""

    def __init__(self, ac: nn.Module):
        super().__init__()
        self.ac = ac

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.ac.policy(obs)


def observation_layout(task: TrackingConfig, joint_names: list[str]) -> list[dict[str, Any]]:
    """Column ranges of the observation, ``[{"name", "start", "stop", "unit", "doc"}]`` (stop exclusive).

    Mirrors ``observe_kernel`` of kernels/tracking.py: proprioception, then the reference window.
    """
    J = len(joint_names)
    rows = [
        ("gravity_root_frame", 3, "1", "unit gravity direction (0, 0, -1) rotated into the root (torso) frame"),
        ("root_ang_vel_root_frame", 3, "rad/s", "root angular velocity in the root frame (MuJoCo qvel[3:6])"),
        ("joint_pos", J, "rad", "hinge angles, joint order below"),
        ("joint_vel", J, "rad/s", "hinge rates"),
        ("prev_action", J, "1", "the previous policy output a_{t-1} (0 after a reset)"),
    ]
    out, c = [], 0
    for name, n, unit, doc in rows:
        out.append({"name": name, "start": c, "stop": c + n, "unit": unit, "doc": doc})
        c += n
    assert c == PROPRIO_DIM
    for k in range(task.window_frames):
        dt = k * task.window_stride / MOTION_FPS
        for name, n in FEATURE_COLUMNS:
            out.append(
                {
                    "name": f"ref[{k}].{name}",
                    "start": c,
                    "stop": c + n,
                    "unit": name.rsplit("_", 1)[-1],
                    "doc": f"reference frame at t + {dt:.4f} s, linearly interpolated, clamped at the clip's end, "
                    "in the heading frame (robot/motion.py)",
                }
            )
            c += n
    assert c == task.obs_dim
    return out


def export_onnx(policy: str | Path, out: str | Path, opset: int = OPSET) -> tuple[Path, Path]:
    """Write ``out`` (the ONNX graph) and ``out.json`` (its description). Returns both paths."""
    from robotmdm.learn.rl.ppo.runner import load_policy

    policy, out = Path(policy), Path(out)
    require_file(policy, "--policy", "policy checkpoint")
    if out.suffix != ".onnx":
        raise InputError(f"--out: {out} should end in .onnx")
    ac = load_policy(policy, device="cpu")
    task = TrackingConfig()
    if ac.num_obs != task.obs_dim:
        raise InputError(f"{policy}: policy reads {ac.num_obs} observations, the tracking task has {task.obs_dim}")
    robot = load_robot()
    model = DeployedActor(ac).eval()
    buf = io.BytesIO()
    # The TorchScript exporter: the dynamo one needs onnxscript and gives the same graph here.
    with warnings.catch_warnings():  # the exporter's notice that dynamo is the new default
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            model,
            (torch.zeros(1, ac.num_obs),),
            buf,
            dynamo=False,
            opset_version=opset,
            input_names=["obs"],
            output_names=["action"],
            dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
        )
    path = atomic_write_bytes(out, buf.getvalue())
    card = read_card(policy)
    rollout = RolloutConfig()
    description = {
        "format": "robotmdm-onnx-policy",
        "layout_version": LAYOUT_VERSION,
        "opset": opset,
        "source": {"file": policy.name, "sha256": card.get("sha256"), "save_id": card.get("save_id")},
        "onnx_sha256": sha256_file(path),
        "input": {"name": "obs", "shape": ["batch", ac.num_obs], "dtype": "float32", "normalised_inside": True},
        "output": {"name": "action", "shape": ["batch", ac.num_actions], "dtype": "float32"},
        "observation": observation_layout(task, robot.joint_names),
        "reference_window": {
            "frames": task.window_frames,
            "stride_frames": task.window_stride,
            "motion_fps": MOTION_FPS,
            "feature_dim": FEATURE_DIM,
        },
        "action": {
            "meaning": "PD position target q_target_j = q_ref_j(t) + action_scale * action_j",
            "action_scale_rad": task.action_scale,
            "clip": [-10.0, 10.0],
        },
        "control": {
            "policy_rate_hz": 1.0 / (rollout.dt * rollout.decimation),
            "physics_dt_s": rollout.dt,
            "decimation": rollout.decimation,
            "pd_law": "tau = clip(kp (q_target - q) - kd qd, +-tau_max(qd)), tau_max = tau_peak (1 - |qd| / "
            "max_speed) when tau qd > 0, tau_peak otherwise (kernels/actuators.py)",
        },
        "joints": [
            {
                "name": name,
                "kp_nm_per_rad": float(robot.actuator_kp[j]),
                "kd_nms_per_rad": float(robot.actuator_kd[j]),
                "tau_peak_nm": float(robot.actuator_torque_limit[j]),
                "max_speed_radps": float(robot.actuator_max_speed[j]),
                "range_rad": [float(x) for x in robot.joint_range[j]],
            }
            for j, name in enumerate(robot.joint_names)
        ],
    }
    meta = atomic_write_json(json_path(path), description)
    return path, meta


def json_path(onnx_path: str | Path) -> Path:
    """``policy.onnx`` -> ``policy.onnx.json``."""
    p = Path(onnx_path)
    return p.with_name(p.name + ".json")


class OnnxPolicy:
    """An exported policy run by onnxruntime: ``policy(obs)`` maps raw observations (torch or numpy,
    (B, num_obs)) to mean actions (torch, (B, num_actions)), on one intra-op thread by default."""

    def __init__(self, path: str | Path, threads: int = 1):
        try:
            import onnxruntime as ort
        except ImportError:
            raise InputError(f"{path}: an .onnx policy needs onnxruntime (pip install -e '.[deploy]')") from None
        path = Path(path)
        require_file(path, "--policy", "ONNX policy")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.path = path
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        inp, outp = self.session.get_inputs()[0], self.session.get_outputs()[0]
        self.input_name = inp.name
        self.num_obs, self.num_actions = int(inp.shape[1]), int(outp.shape[1])
        meta = json_path(path)
        self.description = json.loads(meta.read_text()) if meta.is_file() else None

    def to(self, device) -> OnnxPolicy:
        return self

    def eval(self) -> OnnxPolicy:
        return self

    def run(self, obs: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: np.ascontiguousarray(obs, dtype=np.float32)})[0]

    def policy(self, obs) -> torch.Tensor:
        x = obs.detach().cpu().numpy() if isinstance(obs, torch.Tensor) else np.asarray(obs)
        a = torch.from_numpy(self.run(x))
        return a.to(obs.device) if isinstance(obs, torch.Tensor) else a


def load_any_policy(policy, device):
    """A ``ppo_policy`` checkpoint path, an ``.onnx`` file, or an already loaded policy object."""
    if isinstance(policy, str | Path):
        if str(policy).endswith(".onnx"):
            return OnnxPolicy(policy)
        from robotmdm.learn.rl.ppo.runner import load_policy

        return load_policy(policy, device=device)
    return policy.to(device).eval()
