"""Per-family tracking table of a policy (issue: tracking controller, item 3).

Every clip of a dataset split is tracked from its first frame to its end in its own world (the
nominal robot, no pushes); errors are averaged over the steps before a fall. Rows: each family,
split into clean and defective clips, plus the clean / defective totals. Prints the table and
writes JSON and markdown.

    python bench/tracking_report.py --policy checkpoints/policy.pt --dataset runs/dataset --split test
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = [
    ("root_lin_vel_mps", "root lin vel [m/s]", "{:.3f}"),
    ("root_ang_vel_radps", "root ang vel [rad/s]", "{:.3f}"),
    ("root_rot_deg", "root rot [deg]", "{:.2f}"),
    ("upper_dof_deg", "upper DoFs [deg]", "{:.2f}"),
    ("lower_dof_deg", "lower DoFs [deg]", "{:.2f}"),
    ("fall_rate", "fall rate", "{:.3f}"),
    ("mean_episode_s", "mean length [s]", "{:.2f}"),
    ("mean_reward", "mean reward", "{:.3f}"),
    ("clips", "clips", "{:d}"),
]


def markdown(report: dict, header: str) -> str:
    lines = [header, "", "| rows | " + " | ".join(c[1] for c in COLUMNS) + " |", "|---" * (len(COLUMNS) + 1) + "|"]
    order = sorted(report, key=lambda k: (k in ("clean", "defective"), k))
    for key in order:
        row = report[key]
        cells = [fmt.format(row[name]) for name, _, fmt in COLUMNS]
        name = f"**{key}**" if key in ("clean", "defective") else key
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from robotmdm.learn.rl.track import TrackConfig, tracking_report
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default=str(ROOT / "checkpoints" / "policy.pt"))
    p.add_argument("--dataset", default=str(ROOT / "runs" / "dataset"))
    p.add_argument("--split", default="test")
    p.add_argument("--max-clips", type=int, default=None)
    p.add_argument("--device", default=None)
    p.add_argument("--out", default=str(ROOT / "docs" / "bench" / "tracking_report.json"))
    p.add_argument("--markdown", default=str(ROOT / "docs" / "TRACKING.md"))
    args = p.parse_args(argv)

    clips = load_dataset(args.dataset).split(args.split)[: args.max_clips]
    t0 = time.perf_counter()
    report = tracking_report(args.policy, clips, TrackConfig(device=args.device), batch=1024)
    elapsed = time.perf_counter() - t0
    card = json.loads(Path(str(args.policy) + ".json").read_text())
    meta = {
        "policy": str(args.policy),
        "policy_iterations": card.get("iterations"),
        "policy_env_steps": card.get("steps"),
        "policy_trained_on": card.get("device"),
        "dataset": str(args.dataset),
        "split": args.split,
        "clips": len(clips),
        "device": args.device or "default",
        "host": platform.machine(),
        "seconds": elapsed,
    }
    atomic_write_json(args.out, {"meta": meta, "rows": report})
    header = (
        f"# Tracking report\n\nPolicy `{Path(args.policy).name}` ({meta['policy_iterations']} PPO iterations, "
        f"{meta['policy_env_steps']:,} env steps); {len(clips)} clips of split `{args.split}` of `{args.dataset}`, "
        "each tracked from its first frame to its end on the nominal robot (no pushes, no randomisation); "
        "errors averaged over the policy steps before a fall. Made with:\n\n"
        f"    python bench/tracking_report.py --policy {args.policy} --dataset {args.dataset} --split {args.split}"
    )
    text = markdown(report, header)
    atomic_write_bytes(args.markdown, text.encode())
    print(text)
    print(f"wrote {args.out} and {args.markdown} ({elapsed:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "tracking_report"))
