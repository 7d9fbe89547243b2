"""Render benchmark: a 10-s clip at 640x360, 30 fps, ray cast and encoded to mp4.

Times each stage (kinematics + collision highlight + cameras, ray casting, captions, encoding) on
the CPU and, where present, on CUDA, after one warm-up launch that compiles the kernel. Goal:
the whole clip in <= 60 s on a 2-core CPU. Prints a table and writes docs/bench/render.json.

    python bench/render.py [--seconds 10] [--width 640] [--height 360] [--devices cpu cuda:0]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import warp as wp

from robotmdm.render.raycast import render_images
from robotmdm.render.scene import build_scene, self_colliding_bodies
from robotmdm.render.video import Caption, RenderConfig, cameras_for, draw_text, write_video
from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json
from robotmdm.robot.motion import MotionStates, joint_velocities
from robotmdm.robot.rotations import quat_from_yaw

ROOT = Path(__file__).resolve().parents[1]


def walking_states(robot, seconds: float, fps: float = 30.0) -> MotionStates:
    """A stylised walk along a slow curve: 0.5 m/s, 1.6 Hz gait, arms swinging."""
    t = np.arange(int(round(seconds * fps))) / fps
    yaw = 0.15 * t
    speed = 0.5
    root = np.stack([np.cumsum(speed * np.cos(yaw)) / fps, np.cumsum(speed * np.sin(yaw)) / fps], -1)
    w = 2 * np.pi * 1.6 * t
    q = np.tile(robot.default_joint_pos, (len(t), 1)).astype(np.float64)
    j = robot.joint_names.index
    for side, phase in (("left", 0.0), ("right", np.pi)):
        q[:, j(f"{side}_hip_pitch")] = -0.2 + 0.35 * np.sin(w + phase)
        q[:, j(f"{side}_knee")] = 0.45 + 0.35 * np.sin(w + phase + 1.2)
        q[:, j(f"{side}_ankle_pitch")] = -0.25 - 0.15 * np.sin(w + phase)
        q[:, j(f"{side}_shoulder_pitch")] = -0.35 * np.sin(w + phase + np.pi)
        q[:, j(f"{side}_elbow")] = -0.5
    z = robot.default_root_pos[2] - 0.05 + 0.01 * np.cos(2 * w)
    return MotionStates(
        root_pos=np.concatenate([root, z[:, None]], axis=1),
        root_quat=quat_from_yaw(yaw),
        joint_pos=q,
        joint_vel=joint_velocities(q, fps),
        fps=fps,
    )


def bench_device(robot, states, config: RenderConfig, device: str) -> dict:
    caption = Caption(prompt="a robot walks along a gentle curve", model="bench", realism=0.5)
    self_colliding_bodies(robot, states)  # warm-up: compile/load the collision kernels
    t0 = time.perf_counter()
    highlight = self_colliding_bodies(robot, states)
    scene = build_scene(robot, states, highlight=highlight)
    cams = cameras_for(states, config)
    t1 = time.perf_counter()
    # Warm-up: compile/load the ray caster.
    render_images(scene.frames([0]), cams[[0]], config.width, config.height, device=device)
    wp.synchronize_device(device)
    t2 = time.perf_counter()
    images, _ = render_images(scene, cams, config.width, config.height, config.lighting, device)
    t3 = time.perf_counter()
    for i, image in enumerate(images):
        draw_text(image, caption.text(i / states.fps))
    t4 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        fourcc = write_video(images, Path(tmp) / "bench.mp4", states.fps)
    t5 = time.perf_counter()
    n = states.n_frames
    return {
        "device": device,
        "device_name": str(wp.get_device(device).name),
        "frames": n,
        "scene_s": t1 - t0,
        "warmup_s": t2 - t1,
        "raycast_s": t3 - t2,
        "caption_s": t4 - t3,
        "encode_s": t5 - t4,
        "total_s": (t1 - t0) + (t3 - t2) + (t4 - t3) + (t5 - t4),
        "raycast_ms_per_frame": 1e3 * (t3 - t2) / n,
        "codec": fourcc,
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--devices", nargs="*", default=None, help="default: cpu, and cuda:0 if present")
    parser.add_argument("--out", default=str(ROOT / "docs" / "bench" / "render.json"))
    args = parser.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    devices = args.devices or (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
    robot = load_robot()
    states = walking_states(robot, args.seconds)
    config = RenderConfig(width=args.width, height=args.height)
    rows = [bench_device(robot, states, config, d) for d in devices]
    print(
        f"render bench: {states.n_frames} frames ({args.seconds:g} s at {states.fps:g} fps), "
        f"{args.width}x{args.height}; total = scene + raycast + caption + encode (warm-up excluded)"
    )
    cols = ["device", "scene_s", "warmup_s", "raycast_s", "caption_s", "encode_s", "total_s", "raycast_ms_per_frame"]
    print("  ".join(f"{c:>20}" for c in cols))
    for r in rows:
        print("  ".join(f"{r[c]:>20}" if isinstance(r[c], str) else f"{r[c]:>20.3f}" for c in cols))
    result = {
        "benchmark": "render",
        "clip_seconds": args.seconds,
        "fps": states.fps,
        "width": args.width,
        "height": args.height,
        "host": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "processor": platform.processor()},
        "warp_version": wp.__version__,
        "results": rows,
    }
    atomic_write_json(args.out, result)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "render"))
