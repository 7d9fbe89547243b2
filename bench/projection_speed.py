"""Speed of the joint-limit projection (``generate --project-limits``, learn/diffusion/generate.py): seconds per
motion one at a time and over a process pool, on test motions of the dataset. Prints a table and writes JSON.

    python bench/projection_speed.py --dataset runs/full_local/dataset --workers 1 2 \\
        --out docs/bench/projection_speed_cpu.json

``--package-root DIR`` times the ``robotmdm`` package found in DIR instead (a folder holding a ``robotmdm`` link to
another checkout, e.g. a ``git worktree`` of an older commit), to compare two versions on one machine in one run.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (its test split)")
    ap.add_argument("--motions", type=int, default=64, help="test motions of at least --min-frames frames")
    ap.add_argument("--min-frames", type=int, default=290, help="frames a motion has at least (30 fps)")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes; the best is kept")
    ap.add_argument("--workers", type=int, nargs="*", default=[], help="pool sizes to time (project_onto_limits_many)")
    ap.add_argument("--package-root", default=None, help="folder with the robotmdm package to time")
    ap.add_argument("--out", default=None, help="JSON to write")
    args = ap.parse_args(argv)
    import robotmdm.learn.diffusion.generate as gen  # from --package-root where given (put on the path below)
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.errors import InputError
    from robotmdm.robot.fileio import atomic_write_json

    clips = [c.features for c in load_dataset(args.dataset).split("test") if c.features.shape[0] >= args.min_frames]
    clips = clips[: args.motions]
    if not clips:
        raise InputError(f"--dataset {args.dataset}: no test motion with >= {args.min_frames} frames")
    fps = 30.0
    gen.project_onto_limits(clips[0], fps)  # imports and first-call set-up, untimed
    rows = []

    def timed(name: str, run) -> None:
        best = float("inf")
        for _ in range(args.repeats):
            t = time.perf_counter()
            run()
            best = min(best, time.perf_counter() - t)
        rows.append({"variant": name, "motions": len(clips), "s_per_motion": best / len(clips), "wall_s": best})

    timed("one at a time", lambda: [gen.project_onto_limits(f, fps) for f in clips])
    for w in args.workers:
        if not hasattr(gen, "project_onto_limits_many"):
            raise InputError(f"--workers: the package at {gen.__file__} has no project_onto_limits_many")
        timed(f"pool of {w}", lambda w=w: gen.project_onto_limits_many(clips, fps, workers=w))
    print(f"{'variant':16s} {'motions':>8s} {'s/motion':>10s} {'wall [s]':>9s}   ({gen.__file__})")
    for r in rows:
        print(f"{r['variant']:16s} {r['motions']:8d} {r['s_per_motion']:10.4f} {r['wall_s']:9.2f}")
    if args.out:
        atomic_write_json(Path(args.out), {
            "benchmark": "bench/projection_speed.py", "command": " ".join(sys.argv), "package": gen.__file__,
            "hardware": platform.processor() or platform.machine(), "frames_min": args.min_frames,
            "repeats": args.repeats, "rows": rows,
        })  # fmt: skip
    return 0


if __name__ == "__main__":
    if "--package-root" in sys.argv[:-1]:  # before the first robotmdm import, so that it is the one timed
        sys.path.insert(0, str(Path(sys.argv[sys.argv.index("--package-root") + 1]).resolve()))
    from robotmdm.robot.errors import run_reporting_user_errors

    raise SystemExit(run_reporting_user_errors(main, "projection_speed.py"))
