"""Issue #17's tracking table in one command: every policy on every motion set, the same protocol per set.

Sets are ``NAME=DATASET[:SPLIT[:clean]]`` (a dataset folder, its split, ``clean`` for clips without
injected defects) or ``NAME=DIR`` of .npz motions. Each (policy, set) pair is
:func:`robotmdm.learn.rl.track.evaluate_tracking` with ``--episodes`` worlds of ``--seconds`` (nominal
robot, first-frame starts unless ``--random-start``, seed ``--seed``): the five Table 3 errors and the
fall rate, mean +- 95 % interval over episodes, the same numbers `robotmdm evaluate tracking` prints.
A set may override the protocol with ``@EPISODES,SECONDS`` (the library's Table 3 protocol is 30-s episodes).

    python bench/tracking_real.py --policies shipped=checkpoints/policy.pt new=runs/policy_new.pt \\
        --sets cmu131=runs/cmu cmu_heldout=runs/cmu_heldout cmu_train=runs/cmu_train \\
        library_clean=runs/full_local/dataset:test:clean@256,30 --episodes 32 --seconds 5 \\
        --out docs/bench/tracking_real_cpu.json

Prints a table and writes the JSON after every row (a cut-short run keeps what it measured).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from robotmdm.robot.errors import name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def parse_set(spec: str) -> tuple[str, str, str, bool, tuple[int, float] | None]:
    """``NAME=PATH[:SPLIT[:clean]][@EPISODES,SECONDS]`` -> (name, path, split, clean_only, protocol)."""
    name, eq, rest = spec.partition("=")
    if not eq or not name or not rest:
        raise SystemExit(f"--sets {spec!r}: expected NAME=PATH[:SPLIT[:clean]][@EPISODES,SECONDS]")
    rest, _, proto = rest.partition("@")
    protocol = None
    if proto:
        try:
            e, s = proto.split(",")
            protocol = (int(e), float(s))
        except ValueError:
            raise SystemExit(f"--sets {spec!r}: '@{proto}' is not EPISODES,SECONDS") from None
    path, _, tail = rest.partition(":")
    split, _, flag = tail.partition(":")
    if flag not in ("", "clean"):
        raise SystemExit(f"--sets {spec!r}: unknown flag {flag!r} (only 'clean')")
    return name, path, split or "train", flag == "clean", protocol


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.kernels.tracking import ERROR_TERMS
    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking
    from robotmdm.robot.dataset import load_dataset_motions
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.motion import load_motion_folder

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policies", nargs="+", required=True, help="NAME=CHECKPOINT ...")
    ap.add_argument("--sets", nargs="+", required=True, help="NAME=DATASET[:SPLIT[:clean]][@EPISODES,SECONDS] ...")
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=5.0, help="episode length [s]")
    ap.add_argument("--random-start", action="store_true", help="episodes start at a random frame")
    ap.add_argument("--randomize", action="store_true", help="domain-randomised robot with pushes")
    ap.add_argument("--device", default=None, help="Warp device (default: CUDA where present)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "tracking_real_cpu.json"))
    args = ap.parse_args(argv)
    policies = list(name_value_pairs(args.policies, "--policies", "NAME=CHECKPOINT").items())
    for name, ckpt in policies:
        if not Path(ckpt).is_file():
            raise SystemExit(f"--policies {name}={ckpt}: no such checkpoint")
    sets = [parse_set(s) for s in args.sets]
    doc: dict = {
        "what": "tracking errors and fall rate of each policy on each motion set (learn.rl.track.evaluate_tracking)",
        "host": platform.node(), "cpu": platform.processor() or platform.machine(),
        "load_average_1min_at_start": os.getloadavg()[0], "settings": vars(args), "rows": {},
    }  # fmt: skip
    cols = (*ERROR_TERMS, "fall_rate")
    for set_name, path, split, clean, protocol in sets:
        is_dataset = (Path(path) / "manifest.json").is_file()
        motions, fps = load_dataset_motions(path, split, clean) if is_dataset else load_motion_folder(path)
        episodes, seconds = protocol or (args.episodes, args.seconds)
        for pol_name, ckpt in policies:
            t0 = time.perf_counter()
            cfg = EvaluateTrackingConfig(episodes=episodes, episode_seconds=seconds, randomize=args.randomize,
                                         random_start=args.random_start, device=args.device, seed=args.seed,
                                         progress=False)  # fmt: skip
            res = evaluate_tracking(ckpt, motions, fps, cfg)
            row = {k: res[k] for k in (*cols, "falls_per_episode", "fall_rate_by_cause") if k in res}
            row.update(policy=ckpt, set=path, split=split, clean_only=clean, motions=len(motions),
                       episodes=episodes, seconds=seconds, wall_s=time.perf_counter() - t0)  # fmt: skip
            doc["rows"][f"{set_name} / {pol_name}"] = row
            atomic_write_json(Path(args.out), doc)
            cells = " ".join(f"{row[c]['mean']:7.3f} +- {row[c]['ci95']:.3f}" for c in cols)
            print(f"{set_name + ' / ' + pol_name:32s} {cells}", flush=True)
    print(f"columns: {', '.join(cols)}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "tracking_real"))
