"""How many self-collision pairs per pose reach the exact distance (issue 22: what the rollout's self-collision check
costs per world).

The rollout's check (kernels/self_collision.py, ``pair_contacts_warp``, once per policy step) tests every allowed
shape pair by its bounding spheres first and computes the exact distance only where that lower bound is at or below
the margin (the rollout's ``self_collision_margin``, 0 m). This script counts, over dataset poses, the pairs that pass
that first test, per pose and per shape-type pair (``kernels.self_collision.bounding_sphere_gaps``).

    python bench/self_collision_pairs.py --dataset runs/full_local/dataset --clips 300 --every 5
    python bench/self_collision_pairs.py --dataset D --time-poses 4096 16384 --device cuda   # and the timings

With --time-poses, it also times the test on that many of those poses (tiled), on --device, in its two forms
(``pair_contacts_warp``): one pass (each (pose, pair) thread takes the sphere test and, where it passes, the exact
distance; the CPU's default, and CUDA's until commit c055e98) and two passes (the sphere test of every pair, then the
exact distances of the listed candidates in packed warps; CUDA's default), beside the exact distance of every pair
(``pair_distances_warp``, the motion checks' path). On CUDA each is captured in a CUDA graph and the replays are
timed, as the rollout runs it. The two forms' outputs are compared (counts and flags equal, minima within 1e-6 m); a
difference fails the run.

Prints the tables and writes the JSON given by --out.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[1]

from robotmdm.robot.errors import InputError, run_reporting_user_errors  # noqa: E402

TYPE_NAMES = {0: "sphere", 1: "capsule", 2: "box"}


def time_pair_tests(model, body_pos: np.ndarray, body_quat: np.ndarray, poses: int, margin: float, repeats: int):
    """Per-call times [ms] of the three variants on ``poses`` poses (the given ones tiled), and whether the one-pass
    and two-pass outputs agree. CUDA: graph replays; CPU: plain calls."""
    from robotmdm.kernels.fk import shape_transforms_warp
    from robotmdm.kernels.self_collision import pair_contact_scratch, pair_contacts_warp, pair_distances_warp
    from robotmdm.kernels.warp_util import transforms_from_numpy

    dev = model.device
    idx = np.arange(poses) % body_pos.shape[0]
    body_tf = wp.array(transforms_from_numpy(body_pos[idx], body_quat[idx]), dtype=wp.transform, device=dev)
    shape_tf = wp.empty((poses, model.shape_count), dtype=wp.transform, device=dev)
    shape_transforms_warp(model, body_tf, shape_tf)
    outs = {
        name: (wp.empty(poses, dtype=wp.int32, device=dev), wp.empty(poses, dtype=wp.float32, device=dev),
               wp.empty((poses, model.body_count), dtype=wp.int32, device=dev))
        for name in ("one_pass", "two_pass")
    }  # fmt: skip
    scratch = pair_contact_scratch(model, poses)
    dist = wp.empty((poses, model.pair_count), dtype=wp.float32, device=dev)

    variants = {
        "one pass": lambda: pair_contacts_warp(model, shape_tf, margin, *outs["one_pass"], two_pass=False),
        "two passes": lambda: pair_contacts_warp(model, shape_tf, margin, *outs["two_pass"], scratch, two_pass=True),
        "exact, every pair": lambda: pair_distances_warp(model, shape_tf, dist),
    }
    times = {}
    for name, fn in variants.items():
        fn()  # compile and warm up
        run = fn
        if dev.is_cuda:
            with wp.ScopedCapture(device=dev) as cap:
                fn()
            run = lambda g=cap.graph: wp.capture_launch(g)  # noqa: E731
        run()
        wp.synchronize_device(dev)
        t0 = time.perf_counter()
        for _ in range(repeats):
            run()
        wp.synchronize_device(dev)
        times[name] = 1e3 * (time.perf_counter() - t0) / repeats
    (c1, m1, f1), (c2, m2, f2) = ([a.numpy() for a in outs[k]] for k in ("one_pass", "two_pass"))
    equal = bool(np.array_equal(c1, c2) and np.array_equal(f1, f2) and np.allclose(m1, m2, atol=1e-6))
    return times, equal, int(scratch.candidate_count.numpy()[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder")
    ap.add_argument("--split", default="train", help="split whose clips give the poses")
    ap.add_argument("--clips", type=int, default=300, help="first N clips of the split")
    ap.add_argument("--every", type=int, default=5, help="every k-th frame of them")
    ap.add_argument("--margin", type=float, default=0.0, help="the check's margin [m] (the rollout's default: 0)")
    ap.add_argument("--time-poses", type=int, nargs="*", default=[], help="also time the test on N poses (each N)")
    ap.add_argument("--device", default="cpu", help="Warp device of the timings (cpu, cuda, cuda:0)")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per variant")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "self_collision_pairs_cpu.json")
    args = ap.parse_args(argv)
    if args.clips < 1 or args.every < 1:
        raise InputError(f"--clips and --every must be >= 1, got {args.clips}, {args.every}")
    if any(n < 1 for n in args.time_poses) or args.repeats < 1:
        raise InputError(f"--time-poses and --repeats must be >= 1, got {args.time_poses}, {args.repeats}")
    from robotmdm.kernels.fk import forward_kinematics_batch, kinematics_model
    from robotmdm.kernels.self_collision import bounding_sphere_gaps
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.motion import states_from_features

    clips = load_dataset(args.dataset).split(args.split)[: args.clips]
    if not clips:
        raise InputError(f"--dataset {args.dataset}: split {args.split!r} has no clips")
    model = kinematics_model(None, "cpu")
    states = [states_from_features(c.features, float(c.fps)) for c in clips]
    cat = lambda name: np.concatenate([getattr(s, name)[:: args.every] for s in states])  # noqa: E731
    body_pos, body_quat = forward_kinematics_batch(model, cat("root_pos"), cat("root_quat"), cat("joint_pos"))
    gaps, pairs = bounding_sphere_gaps(model, body_pos, body_quat)
    passed = gaps <= args.margin  # (poses, pairs): on to the exact distance
    per_pose = passed.sum(axis=1)
    types = model.shape_type.numpy()
    by_type: dict[str, float] = {}
    for k, (a, b) in enumerate(pairs):
        name = "-".join(sorted((TYPE_NAMES[int(types[a])], TYPE_NAMES[int(types[b])])))
        by_type[name] = by_type.get(name, 0.0) + float(passed[:, k].mean())
    rec = {
        "command": "python bench/self_collision_pairs.py " + " ".join(argv or sys.argv[1:]),
        "dataset": str(args.dataset), "split": args.split, "clips": len(clips), "poses": int(len(per_pose)),
        "margin_m": args.margin, "pairs": int(pairs.shape[0]),
        "passed_per_pose": {"mean": float(per_pose.mean()), "p95": float(np.percentile(per_pose, 95)),
                            "max": int(per_pose.max())},
        "passed_per_pose_by_type": dict(sorted(by_type.items(), key=lambda kv: -kv[1])),
    }  # fmt: skip
    print(f"{rec['poses']} poses of {len(clips)} clips, {rec['pairs']} pairs, margin {args.margin} m")
    p = rec["passed_per_pose"]
    print(f"pairs on to the exact distance per pose: mean {p['mean']:.2f}, p95 {p['p95']:.0f}, max {p['max']}")
    for name, v in rec["passed_per_pose_by_type"].items():
        print(f"  {name:<16}{v:>7.2f}")
    equal_all = True
    if args.time_poses:
        timing_model = kinematics_model(None, args.device)  # an absent device: InputError naming --device
        rec["timing"] = {"device": str(timing_model.device), "repeats": args.repeats, "rows": []}
        print(f"\nper call [ms] on {timing_model.device} ({args.repeats} calls each):")
        print(
            f"{'poses':>7}  {'candidates':>10}  {'one pass':>10}  {'two passes':>10}  {'exact, every pair':>18}  equal"
        )
        for n in args.time_poses:
            times, equal, candidates = time_pair_tests(timing_model, body_pos, body_quat, n, args.margin, args.repeats)
            equal_all &= equal
            ref = times["one pass"]
            rec["timing"]["rows"].append(
                {"poses": n, "candidates": candidates, "ms_per_call": times, "outputs_equal": equal,
                 "one_pass_over_two_passes": ref / times["two passes"]}
            )  # fmt: skip
            t = list(times.values())
            print(f"{n:>7}  {candidates:>10}  {t[0]:>10.4f}  {t[1]:>10.4f}  {t[2]:>18.4f}  {equal}")
    print(f"wrote {atomic_write_json(args.out, rec)}")
    if not equal_all:
        print("self_collision_pairs: the one-pass and two-pass outputs differ", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "self_collision_pairs"))
