"""What a PPO run's progress.csv says, in the numbers the docs quote: iterations and env-steps the run added, its
throughput and its training episodes' fall rate at the start and at the end.

    python bench/progress_summary.py NAME=PROGRESS_CSV [...] [--window 50] [--out FILE.json]

Per run: first and last iteration, env-steps added (last row's ``env_steps`` less the step count before the first
row, i.e. first row's ``env_steps`` - worlds x steps per iteration, taken from the first two rows), the median of
``steps_per_s`` over the last ``--window`` iterations, and the mean of ``episode/fall_rate`` over the first and the
last ``--window`` iterations that logged one (the column is empty where no episode ended). Prints a table; writes
JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from pathlib import Path

from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors


def summarize(path: Path, window: int) -> dict:
    """The summary of one progress.csv (at least two rows, the runner's columns)."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as err:
        raise InputError(f"{path}: cannot read ({err.strerror})") from None
    need = {"iteration", "env_steps", "steps_per_s", "episode/fall_rate"}
    if len(rows) < 2 or not need <= set(rows[0]):
        raise InputError(f"{path}: not a PPO progress.csv with two rows or more (columns {sorted(need)})")
    steps = [int(r["env_steps"]) for r in rows]
    per_iteration = steps[1] - steps[0]
    falls = [float(r["episode/fall_rate"]) for r in rows if r["episode/fall_rate"]]
    return {
        "file": str(path),
        "first_iteration": int(rows[0]["iteration"]),
        "last_iteration": int(rows[-1]["iteration"]),
        "iterations": len(rows),
        "env_steps_added": steps[-1] - (steps[0] - per_iteration),
        "steps_per_s_median_last": statistics.median(float(r["steps_per_s"]) for r in rows[-window:]),
        "fall_rate_first": statistics.mean(falls[:window]) if falls else None,
        "fall_rate_last": statistics.mean(falls[-window:]) if falls else None,
        "window": window,
    }


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="NAME=PROGRESS_CSV ...")
    ap.add_argument("--window", type=int, default=50, help="iterations averaged at the start and at the end")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)
    if args.window < 1:
        raise InputError(f"--window must be >= 1, got {args.window}")
    pairs = name_value_pairs(args.runs, "runs", "NAME=PROGRESS_CSV")
    runs = {name: summarize(Path(p), args.window) for name, p in pairs.items()}
    print(f"{'run':<12}{'iterations':>18}{'env-steps':>14}{'steps/s (median)':>18}{'falls first -> last':>22}")
    for name, r in runs.items():
        fall = "-" if r["fall_rate_first"] is None else f"{r['fall_rate_first']:.3f} -> {r['fall_rate_last']:.3f}"
        its = f"{r['first_iteration']}-{r['last_iteration']}"
        print(f"{name:<12}{its:>18}{r['env_steps_added']:>14,}{r['steps_per_s_median_last']:>18,.0f}{fall:>22}")
    if args.out:
        print(f"wrote {atomic_write_json(args.out, {'what': __doc__.split(chr(10))[0], 'runs': runs})}")
    return 0


if __name__ == "__main__":
    sys.exit(run_reporting_user_errors(main, "progress_summary.py"))
