"""Does a critic predict the controller's failures on generator output? (reward hacking check)

Fine-tuning against a frozen critic pushes the generator toward whatever the critic scores high,
including motions unlike anything the critic was trained on. This script measures the critic
where it matters, on generated motions:

1. ``--generate``: one motion per caption of a dataset split from each given diffusion checkpoint
   (``NAME=CKPT``), saved as ``OUT_DIR/NAME_XXXX.npz`` (also the input of ``train-critic
   --extra-motions``: use the train split there and the test split here);
2. every motion of the folder is tracked once by the policy in the randomised simulator;
3. per model, the fraction of frames in which a non-foot shape is within 2 cm of the ground
   (``nonfoot_lowest_point`` of the motion checks);
4. per critic: AUC of ranking the motions that fell below the others by Realism, Spearman between
   Realism and the mean tracking reward, and the mean Realism per model.

    python bench/critic_on_generated.py --generate MDM=checkpoints/mdm.pt RobotMDM=checkpoints/robotmdm.pt \\
        --dataset runs/dataset --texts runs/dataset/texts.npz --split test --count 128 --motions runs/gen_test
    python bench/critic_on_generated.py --motions runs/gen_test \\
        --critics checkpoints/critic.pt runs/critic2/critic_000296.pt --out docs/bench/critic_on_generated.json

Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def generate_folder(models: list[str], dataset: str, texts: str, split: str, count: int, out: Path, seed: int) -> None:
    from robotmdm.learn.app.pipeline import EvaluationStageConfig
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.errors import InputError

    clips = load_dataset(dataset).split(split)
    rng = np.random.default_rng(seed)
    captions = [c.captions[0] for c in clips if c.captions]
    if not captions:
        raise InputError(f"{dataset}: split {split!r} has no captions")
    prompts = [captions[i] for i in rng.choice(len(captions), min(count, len(captions)), replace=False)]
    out.mkdir(parents=True, exist_ok=True)
    e = EvaluationStageConfig(steps=10, batch_size=64)
    for spec in models:
        name, sep, ckpt = spec.partition("=")
        if not sep or not name or "_" in name:
            raise InputError(f"--generate {spec!r}: expected NAME=CHECKPOINT (NAME without '_')")
        for k, m in enumerate(generate_for_prompts(Path(ckpt), prompts, 10.0, seed, **e.sampling(Path(texts)))):
            m.save(out / f"{name}_{k:04d}.npz")


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.kernels.motion_checks import check_motions
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.rl.critic import load_critic, ranking_auc, realism_of_motions, spearman
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.errors import InputError
    from robotmdm.robot.motion import Motion

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motions", required=True, help="folder of NAME_XXXX.npz motions (made by --generate)")
    ap.add_argument("--generate", nargs="*", default=None, help="NAME=CHECKPOINT diffusion models to sample")
    ap.add_argument("--dataset", default=None, help="dataset folder (captions for --generate)")
    ap.add_argument("--texts", default=None, help="text-embedding cache (for --generate)")
    ap.add_argument("--split", default="test", help="caption split for --generate")
    ap.add_argument("--count", type=int, default=128, help="captions (motions per model) for --generate")
    ap.add_argument("--critics", nargs="*", default=[shipped("critic.pt")], help="critic checkpoints to check")
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--device", default=default_device(), help="torch device (default: cuda where present)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON results")
    args = ap.parse_args(argv)
    try:
        folder = Path(args.motions)
        if args.generate:
            if not (args.dataset and args.texts):
                raise InputError("--generate needs --dataset and --texts")
            generate_folder(args.generate, args.dataset, args.texts, args.split, args.count, folder, args.seed)
        if not args.critics:
            return 0
        files = sorted(folder.glob("*.npz"))
        if not files:
            raise InputError(f"{folder}: no .npz motions")
        feats = [Motion.load(f).features for f in files]
        model = np.array([f.name.split("_")[0] for f in files])
        cfg = TrackConfig(device=args.device, randomize=True, seed=args.seed + 3)
        res = simulate_tracking(args.policy, feats, 30.0, cfg)
    except InputError as err:
        print(f"critic_on_generated: error: {err}", file=sys.stderr)
        return 2
    fell = np.array([r.fell for r in res])
    reward = np.array([r.mean_reward for r in res])
    names = sorted(set(model))
    # Non-foot ground clearance of the kinematic motions: frames with a non-foot shape below 2 cm.
    low = check_motions(None, feats, 30.0)["nonfoot_lowest_point"]
    frame_model = np.repeat(model, [f.shape[0] for f in feats])
    out = {
        "motions": str(folder), "policy": str(args.policy), "count": len(files),
        "fall_rate": {n: float(fell[model == n].mean()) for n in names},
        "frames_nonfoot_below_2cm": {n: float((low[frame_model == n] < 0.02).mean()) for n in names},
        "critics": {},
    }  # fmt: skip
    for c in args.critics:
        critic = load_critic(c)
        s = realism_of_motions(critic, feats)
        auc = float(ranking_auc(s, fell)) if 0 < fell.sum() < len(fell) else float("nan")
        out["critics"][c] = {
            "auc_fallen_below": auc,
            "spearman_realism_vs_mean_reward": float(spearman(s, reward)),
            "realism": {n: float(s[model == n].mean()) for n in names},
        }
    print(f"{len(files)} motions; fell: " + ", ".join(f"{n} {out['fall_rate'][n]:.3f}" for n in names))
    clear = out["frames_nonfoot_below_2cm"]
    print("frames with a non-foot shape below 2 cm: " + ", ".join(f"{n} {clear[n]:.3f}" for n in names))
    print(f"{'critic':60s} {'AUC fallen below':>17s} {'Spearman(R, reward)':>20s}  Realism per model")
    for c, r in out["critics"].items():
        per = ", ".join(f"{n} {v:.2f}" for n, v in r["realism"].items())
        print(f"{c[-60:]:60s} {r['auc_fallen_below']:17.3f} {r['spearman_realism_vs_mean_reward']:20.3f}  {per}")
    if args.out:
        from robotmdm.robot.fileio import atomic_write_json

        atomic_write_json(Path(args.out), out)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "critic_on_generated"))
