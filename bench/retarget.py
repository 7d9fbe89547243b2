"""Retargeting quality and speed: python bench/retarget.py [--clips 30 --seconds 10].

Synthetic reachable motions (robot FK from known joint angles, rescaled x2.1 to human size):
mean keypoint error after scaling [cm] (target <= 3), foot skating vs the source, throughput in
clip-seconds per second (target >= 100 on 2 CPU cores). Plus the shared CMU clips when present.
Prints a table and writes docs/bench/retarget.json.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json
from robotmdm.robot.mocap.retarget import RetargetConfig, retarget_clips, robot_keypoints_np
from robotmdm.robot.mocap.synthetic import robot_source

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=30)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "retarget.json"))
    args = ap.parse_args()
    robot = load_robot()
    cfg = RetargetConfig()
    n = int(args.seconds * cfg.fps)
    src = [robot_source(n, seed=s, robot=robot) for s in range(args.clips)]
    kps = [s["keypoints"] * 2.1 for s in src]
    retarget_clips(kps[:1], robot, cfg)  # warm-up
    w0, c0 = time.perf_counter(), time.process_time()
    res = retarget_clips(kps, robot, cfg)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    clip_s = args.clips * n / cfg.fps
    truth = [
        100
        * np.linalg.norm(
            robot_keypoints_np(robot, r.root_pos, r.root_quat, r.joint_pos) - s["keypoints"], axis=-1
        ).mean()
        for s, r in zip(src, res)
    ]
    m = lambda k: float(np.mean([r.metrics[k] for r in res]))
    synth = {
        "clips": args.clips,
        "clip_seconds": clip_s,
        "keypoint_error_cm": m("keypoint_error_cm"),
        "keypoint_error_vs_truth_cm": float(np.mean(truth)),
        "skate_source_cm_s": m("skate_source_cm_s"),
        "skate_robot_cm_s": m("skate_robot_cm_s"),
        "limit_hit_frac": m("limit_hit_frac"),
        "wall_s": wall,
        "cpu_s": cpu,
        "clip_seconds_per_s": clip_s / wall,
        "clip_seconds_per_cpu_s": clip_s / cpu,
    }
    out = {
        "synthetic": synth,
        "machine": {
            "cpus": os.cpu_count(),
            "torch_threads": cfg.threads,
            "python": platform.python_version(),
            "load_avg_1min": os.getloadavg()[0],
        },
        "config": {"iterations": cfg.iterations, "batch_frames": cfg.batch_frames, "chunk_frames": cfg.chunk_frames},
    }
    rows = [("synthetic (robot FK x2.1)", synth)]
    env = os.environ.get("ROBOTMDM_SHARED_DATA")
    cmu = (Path(env) if env else ROOT.parent / "shared" / "data") / "cmu_bvh"
    if cmu.is_dir():
        from robotmdm.robot.mocap.bvh import bvh_keypoints, parse_bvh

        files = sorted(cmu.glob("*.bvh"))
        kp = [bvh_keypoints(parse_bvh(f))[0] for f in files]
        w0, c0 = time.perf_counter(), time.process_time()
        rc = retarget_clips(kp, robot, cfg)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        secs = sum(len(k) for k in kp) / cfg.fps
        out["cmu"] = {
            "files": [f.name for f in files],
            "clip_seconds": secs,
            "keypoint_error_cm": float(np.mean([r.metrics["keypoint_error_cm"] for r in rc])),
            "skate_source_cm_s": float(np.mean([r.metrics["skate_source_cm_s"] for r in rc])),
            "skate_robot_cm_s": float(np.mean([r.metrics["skate_robot_cm_s"] for r in rc])),
            "limit_hit_frac": float(np.mean([r.metrics["limit_hit_frac"] for r in rc])),
            "wall_s": wall,
            "cpu_s": cpu,
            "clip_seconds_per_s": secs / wall,
            "clip_seconds_per_cpu_s": secs / cpu,
            "per_clip": {f.name: r.metrics for f, r in zip(files, rc)},
        }
        rows.append(("CMU 131_01..03", out["cmu"]))
    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    print(
        f"{'source':28s} {'clip-s':>7s} {'kp err cm':>9s} {'skate src':>9s} {'skate rob':>9s} "
        f"{'limits %':>8s} {'clip-s/s':>8s} {'per cpu-s':>9s}"
    )
    for name, r in rows:
        print(
            f"{name:28s} {r['clip_seconds']:7.1f} {r['keypoint_error_cm']:9.2f} {r['skate_source_cm_s']:9.2f} "
            f"{r['skate_robot_cm_s']:9.2f} {100 * r['limit_hit_frac']:8.2f} {r['clip_seconds_per_s']:8.1f} "
            f"{r['clip_seconds_per_cpu_s']:9.1f}"
        )
    print(f"targets: kp err <= 3 cm, skate robot <= source, >= 100 clip-s/s; wrote {args.out}")
    atomic_write_json(args.out, out)


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "retarget"))
