"""Where does Eq. 7's critic gradient act? Its energy per feature-column group (issue 16, `finetune --critic-columns`).

The fine-tune moves the generator's prediction in MDM's normalised feature space, so the gradient that matters is
d v / d x_norm = (d v / d x) * std_MDM per column. For clips of a dataset (training split, no defect label by default;
their first ``--frames`` frames) this sums (d sum_t v(m_t) / d x_norm)^2 over clips and frames and reports each
group's share: root (height, planar velocity, yaw rate, rotation vector), leg DoFs, arm and neck DoFs (positions and
velocities together; the robot's ``lower_body_dofs`` / ``upper_body_dofs``), and the ten largest columns.

    python bench/critic_gradient_share.py --dataset runs/full_local/dataset --critic checkpoints/critic.pt \
        --mdm checkpoints/mdm.pt --clips 256 --out docs/bench/critic_gradient_share_cpu.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.learn.rl.critic import load_critic
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.description import load_robot
from robotmdm.robot.errors import InputError, run_reporting_user_errors
from robotmdm.robot.fileio import write_benchmark_json
from robotmdm.robot.motion import JOINT_POS, JOINT_VEL, ROOT_ROT, pad_motions

ROOT = Path(__file__).resolve().parents[1]


def column_groups() -> dict[str, np.ndarray]:
    """Feature columns (of the 47) of the root, the leg DoFs and the arm / neck DoFs."""
    robot = load_robot()
    legs, upper = robot.lower_body_dofs, robot.upper_body_dofs
    return {
        "root": np.arange(ROOT_ROT.stop),
        "legs": np.concatenate([JOINT_POS.start + legs, JOINT_VEL.start + legs]),
        "arms_neck": np.concatenate([JOINT_POS.start + upper, JOINT_VEL.start + upper]),
    }


def gradient_energy(critic, std: torch.Tensor, motions: list[np.ndarray]) -> np.ndarray:
    """(47,) sum over motions and frames of (d sum_t v(m_t) / d x_norm)^2, v the pessimistic value Eq. 7 maximises."""
    x, mask = pad_motions(motions)
    f = torch.from_numpy(x).float().requires_grad_(True)
    v, _ = critic.objective(f, torch.from_numpy(mask))
    (grad,) = torch.autograd.grad(v.sum(), f)
    return ((grad * std) ** 2).sum((0, 1)).double().numpy()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", required=True)
    p.add_argument("--critic", default=str(ROOT / "checkpoints" / "critic.pt"))
    p.add_argument(
        "--mdm", default=str(ROOT / "checkpoints" / "mdm.pt"), help="MDM whose feature std defines the normalised space"
    )
    p.add_argument("--clips", type=int, default=256, help="clips of the training split (dataset order)")
    p.add_argument("--frames", type=int, default=180, help="first frames of each clip")
    p.add_argument("--all-clips", action="store_true", help="include clips with a defect label")
    p.add_argument("--out", default="docs/bench/critic_gradient_share_cpu.json")
    args = p.parse_args(argv)
    ds = load_dataset(args.dataset)
    critic = load_critic(args.critic, "cpu", frozen=True)
    model, _, _ = load_mdm(args.mdm)
    std = model.normalizer.std.detach().float()
    clips = [c for c in ds.clips if c.split == "train" and (args.all_clips or not c.meta.get("defects"))]
    clips = clips[: args.clips]
    if not clips:
        raise InputError(f"{args.dataset}: no training clips to score")
    energy = gradient_energy(critic, std, [c.features[: args.frames] for c in clips])
    total = float(energy.sum())
    shares = {name: float(energy[cols].sum() / total) for name, cols in column_groups().items()}
    top = np.argsort(-energy)[:10]
    print(f"{len(clips)} clips x {args.frames} frames; share of the critic's gradient energy (MDM-normalised units):")
    for name, s in shares.items():
        print(f"  {name:<10} {s:.3f}")
    print("  largest columns: " + ", ".join(f"{int(c)} ({energy[c] / total:.3f})" for c in top))
    write_benchmark_json(
        args.out,
        "bench/critic_gradient_share.py",
        {
            "dataset": args.dataset,
            "dataset_hash": ds.data_hash,
            "critic": args.critic,
            "mdm": args.mdm,
            "clips": len(clips),
            "frames": args.frames,
            "share": shares,
            "top_columns": {str(int(c)): float(energy[c] / total) for c in top},
        },
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "critic_gradient_share"))
