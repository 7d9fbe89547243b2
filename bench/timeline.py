"""Timelines: how the windows are joined, measured at the seams, and what a long timeline costs.

For each join (``hard``: independent segments cut together, no overlap; ``blend``: overlapping windows
averaged at every reverse step; ``continue``: each window inpaints its first frames from the previous
one; ``JOIN@S``: that join with an overlap of S seconds instead of ``--transition``) it samples random
6-segment timelines of ``--seconds`` (segment lengths drawn in [5, 15] s and rescaled to the total;
prompts from the dataset's test captions) with the given checkpoint, and compares frames near a seam
(within ``--seam-s`` of a segment boundary) with the frames inside the segments:

- joint-speed violations (``kernels.motion_checks``: any joint faster than its actuator's top speed)
  from the motion's joint-velocity columns, and from central differences of its joint positions;
- RMS joint acceleration [rad/s^2] (second differences of the joint positions);
- the mismatch between the velocity columns and the positions' differences [rad/s].

Each join is measured as sampled (``JOIN:raw``; ``hard`` only so) and with the seams projected onto the
joint speed and acceleration limits as ``generate`` does by default (``JOIN``:
``learn.diffusion.timeline.limit_seams`` on the same samples; its time is added to the wall time).

It also times one timeline of ``--seconds`` (wall clock, batch 1) and, with ``--track N``, tracks N
timelines of 30 s with the shipped policy (Table 3 protocol, 30-s episodes: the fall rate).

    python bench/timeline.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \\
        --timelines 4 --out docs/bench/timeline_cpu.json

Writes the JSON (``--out``) and prints a table.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def seam_stats(
    feats: list[np.ndarray], ranges: list[list[tuple[int, int]]], fps: float, seam: int, device: str = "cpu"
) -> dict:
    """Seam vs inside statistics of motions (n, 47) with segment ranges (module docstring)."""
    from robotmdm.kernels.motion_checks import check_motions
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.motion import JOINT_POS, JOINT_VEL, joint_velocities

    robot = load_robot()
    fd = []
    for f in feats:
        g = f.copy()
        g[:, JOINT_VEL] = joint_velocities(f[:, JOINT_POS].astype(np.float64), fps)
        fd.append(g)
    cols = check_motions(robot, feats, fps, device)["joint_speed_excess"].max(axis=1) > 1e-5
    diffs = check_motions(robot, fd, fps, device)["joint_speed_excess"].max(axis=1) > 1e-5
    zone, acc, mismatch = [], [], []
    for f, g, rg in zip(feats, fd, ranges):
        n = f.shape[0]
        z = np.zeros(n, dtype=bool)
        for a, _ in rg[1:]:
            z[max(a - seam, 0) : a + seam] = True
        zone.append(z)
        q = f[:, JOINT_POS].astype(np.float64)
        a2 = np.zeros(n)
        a2[1:-1] = np.sqrt(np.mean(((q[2:] - 2 * q[1:-1] + q[:-2]) * fps**2) ** 2, axis=1))
        acc.append(a2)
        mismatch.append(np.sqrt(np.mean((f[:, JOINT_VEL] - g[:, JOINT_VEL]) ** 2, axis=1)))
    zone_all = np.concatenate(zone)
    acc_all, mis_all = np.concatenate(acc), np.concatenate(mismatch)
    inside = ~zone_all
    out = {}
    for name, z in (("seam", zone_all), ("inside", inside)):
        out[name] = {
            "frames": int(z.sum()),
            "speed_violation_columns": float(cols[z].mean()),
            "speed_violation_differences": float(diffs[z].mean()),
            "joint_acc_rms": float(acc_all[z].mean()),
            "vel_column_mismatch_rms": float(mis_all[z].mean()),
        }
    return out


def random_timelines(captions: list[str], count: int, seconds: float, segments: int, rng) -> list:
    from robotmdm.learn.diffusion.timeline import Segment

    out = []
    for _ in range(count):
        d = rng.uniform(5.0, 15.0, segments)
        edges = np.concatenate([[0.0], np.cumsum(d / d.sum() * seconds)])
        edges = np.round(edges * 30.0) / 30.0
        edges[-1] = seconds
        texts = rng.choice(captions, segments, replace=False)
        out.append([Segment(float(a), float(b), str(t)) for a, b, t in zip(edges[:-1], edges[1:], texts)])
    return out


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import torch

    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import sampling_generator
    from robotmdm.learn.diffusion.text_encoder import TextEmbedder
    from robotmdm.learn.diffusion.timeline import ComposeConfig, SeamLimitConfig, limit_seams, sample_timelines
    from robotmdm.learn.diffusion.train_mdm import load_mdm
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=shipped("robotmdm.pt"))
    ap.add_argument("--dataset", required=True, help="dataset folder (test captions)")
    ap.add_argument("--texts", required=True, help="text-embedding cache (encoder used for missing texts)")
    ap.add_argument("--timelines", type=int, default=4, help="random timelines per join method")
    ap.add_argument("--seconds", type=float, default=60.0, help="timeline length [s]")
    ap.add_argument("--segments", type=int, default=6)
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--transition", type=float, default=None, help="window overlap [s] (default: the generator's)")
    ap.add_argument("--seam-s", type=float, default=0.5, help="frames within this of a boundary are 'seam' [s]")
    ap.add_argument("--methods", default="hard,blend@1,blend,continue@1", help="joins; JOIN@S: an S-second overlap")
    ap.add_argument("--track", type=int, default=0, help="also track this many 30-s timelines (blend)")
    ap.add_argument("--track-segments", type=int, default=3, help="segments of each tracked 30-s timeline")
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "timeline_cpu.json"))
    args = ap.parse_args(argv)
    if args.transition is None:
        args.transition = ComposeConfig.transition_s

    model, sched, card = load_mdm(args.checkpoint, args.device)
    fps = model.config.fps
    captions = sorted({c for clip in load_dataset(args.dataset).split("test") for c in clip.captions})
    embedder = TextEmbedder(args.texts, allow_encoder=True)
    rng = np.random.default_rng(args.seed)
    timelines = random_timelines(captions, args.timelines, args.seconds, args.segments, rng)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    doc: dict = {
        "load_average_1min_at_start": os.getloadavg()[0],
        "what": "seams of timelines: frames within seam_s of a segment boundary vs the frames inside segments",
        "checkpoint": str(args.checkpoint),
        "checkpoint_sha256": card.get("sha256"),
        "device": args.device,
        "card": torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.machine(),
        "threads": torch.get_num_threads(),
        "timelines": args.timelines,
        "seconds": args.seconds,
        "segments": args.segments,
        "steps": args.steps or sched.num_train_timesteps,
        "transition_s": args.transition,
        "seam_s": args.seam_s,
        "methods": {},
    }
    embedder.embed(list(dict.fromkeys(s.text for tl in timelines for s in tl)), "prompt")  # encoder outside timing
    sample_timelines(model, sched, timelines[:1], embedder, steps=2)  # warm-up (CUDA context, kernels)
    for method in args.methods.split(","):
        join, _, at = method.partition("@")
        overlap = 0.0 if join == "hard" else float(at) if at else args.transition
        join = "blend" if join == "hard" else join
        raw = SeamLimitConfig(speed_fraction=0.0)
        kw = dict(steps=args.steps, transition_s=overlap, method=join, seam_limit=raw)
        feats, limited, ranges, wall, cpu, wall_lim = [], [], [], [], [], []
        for k, tl in enumerate(timelines):  # one at a time (batch 1): each is timed
            sync()
            t0, c0 = time.perf_counter(), time.process_time()
            f, rg = sample_timelines(
                model, sched, [tl], embedder, generator=sampling_generator(args.seed + k, args.device), **kw
            )
            sync()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            feats.append(f[0].float().cpu().numpy())
            ranges += rg
            # The default's seams: the same samples projected onto the joint limits (timed on their own).
            t1 = time.perf_counter()
            limited.append(limit_seams(feats[-1], [a for a, _ in rg[0][1:]], fps)[0])
            wall_lim.append(time.perf_counter() - t1)
        dev = "cuda" if args.device.startswith("cuda") else "cpu"
        rows = {method: feats} if method == "hard" else {f"{method}:raw": feats, method: limited}
        for name, fs in rows.items():
            stats = seam_stats(fs, ranges, fps, int(round(args.seam_s * fps)), dev)
            stats["s_per_timeline_batch1"] = list(np.add(wall, wall_lim)) if fs is limited else wall
            stats["cpu_s_per_timeline_batch1"] = cpu  # process CPU time of the sampling, all threads
            stats["seam_limit_s_per_timeline"] = wall_lim
            stats["load_average_1min_after"] = os.getloadavg()[0]
            doc["methods"][name] = stats
        print(
            f"{method}: {np.mean(wall):.1f} s wall, {np.mean(cpu):.1f} s CPU per {args.seconds:g}-s timeline "
            f"(+ {np.mean(wall_lim):.2f} s for the seam projection)",
            flush=True,
        )
        atomic_write_json(args.out, doc)

    if args.track:
        from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking

        tls = random_timelines(captions, args.track, 30.0, args.track_segments, rng)
        feats, _ = sample_timelines(
            model, sched, tls, embedder, generator=sampling_generator(args.seed + 1, args.device), steps=args.steps,
            transition_s=args.transition, method="blend",
        )  # fmt: skip
        res = evaluate_tracking(
            args.policy,
            [f.float().cpu().numpy() for f in feats],
            fps,
            EvaluateTrackingConfig(episodes=args.track, episode_seconds=30.0, device=None, progress=False),
        )
        doc["tracking"] = {"timelines": args.track, "segments": args.track_segments, "seconds": 30.0, **res}
        print(f"tracking: fall rate {res['fall_rate']['mean']:.3f} over {args.track} 30-s timelines")
        atomic_write_json(args.out, doc)

    print("| join | frames | speed viol. (columns) | speed viol. (differences) | joint acc. RMS [rad/s^2] ", end="")
    print("| vel. mismatch [rad/s] |")
    print("|---|---|---:|---:|---:|---:|")
    for method, st in doc["methods"].items():
        for zone in ("seam", "inside"):
            s = st[zone]
            print(
                f"| {method} | {zone} | {s['speed_violation_columns']:.4f} | {s['speed_violation_differences']:.4f} "
                f"| {s['joint_acc_rms']:.1f} | {s['vel_column_mismatch_rms']:.3f} |"
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
