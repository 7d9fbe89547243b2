"""How many self-collision pairs per pose reach the exact distance (issue 22: what the rollout's self-collision check
costs per world).

The rollout's check (kernels/self_collision.py, ``pair_contacts_warp``, once per policy step) tests every allowed
shape pair by its bounding spheres first and computes the exact distance only where that lower bound is at or below
the margin (the rollout's ``self_collision_margin``, 0 m). This script counts, over dataset poses, the pairs that pass
that first test, per pose and per shape-type pair (``kernels.self_collision.bounding_sphere_gaps``).

    python bench/self_collision_pairs.py --dataset runs/full_local/dataset --clips 300 --every 5

Prints the table and writes the JSON given by --out.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

from robotmdm.robot.errors import InputError, run_reporting_user_errors  # noqa: E402

TYPE_NAMES = {0: "sphere", 1: "capsule", 2: "box"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder")
    ap.add_argument("--split", default="train", help="split whose clips give the poses")
    ap.add_argument("--clips", type=int, default=300, help="first N clips of the split")
    ap.add_argument("--every", type=int, default=5, help="every k-th frame of them")
    ap.add_argument("--margin", type=float, default=0.0, help="the check's margin [m] (the rollout's default: 0)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "bench" / "self_collision_pairs_cpu.json")
    args = ap.parse_args(argv)
    if args.clips < 1 or args.every < 1:
        raise InputError(f"--clips and --every must be >= 1, got {args.clips}, {args.every}")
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
    print(f"wrote {atomic_write_json(args.out, rec)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "self_collision_pairs"))
