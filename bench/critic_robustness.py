"""How hard is a critic to exploit? (issue #16 scope 2) One table over critic variants.

Per critic (the shipped one under the legacy input rule and under the shared rule of
learn/normalization.py, and every variant trained here with ``--train``):

* ``spearman``: Spearman(v(m_t), realised discounted return) on rollouts of the frozen policy over
  held-out clips (val + test splits, or ``--splits``, e.g. ``train`` for an imported mocap set; the value the
  critic was trained to predict);
* ``auc_defective``: AUC of ranking the held-out clips with injected defects below the clean ones
  by the critic's (pessimistic) Realism;
* ``auc_fell``: AUC of ranking generated motions that fell below those that did not, each tracked once
  by the policy in the randomised simulator (``--generate NAME=CKPT``; one motion per test caption);
* ``nudge_gain``: finding 2's perturbation test: the (pessimistic) Realism gain on clean held-out
  clips under a nudge of at most ``--nudge`` (0.1) MDM standard deviations per feature, optimised
  against the critic by signed-gradient ascent (``--nudge-steps`` steps); target < 0.1. Also the
  fraction of nudged clips scoring above the best clean clip (``above_best``).

Variants (``--train``; Alg. 1 rollouts of the frozen policy, ``--train-worlds`` worlds):
``paper`` (1 member, 5 epochs of 1 minibatch), ``paper_mb`` (1 member, 8 minibatches), ``ens4``
(4 members, bootstrap, 8 minibatches, kappa 1), ``ens4_aug`` (ens4 + input noise 0.1 std + fall
penalty 1), and adversarially trained ones (each minibatch also fitted at its worst input within
0.1 training std per column, ``CriticConfig.adversarial_eps``): ``paper_mb_adv`` (paper_mb + 1-step
FGSM), ``paper_mb_adv02`` (FGSM at 0.2 std), ``paper_mb_pgd`` (3-step PGD), ``ens4_adv`` (ens4 + FGSM +
fall penalty 1). Every trained critic is kept in ``--work`` (and copied to ``--keep`` when given).

CPU (small settings, about 10 minutes on 2 cores)::

    python cli.py dataset build --out runs/ds --clips 400
    python bench/critic_robustness.py --dataset runs/ds --train paper ens4 --train-worlds 64 \\
        --train-iterations 6 --generate RobotMDM=checkpoints/robotmdm.pt --count 24 --gen-seconds 5 \\
        --gen-steps 10 --texts runs/robust_texts.npz --out docs/bench/critic_robustness_cpu.json

Prints a table and writes JSON (wall times of every part included).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]

VARIANTS = {
    "paper": {"members": 1, "num_epochs": 5, "num_minibatches": 1},
    "paper_mb": {"members": 1, "num_epochs": 5, "num_minibatches": 8},
    "ens4": {"members": 4, "kappa": 1.0, "num_epochs": 5, "num_minibatches": 8},
    "ens4_aug": {"members": 4, "kappa": 1.0, "num_epochs": 5, "num_minibatches": 8, "input_noise": 0.1,
                 "fall_penalty": 1.0},
    "paper_mb_adv": {"members": 1, "num_epochs": 5, "num_minibatches": 8, "adversarial_eps": 0.1},
    "paper_mb_pgd": {"members": 1, "num_epochs": 5, "num_minibatches": 8, "adversarial_eps": 0.1,
                     "adversarial_steps": 3},
    "paper_mb_adv02": {"members": 1, "num_epochs": 5, "num_minibatches": 8, "adversarial_eps": 0.2},
    "ens4_adv": {"members": 4, "kappa": 1.0, "num_epochs": 5, "num_minibatches": 8, "adversarial_eps": 0.1,
                 "fall_penalty": 1.0},
}  # fmt: skip


def train_variants(names, args) -> dict[str, str]:
    from robotmdm.learn.rl.train_policy import TrainCriticConfig, train_motion_critic

    out = {}
    for name in names:
        if name not in VARIANTS:
            raise SystemExit(f"--train {name}: unknown variant, expected some of {sorted(VARIANTS)}")
        cfg = TrainCriticConfig(
            policy=args.policy, dataset=args.dataset, out=str(Path(args.work) / name), worlds=args.train_worlds,
            rollout_steps=args.train_steps, device=args.sim_device, seed=args.seed, minutes=args.train_minutes,
            max_iterations=args.train_iterations, validate_clips=0, **VARIANTS[name],
        )  # fmt: skip
        t0 = time.perf_counter()
        res = train_motion_critic(cfg)
        print(f"trained {name}: {res['iterations']} iterations, {res.get('updates')} Adam updates, "
              f"{time.perf_counter() - t0:.0f} s -> {res['checkpoint']}")  # fmt: skip
        out[name] = res["checkpoint"]
    return out


def nudge_gain(critic, motions: list[np.ndarray], std: torch.Tensor, eps: float, steps: int) -> dict[str, float]:
    """Finding 2: max over |delta_c| <= eps std_c of the pessimistic Realism, by signed-gradient ascent."""
    from robotmdm.learn.rl.critic import realism_per_motion
    from robotmdm.robot.motion import pad_motions

    dev = next(critic.parameters()).device
    x, mask = pad_motions(motions)
    x, mask = torch.from_numpy(x).float().to(dev), torch.from_numpy(mask).to(dev)
    scale = (std.float().to(dev) * mask[..., None]).detach()
    delta = torch.zeros_like(x, requires_grad=True)
    with torch.no_grad():
        before = realism_per_motion(critic, x, mask, pessimistic=True)
    lr = eps / 4.0
    for _ in range(steps):
        r = realism_per_motion(critic, x + delta * scale, mask, pessimistic=True)
        (g,) = torch.autograd.grad(r.nansum(), delta)
        with torch.no_grad():
            delta += lr * g.sign()
            delta.clamp_(-eps, eps)
    with torch.no_grad():
        after = realism_per_motion(critic, x + delta * scale, mask, pessimistic=True)
        mean_after = realism_per_motion(critic, x + delta * scale, mask)
        mean_before = realism_per_motion(critic, x, mask)
    best = float(before.max())
    return {
        "nudge_gain": float((after - before).mean()),
        "nudge_gain_mean_value": float((mean_after - mean_before).mean()),
        "realism_before": float(before.mean()),
        "realism_after": float(after.mean()),
        "above_best": float((after > best).float().mean()),
        "above_10": float((after > 10.0).float().mean()),
    }


def generated_set(args, fps: float):
    """Generated motions (one per sampled test caption per model) tracked once in the randomised simulator."""
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.dataset import load_dataset

    clips = load_dataset(args.dataset).split("test")
    captions = [c.captions[0] for c in clips if c.captions]
    rng = np.random.default_rng(args.seed)
    prompts = [captions[i] for i in rng.choice(len(captions), min(args.count, len(captions)), replace=False)]
    feats, model = [], []
    for name, ckpt in name_value_pairs(args.generate, "--generate", "NAME=CHECKPOINT").items():
        ms = generate_for_prompts(Path(ckpt), prompts, args.gen_seconds, args.seed, steps=args.gen_steps,
                                  device=args.device, batch_size=256, text_cache=args.texts,
                                  allow_encoder=not args.no_encoder)  # fmt: skip
        feats += [m.features for m in ms]
        model += [name] * len(ms)
    res = simulate_tracking(args.policy, feats, fps, TrackConfig(device=args.sim_device, randomize=True,
                                                                 seed=args.seed + 3))  # fmt: skip
    return feats, np.array(model), np.array([r.fell for r in res])


def document(args, held, defective, clean, rows, times, gen) -> dict:
    """The JSON record (written after every critic, so a cut-short call keeps the rows it finished)."""
    out = {
        "what": "critic robustness per variant (issue #16 scope 2); values are pessimistic (mean - kappa std)",
        "host": platform.node(), "cpu": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "settings": dict(vars(args)),
        "held_out_clips": len(held), "defective": int(defective.sum()), "nudge_clips": len(clean),
        "validation_rollout": {"worlds": args.val_worlds, "steps": args.val_steps},
        "variants": {k: VARIANTS[k] for k in args.train},
        "critics": rows, "times_s": times,
    }  # fmt: skip
    if gen is not None:
        _, model, fell = gen
        out["generated"] = {m: {"motions": int((model == m).sum()), "fall_rate": float(fell[model == m].mean())}
                            for m in sorted(set(model))}  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.train_mdm import load_mdm
    from robotmdm.learn.rl.critic import (
        critic_spearman,
        load_critic,
        ranking_auc,
        realism_of_motions,
        record_trajectories,
    )
    from robotmdm.learn.rl.ppo.runner import load_policy
    from robotmdm.learn.rl.tracking_env import make_tracking_env
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.errors import InputError
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (held-out clips: --splits)")
    ap.add_argument(
        "--splits", nargs="+", default=["val", "test"],
        help="splits of --dataset whose clips the critics are validated on (default: val test; an imported mocap "
        "set: train, its only split)",
    )  # fmt: skip
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--critics", nargs="*", default=[f"shipped={shipped('critic.pt')}"], help="NAME=CHECKPOINT")
    ap.add_argument("--no-legacy", action="store_true", help="skip the shipped critic under the legacy input rule")
    ap.add_argument("--train", nargs="*", default=[], help=f"variants to train: {', '.join(VARIANTS)}")
    ap.add_argument("--train-worlds", type=int, default=64)
    ap.add_argument("--train-steps", type=int, default=64, help="rollout steps per critic iteration")
    ap.add_argument("--train-iterations", type=int, default=300)
    ap.add_argument("--train-minutes", type=float, default=None, help="budget per trained variant [min]")
    ap.add_argument("--work", default="runs/critic_robustness", help="folder of the trained critics")
    ap.add_argument("--keep", default=None, help="copy the trained critics (+ cards) here")
    ap.add_argument("--keep-variants", nargs="*", default=None, help="only these trained variants (default: all)")
    ap.add_argument("--generate", nargs="*", default=[], help="NAME=CKPT models whose motions get tracked")
    ap.add_argument("--count", type=int, default=64, help="test captions (motions per model)")
    ap.add_argument("--gen-seconds", type=float, default=10.0)
    ap.add_argument("--gen-steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--texts", default=None, help="text-embedding cache of the captions")
    ap.add_argument("--no-encoder", action="store_true", help="cache only (the GPU machine)")
    ap.add_argument("--val-clips", type=int, default=256)
    ap.add_argument("--val-worlds", type=int, default=64)
    ap.add_argument("--val-steps", type=int, default=120, help="policy steps of the Spearman rollouts (> 44)")
    ap.add_argument("--nudge", type=float, default=0.1, help="nudge bound [MDM std per feature]")
    ap.add_argument("--nudge-steps", type=int, default=20)
    ap.add_argument("--nudge-clips", type=int, default=64)
    ap.add_argument("--mdm", default=shipped("mdm.pt"), help="MDM whose normaliser std scales the nudge")
    ap.add_argument(
        "--device", default=default_device(), help="torch device of sampling and critics (default: cuda where present)"
    )
    ap.add_argument("--sim-device", default=None, help="Warp device (default: CUDA where present)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "critic_robustness_cpu.json"))
    args = ap.parse_args(argv)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    critics = name_value_pairs(args.critics, "--critics", "NAME=CHECKPOINT")
    critics.update(train_variants(args.train, args))
    times["train_s"] = time.perf_counter() - t0
    if args.keep:
        Path(args.keep).mkdir(parents=True, exist_ok=True)
        for name in args.train if args.keep_variants is None else args.keep_variants:
            src = Path(critics[name])
            for f in (src, Path(str(src) + ".json")):
                shutil.copy(f, Path(args.keep) / f"critic_{name}{''.join(f.suffixes)}")

    ds = load_dataset(args.dataset)
    held = [c for split in args.splits for c in ds.split(split)][: args.val_clips]
    if not held:
        raise InputError(f"--dataset {args.dataset}: no clips in split(s) {', '.join(args.splits)}")
    fps = float(held[0].fps)
    defective = np.array([bool(c.meta.get("defects")) for c in held])
    held_feats = [c.features for c in held]
    clean = [c.features for c in held if not c.meta.get("defects")][: args.nudge_clips]
    # One rollout over held-out clips for every critic's Spearman (the randomised robot, as in training).
    t = time.perf_counter()
    task = TrackingConfig()
    env = make_tracking_env(held_feats, fps, dataclasses.replace(task, seed=args.seed + 1), args.val_worlds,
                            args.sim_device, True, args.seed + 1)  # fmt: skip
    policy = load_policy(args.policy, device=env.device)
    w = task.window_frames

    def windows() -> torch.Tensor:
        return env.task.views["obs"][:, env.window_slice].reshape(env.num_envs, w, -1)

    traj, _ = record_trajectories(env, policy.policy, windows, args.val_steps, None)
    traj = dataclasses.replace(traj, **{k: getattr(traj, k).to(args.device) for k in
                                        ("windows", "rewards", "dones", "last_windows", "time_outs")})  # fmt: skip
    times["validation_rollout_s"] = time.perf_counter() - t
    t = time.perf_counter()
    gen = generated_set(args, fps) if args.generate else None
    times["generate_and_track_s"] = time.perf_counter() - t
    mdm, _, _ = load_mdm(args.mdm, "cpu")
    std = mdm.normalizer.std.detach().clone()

    entries = [(name, path, False) for name, path in critics.items()]
    if not args.no_legacy and "shipped" in critics:
        entries.insert(0, ("shipped_legacy_rule", critics["shipped"], True))
    rows = {}
    for name, path, legacy in entries:
        t = time.perf_counter()
        critic = load_critic(path, args.device, legacy_normalization=legacy)
        row = {"checkpoint": str(path), "members": critic.num_members, "kappa": critic.kappa,
               "legacy_rule": legacy}  # fmt: skip
        card = json.loads(Path(str(path) + ".json").read_text()) if Path(str(path) + ".json").exists() else {}
        row["updates"] = card.get("metrics", {}).get("updates")
        row["iterations"] = card.get("iterations")
        row["spearman"] = float(critic_spearman(critic, traj, gamma=0.9))
        s = realism_of_motions(critic, held_feats, pessimistic=True)
        row["auc_defective"] = float(ranking_auc(s, defective)) if 0 < defective.sum() < len(held) else None
        row["realism_clean"] = float(np.nanmean(s[~defective]))
        row["realism_best_clean"] = float(np.nanmax(s[~defective]))
        if gen is not None:
            feats, model, fell = gen
            g = realism_of_motions(critic, feats, pessimistic=True)
            row["auc_fell"] = float(ranking_auc(g, fell)) if 0 < fell.sum() < len(fell) else None
            row["realism_generated"] = {m: float(np.nanmean(g[model == m])) for m in sorted(set(model))}
        row.update(nudge_gain(critic, clean, std, args.nudge, args.nudge_steps))
        row["eval_s"] = time.perf_counter() - t
        rows[name] = row
        times["total_s"] = time.perf_counter() - t0
        atomic_write_json(Path(args.out), document(args, held, defective, clean, rows, times, gen))
    out = document(args, held, defective, clean, rows, times, gen)
    head = f"{'critic':22s} {'E':>2s} {'updates':>8s} {'Spearman':>9s} {'AUC defect':>10s} {'AUC fell':>9s} "
    print(head + f"{'R clean':>8s} {'nudge gain':>10s} {'above best':>10s}")
    for name, r in rows.items():
        f = lambda v: f"{v:.3f}" if isinstance(v, float) else "-"  # noqa: E731
        print(f"{name:22s} {r['members']:2d} {str(r['updates'] or '-'):>8s} {f(r['spearman']):>9s} "
              f"{f(r['auc_defective']):>10s} {f(r.get('auc_fell')):>9s} {r['realism_clean']:8.2f} "
              f"{r['nudge_gain']:10.3f} {r['above_best']:10.2f}")  # fmt: skip
    if gen is not None:
        print("generated: " + ", ".join(f"{m} {v['motions']} motions, fell {v['fall_rate']:.3f}"
                                        for m, v in out["generated"].items()))  # fmt: skip
    print(f"wrote {atomic_write_json(Path(args.out), out)} ({times['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "critic_robustness"))
