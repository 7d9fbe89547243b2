"""Do sliding feet predict falls, and does planting them help? On saved generated candidates.

Reads the candidates that ``bench/timeline.py --save-candidates`` wrote (features (N, n, 47), fps) and, for
each, the planted-foot speed of the reference (robot.plant_feet.foot_slide: how fast feet on the ground
slide), then tracks every candidate once from its first frame to its end with the shipped policy, as
sampled and with its feet planted (robot.plant_feet.plant_feet), on the nominal robot (seed ``--seed``)
and on the randomised one with pushes (seed ``--seed + 1000``). Reports how well the reference's slide
separates the candidates that fell from those that stood (AUC: the probability that a fallen candidate
slides faster than a standing one) and the fall counts of both versions.

    python bench/foot_slide.py runs/tl100/seed1_cand.npz --out docs/bench/foot_slide_seed1_cpu.json

Prints a summary and writes the JSON.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(x_pos > x_neg) + P(=) / 2 over all pairs (the Mann-Whitney AUC); nan when a side is empty."""
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    d = np.asarray(pos)[:, None] - np.asarray(neg)[None, :]
    return float(((d > 0).sum() + 0.5 * (d == 0).sum()) / d.size)


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.plant_feet import foot_slide_many, plant_feet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidates", help="a .npz of bench/timeline.py --save-candidates")
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "foot_slide_cpu.json"))
    args = ap.parse_args(argv)
    try:
        z = np.load(args.candidates)
        feats, fps = np.asarray(z["features"]), float(z["fps"])
    except (OSError, KeyError, ValueError) as err:
        ap.error(f"{args.candidates}: not a candidates file of bench/timeline.py ({err})")
    t0 = time.perf_counter()
    planted = [plant_feet(f, fps)[0] for f in feats]
    plant_s = time.perf_counter() - t0
    versions = {"as sampled": list(feats), "planted": planted}
    doc: dict = {
        "command": "python bench/foot_slide.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "candidates": int(len(feats)), "seconds": float((feats.shape[1] - 1) / fps), "policy": args.policy,
        "plant_s": plant_s, "rows": {},
    }  # fmt: skip
    for name, fs in versions.items():
        slide = np.array([r["planted_speed_mps"] for r in foot_slide_many(list(fs), fps)])
        row: dict = {"planted_foot_speed_mps": {"median": float(np.median(slide)), "mean": float(slide.mean())}}
        for robot, randomize, seed in (("nominal", False, args.seed), ("randomized", True, args.seed + 1000)):
            res = simulate_tracking(args.policy, fs, fps, TrackConfig(device=None, randomize=randomize, seed=seed))
            fell = np.array([r.fell for r in res])
            row[robot] = {
                "seed": seed, "fell": int(fell.sum()), "of": int(len(fell)),
                "slide_median_mps_fell": float(np.median(slide[fell])) if fell.any() else None,
                "slide_median_mps_stood": float(np.median(slide[~fell])) if (~fell).any() else None,
                "auc_slide_vs_fell": auc(slide[fell], slide[~fell]),
                "fell_per_candidate": fell.tolist(),
            }  # fmt: skip
        doc["rows"][name] = row
        atomic_write_json(args.out, doc)
    for name, row in doc["rows"].items():
        print(f"{name}: planted-foot speed median {100 * row['planted_foot_speed_mps']['median']:.2f} cm/s")
        for robot in ("nominal", "randomized"):
            r = row[robot]
            print(f"  {robot:10s} fell {r['fell']:3d} of {r['of']}, AUC(slide, fell) {r['auc_slide_vs_fell']:.2f}")
    print(f"wrote {args.out} (planting {plant_s:.1f} s for {len(feats)} candidates)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "foot_slide"))
