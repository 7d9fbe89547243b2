"""How hard each augmentation of `dataset augment` (robot/augment.py) makes tracking for a policy.

One augmented copy of each of the first ``--clips`` clean clips of a dataset split (optionally only the
families whose name contains one of ``--families``), under several configurations: the originals,
each augmentation alone (every other draw degenerate: no warp, no offsets, no mirror), everything
but one, and the shipped default. Each set is :func:`robotmdm.learn.rl.track.evaluate_tracking`
with ``--episodes`` worlds of ``--seconds`` (nominal robot, first-frame starts, seed ``--seed``):
Table 3's errors and the fall rate, mean +- 95 % interval over episodes.

    python bench/augment_difficulty.py --dataset runs/full_local/dataset --clips 160 \\
        --out docs/bench/augment_difficulty_cpu.json

Prints a table and writes the JSON after every row.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]

ALONE = {
    "time warp": ("speed", "warp_amplitude"),
    "root tilt": ("tilt_pitch_deg", "tilt_roll_deg"),
    "crouch": ("crouch_rad",),
    "toe-out": ("toe_out_rad",),
    "higher step": ("step_height_rad",),
    "arms and neck": ("shoulder_pitch_rad", "shoulder_roll_rad", "elbow_rad", "neck_pitch_rad"),
}
"""Each augmentation's AugmentConfig fields; a row "X alone" keeps their shipped defaults."""


def configs() -> dict:
    from robotmdm.robot.augment import AugmentConfig

    none = dict(
        speed=(1.0, 1.0), warp_amplitude=0.0, tilt_pitch_deg=(0.0, 0.0), tilt_roll_deg=0.0, crouch_rad=(0.0, 0.0),
        toe_out_rad=(0.0, 0.0), step_height_rad=(0.0, 0.0), shoulder_pitch_rad=0.0, shoulder_roll_rad=0.0,
        elbow_rad=0.0, neck_pitch_rad=(0.0, 0.0), mirror_prob=0.0,
    )  # fmt: skip
    base = AugmentConfig(copies=1)
    out: dict = {"originals": None}
    for name, fields in ALONE.items():
        out[f"{name} alone"] = dataclasses.replace(base, **{**none, **{f: getattr(base, f) for f in fields}})
    out["default without the higher step"] = dataclasses.replace(base, step_height_rad=(0.0, 0.0))
    out["default (all, mirrors 0.5)"] = base
    return out


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking
    from robotmdm.robot.augment import augment_clips
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder")
    ap.add_argument("--split", default="train")
    ap.add_argument("--clips", type=int, default=160, help="first N clean clips of the split")
    ap.add_argument("--families", default="", help="comma-separated substrings of family names (default: all)")
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--episodes", type=int, default=160)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "augment_difficulty_cpu.json"))
    args = ap.parse_args(argv)
    if args.clips < 1 or args.episodes < 1:
        ap.error("--clips and --episodes must be >= 1")
    fams = [f for f in args.families.split(",") if f]
    clips = [c for c in load_dataset(args.dataset).split(args.split) if not c.meta.get("defects")]
    if fams:
        clips = [c for c in clips if any(f in str(c.meta.get("family", "")) for f in fams)]
    clips = clips[: args.clips]
    if not clips:
        ap.error(f"{args.dataset}: no clean {args.split} clips" + (f" of families {fams}" if fams else ""))
    doc = {
        "command": "python bench/augment_difficulty.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "policy": args.policy, "dataset": args.dataset, "split": args.split, "families": fams,
        "clips": len(clips), "protocol": f"{args.episodes} episodes x {args.seconds:g} s, nominal robot, "
        f"first-frame starts, seed {args.seed}", "rows": {},
    }  # fmt: skip
    heads = ("root rot [deg]", "upper [deg]", "lower [deg]", "fall rate")
    print(f"{'set':36s} " + " ".join(f"{h:>15s}" for h in heads))
    for name, cfg in configs().items():
        t0 = time.perf_counter()
        cs = clips if cfg is None else augment_clips(clips, cfg)
        r = evaluate_tracking(
            args.policy, [c.features for c in cs], cs[0].fps,
            EvaluateTrackingConfig(episodes=args.episodes, episode_seconds=args.seconds, device=args.device,
                                   seed=args.seed, progress=False),
        )  # fmt: skip
        row = {k: r[k] for k in ("root_rot_deg", "upper_dof_deg", "lower_dof_deg", "fall_rate")}
        row["motions"], row["wall_s"] = len(cs), time.perf_counter() - t0
        row["augment"] = None if cfg is None else dataclasses.asdict(cfg)
        doc["rows"][name] = row
        cells = [
            f"{r[k]['mean']:6.3f} +- {r[k]['ci95']:.3f}"
            for k in ("root_rot_deg", "upper_dof_deg", "lower_dof_deg", "fall_rate")
        ]
        print(f"{name:36s} " + " ".join(f"{c:>15s}" for c in cells), flush=True)
        atomic_write_json(args.out, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "augment_difficulty"))
