"""Table 3 under four protocols (issue #16 scope 6): episodes from each motion's first frame or, as the
paper runs it, from a uniformly random frame; on the nominal robot and on the randomised one
(masses, friction, actuators, pushes; kernels/randomization.py). Mean +- 95 % interval over episodes.

Motions: generated from test captions (cycled) by every ``--models NAME=CKPT`` (one batch of
``--motions`` per model), each row set tracked by the same policy with learn.rl.track.evaluate_tracking.

CPU (small)::

    python bench/table3_protocols.py --dataset runs/ds --texts runs/robust_texts.npz --motions 32 \\
        --gen-seconds 5 --gen-steps 10 --episodes 64 --seconds 10 --out docs/bench/table3_protocols_cpu.json

GPU (full protocol): ``--motions 10000 --gen-seconds 10 --episodes 2048 --seconds 30 --device cuda``.
``--plant-feet`` adds rows ``NAME+plant``: the same motions with the root path from the planted feet (``generate
--plant-feet``, robot/plant_feet.py); ``--project-limits`` rows ``NAME+limits``: the same motions projected onto the
joint limits (``generate --project-limits``), the plain rows then the raw samples whatever the model card recommends
(without it every row is sampled as ``generate`` samples it, the card's projection included). Every row records its
mean fraction of frames outside a joint range (``joint_limit_frames_mean``). ``--verified N`` (issue #16 item 7,
"verified best-of-16") samples N candidates per prompt instead of one; the plain rows track each prompt's first
candidate (no selection), the rows ``NAME+verifiedN`` (and ``NAME+plant+verifiedN``) what ``generate --candidates N
--verify`` returns from the same candidates (learn.app.verified.select_candidates: the critic's best
``--verify-top-k`` tracked once from the first frame on the nominal robot, the best-ranked that stood). Prints a table
and writes JSON; each finished row is written at once (a cut-short call keeps them).

CPU, verified best-of-16 (the rows of docs/RESULTS.md)::

    python bench/table3_protocols.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \
        --motions 16 --verified 16 --episodes 256 --seconds 30 --protocols first_frame/nominal \
        random_frame/nominal random_frame/randomised --plant-feet --critic checkpoints/critic.pt \
        --models RobotMDM=checkpoints/robotmdm.pt MDM=checkpoints/mdm.pt --seed 2 \
        --out docs/bench/table3_verified_cpu.json
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from robotmdm.robot.devices import default_device
from robotmdm.robot.errors import name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
PROTOCOLS = {
    "first_frame/nominal": {"random_start": False, "randomize": False},
    "random_frame/nominal": {"random_start": True, "randomize": False},
    "first_frame/randomised": {"random_start": False, "randomize": True},
    "random_frame/randomised": {"random_start": True, "randomize": True},
}


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.kernels.tracking import ERROR_TERMS
    from robotmdm.learn.app.verified import SelectConfig, select_candidates
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import generate_for_prompts, joint_limit_violation, project_onto_limits_many
    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.motion import Motion
    from robotmdm.robot.plant_feet import foot_slide_many, plant_feet_many

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset folder (test captions)")
    ap.add_argument("--models", nargs="*", default=[f"MDM={shipped('mdm.pt')}", f"RobotMDM={shipped('robotmdm.pt')}"])
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument(
        "--policies", nargs="+", default=None, metavar="NAME=CHECKPOINT",
        help="track every row with each of these policies, on the same generated motions (rows 'ROW PROTOCOL @NAME'; "
        "instead of --policy): a candidate against the default without sampling twice",
    )  # fmt: skip
    ap.add_argument("--texts", default=None, help="text-embedding cache of the captions")
    ap.add_argument("--no-encoder", action="store_true", help="cache only (the GPU machine)")
    ap.add_argument("--motions", type=int, default=64, help="generated motions per model")
    ap.add_argument("--gen-seconds", type=float, default=10.0)
    ap.add_argument("--gen-steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--gen-sampler", choices=["ddpm", "ddim"], default=None, help="sampler (default: each model's)")
    ap.add_argument(
        "--gen-guidance-interval", type=float, nargs=2, metavar=("LO", "HI"), default=None,
        help="guidance only at noise fractions in (LO, HI] (generate --guidance-interval; default: every step)",
    )  # fmt: skip
    ap.add_argument("--episodes", type=int, default=2048)
    ap.add_argument("--seconds", type=float, default=30.0, help="episode length [s]")
    ap.add_argument("--protocols", nargs="*", default=list(PROTOCOLS), help=f"some of {list(PROTOCOLS)}")
    ap.add_argument("--device", default=default_device(), help="torch device of sampling (default: cuda where present)")
    ap.add_argument("--sim-device", default=None, help="Warp device (default: CUDA where present)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--critic", default=None, help="also score every model's motions by this critic's Realism")
    ap.add_argument("--plant-feet", action="store_true", help="also track each model's motions planted (NAME+plant)")
    ap.add_argument(
        "--project-limits", action="store_true",
        help="also track each model's motions projected onto the joint limits (NAME+limits: generate --project-limits)",
    )  # fmt: skip
    ap.add_argument(
        "--verified",
        type=int,
        default=0,
        metavar="N",
        help="N candidates per prompt: plain rows track the first, NAME+verifiedN the verified pick",
    )
    ap.add_argument("--verify-top-k", type=int, default=4, help="candidates per prompt tracked by --verified")
    ap.add_argument(
        "--verify-randomize", action="store_true",
        help="--verified certifies on the randomised robot with pushes (generate --verify --randomize; rows "
        "NAME+verifiedNrK)",
    )  # fmt: skip
    ap.add_argument(
        "--verify-draws", type=int, default=1, metavar="K",
        help="with --verify-randomize: randomised robots each tracked candidate must stand on (--verify-draws)",
    )  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "table3_protocols_cpu.json"))
    args = ap.parse_args(argv)
    if args.verified == 1 or args.verified < 0:
        ap.error(f"--verified {args.verified}: give N >= 2 candidates per prompt (or 0 for none)")
    if args.verify_draws < 1 or (args.verify_draws > 1 and not args.verify_randomize):
        ap.error(f"--verify-draws {args.verify_draws}: give K >= 1, and K > 1 only with --verify-randomize")
    if args.policies is not None and args.verified:
        ap.error("--policies with --verified: the verified pick is certified by one policy; give --policy")
    policies = name_value_pairs(args.policies, "--policies", "NAME=CHECKPOINT") if args.policies else {"": args.policy}
    dataset = load_dataset(args.dataset)
    test = dataset.split("test")
    captions = [c.captions[0] for c in test if c.captions]
    prompts = [captions[k % len(captions)] for k in range(args.motions)]
    out = {
        "what": "Table 3 per protocol: first vs random start frame, nominal vs randomised robot; mean, ci95",
        "host": platform.node(), "cpu": platform.processor() or platform.machine(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "settings": vars(args), "rows": {}, "times_s": {},
    }  # fmt: skip
    critic = None
    if args.critic:
        # Issue 16's range check: Realism of generated motions against the best dataset clip's, of the test split
        # (the stricter reference of earlier runs) and of every split (the range of the data the critic learnt on).
        from robotmdm.learn.rl.critic import load_critic, realism_of_motions

        critic = load_critic(args.critic, args.device)
        all_r = realism_of_motions(critic, [c.features for c in dataset.clips])  # one pass; the test split a subset
        data_r = all_r[np.array([c.split == "test" for c in dataset.clips])]
        out["realism_dataset_test"] = {"mean": float(np.nanmean(data_r)), "max": float(np.nanmax(data_r)),
                                       "clips": int(np.isfinite(data_r).sum()), "critic": args.critic}  # fmt: skip
        best = int(np.nanargmax(all_r))
        out["realism_dataset_all"] = {"max": float(all_r[best]), "split_of_max": dataset.clips[best].split,
                                      "clips": int(np.isfinite(all_r).sum())}  # fmt: skip
    joint_range = load_robot().joint_range

    def track_rows(row_name: str, fs: list[np.ndarray], fps: float, speeds: list[float] | None) -> None:
        """Track the motions ``fs`` under every protocol as rows ``row_name <protocol>``, writing the JSON after each
        (``speeds``: their planted-foot speeds where planting measured them, else measured here)."""
        t = time.perf_counter()
        if speeds is None:  # host numpy over the pool: ~14 ms per 10-s motion on one core, minutes for 10,000
            speeds = [r["planted_speed_mps"] for r in foot_slide_many(fs, fps)]
        out.setdefault("planted_foot_speed_mps_mean", {})[row_name] = float(np.mean(speeds))
        jl = [joint_limit_violation(f, joint_range) for f in fs]
        out.setdefault("joint_limit_frames_mean", {})[row_name] = float(np.mean(jl))
        out["times_s"][f"{row_name}/foot_slide_and_limits"] = time.perf_counter() - t
        keys = (*ERROR_TERMS, "fall_rate", "falls_per_episode")
        for proto in args.protocols:
            cfg = EvaluateTrackingConfig(episodes=args.episodes, episode_seconds=args.seconds, device=args.sim_device,
                                         seed=args.seed, progress=False, **PROTOCOLS[proto])  # fmt: skip
            for tag, policy in policies.items():  # one policy unnamed (--policy): the rows as they always were
                t = time.perf_counter()
                res = evaluate_tracking(policy, fs, fps, cfg)
                at = f" @{tag}" if tag else ""
                out["rows"][f"{row_name} {proto}{at}"] = {k: res[k] for k in keys}
                out["times_s"][f"{row_name}/{proto}{at}"] = time.perf_counter() - t
                atomic_write_json(Path(args.out), out)

    for name, ckpt in name_value_pairs(args.models, "--models", "NAME=CHECKPOINT").items():
        t0 = time.perf_counter()
        per = max(args.verified, 1)  # candidates per prompt, request-major
        cands = generate_for_prompts(Path(ckpt), [p for p in prompts for _ in range(per)], args.gen_seconds,
                                     args.seed, steps=args.gen_steps, sampler=args.gen_sampler,
                                     device=args.device, batch_size=256, guidance_interval=args.gen_guidance_interval,
                                     text_cache=args.texts, allow_encoder=not args.no_encoder,
                                     project_limits=False if args.project_limits else None)  # fmt: skip
        ms = cands[::per]  # each prompt's first candidate: the plain rows (no selection)
        feats = [m.features for m in ms]
        out["times_s"][f"{name}/generate"] = time.perf_counter() - t0
        if critic is not None:
            r = realism_of_motions(critic, feats)
            top = out["realism_dataset_test"]["max"]
            out.setdefault("realism", {})[name] = {
                "mean": float(np.nanmean(r)), "p99": float(np.nanpercentile(r, 99)), "max": float(np.nanmax(r)),
                "fraction_above_best_dataset_clip": float(np.mean(r > top)),  # the test split's best (earlier runs)
                "fraction_above_best_clip_any_split": float(np.mean(r > out["realism_dataset_all"]["max"])),
            }  # fmt: skip
        # Every candidate as sampled ("") and, with --plant-feet, planted once ("+plant"), with --project-limits
        # projected ("+limits"); a row is a list of candidate indices into one of these (its planted-foot speed from
        # plant_feet's report where there is one). Each source's plain rows are tracked (and written) before the next
        # source is made: planting and projecting 10,000 motions takes minutes of the host's cores, and a call cut
        # short keeps the rows it finished.
        fps, raw = cands[0].fps, [m.features for m in cands]
        sources = {"": raw}  # the plain rows: each prompt's first candidate, [::per]
        slide: dict[str, list[float]] = {}  # planted-foot speeds from planting's report; the rest measured per row
        track_rows(name, raw[::per], fps, None)
        if args.plant_feet:  # the same motions with the root path from the planted feet (generate --plant-feet)
            t = time.perf_counter()
            planted = plant_feet_many(raw, fps)
            out["times_s"][f"{name}+plant/plant_feet"] = time.perf_counter() - t
            sources["+plant"] = [f for f, _ in planted]
            slide["+plant"] = [rep["slide_after_mps"] for _, rep in planted]
            track_rows(name + "+plant", sources["+plant"][::per], fps, slide["+plant"][::per])
        if args.project_limits:  # the same motions projected onto the joint limits (generate --project-limits)
            t = time.perf_counter()
            sources["+limits"] = [f for f, _ in project_onto_limits_many(raw, fps)]
            out["times_s"][f"{name}+limits/project"] = time.perf_counter() - t
            track_rows(name + "+limits", sources["+limits"][::per], fps, None)
        if args.verified:  # generate --candidates N --verify on the same candidates, as sampled and planted
            sel = SelectConfig(
                candidates=per,
                verify=True,
                top_k=args.verify_top_k,
                critic=args.critic,
                policy=args.policy,
                device=args.device,
                sim_device=args.sim_device,
                seed=args.seed,
                randomize=args.verify_randomize,
                draws=args.verify_draws,
            )
            certified_on = f"r{args.verify_draws}" if args.verify_randomize else ""  # the randomised robots' count
            for tag, cf in list(sources.items()):
                t = time.perf_counter()
                res = select_candidates([Motion(f, fps) for f in cf], [repr(p) for p in prompts], sel)
                row = f"{name}{tag}+verified{per}{certified_on}"
                out["times_s"][f"{row}/select"] = time.perf_counter() - t
                out.setdefault("verification", {})[row] = {
                    "passed": int(sum(m.meta["certificate"]["passed"] for m in res.motions)),
                    "of": len(res.motions), "top_k": min(args.verify_top_k, per),
                    "critic_rank_of_pick": [m.meta["selection"]["critic_rank"] for m in res.motions],
                }  # fmt: skip
                speeds = [slide[tag][i] for i in res.picks] if tag in slide else None
                track_rows(row, [cf[i] for i in res.picks], fps, speeds)
    cols = (*ERROR_TERMS, "fall_rate")
    print(f"{'row':44s} " + " ".join(f"{c:>20s}" for c in cols))
    for row, r in out["rows"].items():
        cells = [f"{r[c]['mean']:.3f} +- {r[c]['ci95']:.3f}" for c in cols]
        print(f"{row:44s} " + " ".join(f"{c:>20s}" for c in cells))
    for name, r in out.get("realism", {}).items():
        print(f"Realism {name}: mean {r['mean']:.2f}, max {r['max']:.4f}, "
              f"{100 * r['fraction_above_best_dataset_clip']:.2f} % above the best test clip "
              f"({out['realism_dataset_test']['max']:.4f}), {100 * r['fraction_above_best_clip_any_split']:.2f} % "
              f"above the best clip of any split ({out['realism_dataset_all']['max']:.4f})")  # fmt: skip
    for row, v in out.get("verification", {}).items():
        print(f"{row}: {v['passed']} of {v['of']} prompts with a passing certificate (top {v['top_k']} tracked)")
    print(f"wrote {args.out} ({sum(out['times_s'].values()):.0f} s)")
    return 0 if np.isfinite([r["fall_rate"]["mean"] for r in out["rows"].values()]).all() else 1


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "table3_protocols"))
