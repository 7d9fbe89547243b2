"""What each `finetune --data-filter` keeps of a labelled dataset: the label-free filters against the library's labels.

For the train split of a dataset whose clips carry defect labels (the procedural library), every filter of
learn/diffusion/finetune.py (`filter_training_clips`) is run as `finetune` runs it (the first --max-frames frames of
each clip): 'clean' (the labels themselves), 'critic' (the critic's Realism) and 'tracked' (one simulated tracking
with the policy, nominal robot, no fall first, then by mean reward) at each --keep fraction. Per row: clips kept, the
clean share among them (the labels' 'clean' keeps 100 %; the whole split is the baseline), and how many clips of each
defect were dropped. The label-free rows tell how well a filter would do on data without labels (imported mocap).

    python bench/data_filters.py --dataset runs/full_local/dataset --out docs/bench/data_filters_cpu.json
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from robotmdm.learn.diffusion.finetune import filter_training_clips, policy_tracker
from robotmdm.learn.diffusion.train_mdm import clips_from_dataset
from robotmdm.learn.rl.critic import load_critic
from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder with defect labels (its train split is used)")
    ap.add_argument("--critic", default="checkpoints/critic.pt", help="critic checkpoint ('critic' filter)")
    ap.add_argument("--policy", default="checkpoints/policy.pt", help="tracking policy ('tracked' filter)")
    ap.add_argument("--keep", type=float, nargs="+", default=[0.5, 0.7, 0.85], help="keep fractions to try")
    ap.add_argument("--max-frames", type=int, default=200, help="frames of each clip scored (the MDM's max_frames)")
    ap.add_argument("--device", default="cpu", help="device of the tracking simulation ('cpu' or 'cuda')")
    ap.add_argument("--out", default="docs/bench/data_filters_cpu.json", help="JSON output")
    args = ap.parse_args(argv)
    if not all(0 < k <= 1 for k in args.keep):
        raise InputError(f"--keep: {args.keep}, expected fractions in (0, 1]")
    t0 = time.perf_counter()
    clips, data_hash = clips_from_dataset(args.dataset)
    if not clips:
        raise InputError(f"--dataset {args.dataset}: no training clips")
    labelled = Counter(d for c in clips for d in c.defects)
    if not labelled:
        raise InputError(f"--dataset {args.dataset}: no clip carries a defect label; nothing to compare against")
    critic = load_critic(args.critic)
    fell_reward = policy_tracker(args.policy, args.device)([c.features[: args.max_frames] for c in clips])
    clean = np.array([not c.defects for c in clips])
    rows: list[dict] = []

    def row(name: str, mode: str, keep: float = 1.0) -> None:
        kept, info = filter_training_clips(
            clips, mode, critic, args.max_frames, keep, tracker=lambda motions: fell_reward
        )
        ids = {id(c) for c in kept}
        dropped = Counter(d for c in clips if id(c) not in ids for d in c.defects)
        rows.append({
            "filter": name,
            "kept": len(kept),
            "clean_share": float(np.mean([not c.defects for c in kept])),
            "defective_dropped": sum(1 for c in clips if c.defects and id(c) not in ids),
            "dropped_by_defect": {d: [dropped[d], n] for d, n in sorted(labelled.items())},
            "info": info,
        })  # fmt: skip

    row("all", "all")
    row("clean (labels)", "clean")
    for k in args.keep:
        row(f"critic {k:g}", "critic", k)
        row(f"tracked {k:g}", "tracked", k)
    fell = fell_reward[0]
    print(f"tracked once: {int(fell.sum())} of {len(clips)} clips fall (clean {fell[clean].mean():.3f}, "
          f"defective {fell[~clean].mean():.3f})")  # fmt: skip
    print(f"{'filter':<18}{'kept':>7}{'clean share':>13}{'defective dropped':>19}  dropped of each defect")
    for r in rows:
        drops = ", ".join(f"{d} {a}/{n}" for d, (a, n) in r["dropped_by_defect"].items())
        print(f"{r['filter']:<18}{r['kept']:>7}{r['clean_share']:>13.3f}{r['defective_dropped']:>19}  {drops}")
    write_benchmark_json(
        args.out,
        "bench/data_filters.py",
        {
            "dataset": args.dataset,
            "dataset_hash": data_hash,
            "critic": args.critic,
            "policy": args.policy,
            "max_frames": args.max_frames,
            "tracked_fell": int(fell_reward[0].sum()),
            "tracked_fall_rate": {
                "clean": float(fell_reward[0][clean].mean()),
                "defective": float(fell_reward[0][~clean].mean()),
            },
            "device": args.device,
            "wall_s": time.perf_counter() - t0,
            "rows": rows,
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "data_filters"))
