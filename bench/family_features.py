"""What a generator gets wrong about one library family, feature by feature.

Generates motions from ``--captions`` training captions of ``--family`` (drawn with ``--seed``) and compares
them with the family's clean test clips: the mean |root yaw rate| [rad/s] and root speed [m/s] of each side, and
the feature columns whose means differ most, in units of the train split's per-column std (columns named:
root height, root velocity, yaw rate, root rotation, joint angles and velocities by joint name). Used for the
paraphrase test's failures (docs/RESULTS.md "Session 19": generated spins turn like the data but lack its
arms-out pose).

    python bench/family_features.py --dataset runs/full_local/dataset --text-cache runs/full_local/texts.npz \\
        --family spin --out docs/bench/family_features_spin_cpu.json
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from robotmdm.learn.diffusion.generate import generate
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, ROOT_HEIGHT, ROOT_ROT, ROOT_VEL_XY, ROOT_YAW_RATE


def column_names() -> list[str]:
    """A name for each of the FEATURE_DIM feature columns."""
    names = [""] * FEATURE_DIM
    names[ROOT_HEIGHT] = "root_height"
    for i, axis in zip(range(*ROOT_VEL_XY.indices(FEATURE_DIM)), "xy"):
        names[i] = f"root_vel_{axis}"
    names[ROOT_YAW_RATE] = "root_yaw_rate"
    for i, axis in zip(range(*ROOT_ROT.indices(FEATURE_DIM)), "xyz"):
        names[i] = f"root_rot_{axis}"
    joints = load_robot().joint_names
    for sl, kind in ((JOINT_POS, "pos"), (JOINT_VEL, "vel")):
        for i, j in zip(range(*sl.indices(FEATURE_DIM)), joints):
            names[i] = f"{j}_{kind}"
    return names


def root_stats(features: np.ndarray) -> tuple[float, float]:
    """(mean |yaw rate| [rad/s], mean root speed [m/s]) of (n, 47) features."""
    return float(np.abs(features[:, ROOT_YAW_RATE]).mean()), float(
        np.linalg.norm(features[:, ROOT_VEL_XY], axis=1).mean()
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (train captions, clean test clips, meta 'family')")
    ap.add_argument("--family", default="spin", help="library family")
    ap.add_argument("--checkpoint", default="checkpoints/mdm.pt", help="diffusion model")
    ap.add_argument("--captions", type=int, default=4, help="training captions drawn")
    ap.add_argument("--samples", type=int, default=2, help="motions per caption")
    ap.add_argument("--seconds", type=float, default=5.0, help="motion length [s]")
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--text-cache", default=None, help="caption embedding cache (.npz)")
    ap.add_argument("--top", type=int, default=6, help="columns listed")
    ap.add_argument("--out", default=None, help="JSON output")
    args = ap.parse_args()
    if min(args.captions, args.samples, args.top) < 1 or not args.seconds > 0:
        raise InputError("--captions, --samples and --top must be >= 1 and --seconds > 0")
    t0 = time.perf_counter()
    ds = load_dataset(args.dataset)
    train = ds.split("train")
    caps = sorted({t for c in train if c.meta.get("family") == args.family for t in c.captions})
    real = [c.features for c in ds.split("test") if c.meta.get("family") == args.family and not c.meta.get("defects")]
    if len(caps) < args.captions or not real:
        raise InputError(
            f"--family {args.family!r}: {len(caps)} training captions and {len(real)} clean test clips "
            f"in {args.dataset} (need {args.captions} and 1)"
        )
    prompts = [caps[i] for i in np.random.default_rng(args.seed).choice(len(caps), args.captions, replace=False)]
    motions = generate(
        args.checkpoint, prompts, seconds=args.seconds, samples=args.samples, seed=args.seed,
        guidance=args.guidance, device="cpu", text_cache=args.text_cache,
    )  # fmt: skip
    gen = [m.features for m in motions]
    std = np.concatenate([c.features for c in train]).std(0) + 1e-6
    diff = (np.concatenate(gen).mean(0) - np.concatenate(real).mean(0)) / std
    names = column_names()
    top = np.argsort(-np.abs(diff))[: args.top]
    rs_real, rs_gen = np.array([root_stats(f) for f in real]).mean(0), np.array([root_stats(f) for f in gen]).mean(0)
    print(f"{args.family}: {len(gen)} generated from {args.captions} training captions, {len(real)} clean test clips")
    print(f"mean |yaw rate| [rad/s]: real {rs_real[0]:.2f}, generated {rs_gen[0]:.2f}; root speed [m/s]: "
          f"real {rs_real[1]:.2f}, generated {rs_gen[1]:.2f}")  # fmt: skip
    print(
        "largest mean differences (generated - real, train std): "
        + ", ".join(f"{names[i]} {diff[i]:+.2f}" for i in top)
    )
    doc = {
        "benchmark": "bench/family_features.py",
        "command": " ".join(sys.argv),
        "family": args.family,
        "checkpoint": args.checkpoint,
        "prompts": prompts,
        "generated": len(gen),
        "real_clean_test_clips": len(real),
        "yaw_rate_abs_mean_radps": {"real": rs_real[0], "generated": rs_gen[0]},
        "root_speed_mean_mps": {"real": rs_real[1], "generated": rs_gen[1]},
        "mean_difference_in_train_std": {names[i]: float(diff[i]) for i in top},
        "wall_s": time.perf_counter() - t0,
    }
    if args.out:
        atomic_write_json(args.out, doc)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "family_features"))
