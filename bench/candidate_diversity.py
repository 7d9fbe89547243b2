"""How different are a model's candidates for one prompt? (issue #16: why best-of-N verification gains more
on MDM than on RobotMDM.) For each of ``--prompts`` test captions, ``--candidates`` 10-s motions per model
(50 steps, guidance 2.5, the sampler of ``generate --candidates``); per prompt the mean over candidate pairs of
the joint-angle RMS distance [deg] and of the root's final horizontal distance [m]; mean +- 95 % interval
over prompts. Prints a table and writes JSON.

    python bench/candidate_diversity.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \\
        --prompts 8 --candidates 8 --seed 2 --out docs/bench/candidate_diversity_cpu.json
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.motion import states_from_features

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (test captions)")
    ap.add_argument("--models", nargs="*", default=[f"MDM={shipped('mdm.pt')}", f"RobotMDM={shipped('robotmdm.pt')}"])
    ap.add_argument("--texts", default=None, help="text-embedding cache of the captions")
    ap.add_argument("--prompts", type=int, default=8)
    ap.add_argument("--candidates", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "candidate_diversity_cpu.json"))
    args = ap.parse_args(argv)
    if args.candidates < 2:
        ap.error(f"--candidates {args.candidates}: need at least 2 to compare")
    test = load_dataset(args.dataset).split("test")
    prompts = [c.captions[0] for c in test if c.captions][: args.prompts]
    out = {"what": __doc__.splitlines()[0], "settings": vars(args), "prompts": prompts, "rows": {}}
    for name, ckpt in name_value_pairs(args.models, "--models", "NAME=CHECKPOINT").items():
        ms = generate_for_prompts(Path(ckpt), [p for p in prompts for _ in range(args.candidates)], args.seconds,
                                  args.seed, steps=args.steps, text_cache=args.texts)  # fmt: skip
        joint_rms, root_dist = [], []
        for r in range(len(prompts)):
            st = [states_from_features(m.features, m.fps) for m in ms[r * args.candidates : (r + 1) * args.candidates]]
            pairs = list(itertools.combinations(range(len(st)), 2))
            # RMS over frames and joints of the joint-angle difference [rad -> deg]; final root xy distance [m].
            joint_rms.append(np.mean([np.degrees(np.sqrt(np.mean((st[i].joint_pos - st[j].joint_pos) ** 2)))
                                      for i, j in pairs]))  # fmt: skip
            root_dist.append(np.mean([np.linalg.norm(st[i].root_pos[-1, :2] - st[j].root_pos[-1, :2])
                                      for i, j in pairs]))  # fmt: skip
        out["rows"][name] = {
            key: {"mean": float(np.mean(v)), "ci95": float(1.96 * np.std(v, ddof=1) / math.sqrt(len(v))),
                  "per_prompt": [float(x) for x in v]}
            for key, v in (("joint_rms_deg", joint_rms), ("root_final_xy_m", root_dist))
        }  # fmt: skip
        atomic_write_json(Path(args.out), out)
    print(f"{'model':<12}{'joint RMS [deg]':>22}{'root final xy [m]':>22}   (pairs of candidates, per prompt)")
    for name, r in out["rows"].items():
        j, x = r["joint_rms_deg"], r["root_final_xy_m"]
        print(f"{name:<12}{j['mean']:>14.2f} +- {j['ci95']:<5.2f}{x['mean']:>14.3f} +- {x['ci95']:<5.3f}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "candidate_diversity"))
