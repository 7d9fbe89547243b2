"""Timelines: how the windows are joined, measured at the seams, and what a long timeline costs.

For each join (``hard``: independent segments cut together, no overlap; ``blend``: overlapping windows
averaged at every reverse step; ``continue``: each window inpaints its first frames from the previous
one; ``JOIN@S``: that join with an overlap of S seconds instead of ``--transition``) it samples random
6-segment timelines of ``--seconds`` (segment lengths drawn in [5, 15] s and rescaled to the total;
prompts from the dataset's test captions) with the given checkpoint, and compares frames near a seam
(within ``--seam-s`` of a segment boundary) with the frames inside the segments:

- joint-speed violations (``kernels.motion_checks``: any joint faster than its actuator's top speed)
  from the motion's joint-velocity columns, and from central differences of its joint positions;
- RMS joint acceleration [rad/s^2] (second differences of the joint positions);
- the mismatch between the velocity columns and the positions' differences [rad/s].

Each join is measured as sampled (``JOIN:raw``; ``hard`` only so) and with the seams projected onto the
joint speed and acceleration limits as ``generate`` does by default (``JOIN``:
``learn.diffusion.timeline.limit_seams`` on the same samples; its time is added to the wall time).

It also times one timeline of ``--seconds`` (wall clock, batch 1) and, with ``--track N``, tracks N
timelines of 30 s with the shipped policy (Table 3 protocol, 30-s episodes: the fall rate). ``--timelines 0``
(or ``--methods ''``) skips the seam part; the tracked timelines are drawn after the seam part's, so the same
``--seed`` and ``--timelines`` give the same tracked timelines.

With ``--track-candidates N`` (> 1) each tracked timeline gets N candidates (all in one sampling batch) and
one is chosen by the verified path of ``generate --candidates N --verify`` (``learn.app.verified.
select_candidates``: the critic's ranking, the best ``--verify-top`` K tracked on the NOMINAL robot, seed
``--seed``, the best-ranked one that did not fall). Three picks per timeline are then tracked once each, from
the start to the end of the timeline (``learn.rl.track.simulate_tracking``): ``first`` (candidate 0, no
selection), ``critic`` (the critic's best of N, no simulation) and ``verified``; each on (a) the nominal robot
(for ``verified`` the certificate's own rollout again: the fraction that did not fall is the fraction of
timelines with a passing certificate) and (b) the domain-randomised robot with pushes under seed ``--seed +
1000``, which the verification never saw (the held-out number). Each pick is tracked in its own batch of worlds
with the same seed, so timeline r meets the same randomised robot and pushes in every row (paired rows).
``--verify-rounds R`` adds a fourth pick, ``verified_rounds``: ``generate --verify-rounds R``'s rule
(``select_in_rounds``): a timeline whose verified pick fell gets N fresh candidates (sampling seed + k * 1000 in
round k), up to R rounds. ``--save-candidates F.npz`` keeps the first round's candidates (the expensive part on
a CPU); ``--load-candidates F.npz`` verifies and tracks them again without sampling (same ``--seed``,
``--track``, ``--track-segments`` and ``--track-candidates``). ``--plant-feet`` re-derives every candidate's
root path from its planted feet before the selection (``generate --plant-feet``, robot/plant_feet.py; the
saved candidates stay as sampled, so one sampling serves both).

    python bench/timeline.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \\
        --timelines 4 --out docs/bench/timeline_cpu.json
    python bench/timeline.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \
        --timelines 1 --methods '' --track 20 --track-candidates 4 --out docs/bench/timeline_verified_cpu.json

Writes the JSON (``--out``) and prints a table.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def seam_stats(
    feats: list[np.ndarray], ranges: list[list[tuple[int, int]]], fps: float, seam: int, device: str = "cpu"
) -> dict:
    """Seam vs inside statistics of motions (n, 47) with segment ranges (module docstring)."""
    from robotmdm.kernels.motion_checks import check_motions
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.motion import JOINT_POS, JOINT_VEL, joint_velocities

    robot = load_robot()
    fd = []
    for f in feats:
        g = f.copy()
        g[:, JOINT_VEL] = joint_velocities(f[:, JOINT_POS].astype(np.float64), fps)
        fd.append(g)
    cols = check_motions(robot, feats, fps, device)["joint_speed_excess"].max(axis=1) > 1e-5
    diffs = check_motions(robot, fd, fps, device)["joint_speed_excess"].max(axis=1) > 1e-5
    zone, acc, mismatch = [], [], []
    for f, g, rg in zip(feats, fd, ranges):
        n = f.shape[0]
        z = np.zeros(n, dtype=bool)
        for a, _ in rg[1:]:
            z[max(a - seam, 0) : a + seam] = True
        zone.append(z)
        q = f[:, JOINT_POS].astype(np.float64)
        a2 = np.zeros(n)
        a2[1:-1] = np.sqrt(np.mean(((q[2:] - 2 * q[1:-1] + q[:-2]) * fps**2) ** 2, axis=1))
        acc.append(a2)
        mismatch.append(np.sqrt(np.mean((f[:, JOINT_VEL] - g[:, JOINT_VEL]) ** 2, axis=1)))
    zone_all = np.concatenate(zone)
    acc_all, mis_all = np.concatenate(acc), np.concatenate(mismatch)
    inside = ~zone_all
    out = {}
    for name, z in (("seam", zone_all), ("inside", inside)):
        out[name] = {
            "frames": int(z.sum()),
            "speed_violation_columns": float(cols[z].mean()),
            "speed_violation_differences": float(diffs[z].mean()),
            "joint_acc_rms": float(acc_all[z].mean()),
            "vel_column_mismatch_rms": float(mis_all[z].mean()),
        }
    return out


def random_timelines(captions: list[str], count: int, seconds: float, segments: int, rng) -> list:
    from robotmdm.learn.diffusion.timeline import Segment

    out = []
    for _ in range(count):
        d = rng.uniform(5.0, 15.0, segments)
        edges = np.concatenate([[0.0], np.cumsum(d / d.sum() * seconds)])
        edges = np.round(edges * 30.0) / 30.0
        edges[-1] = seconds
        texts = rng.choice(captions, segments, replace=False)
        out.append([Segment(float(a), float(b), str(t)) for a, b, t in zip(edges[:-1], edges[1:], texts)])
    return out


def fall_interval(fell: np.ndarray) -> dict:
    """Fall rate of a 0/1 array with its 95 % intervals: the normal one (mean +- 1.96 std / sqrt(n), as
    ``learn.rl.track.evaluate_tracking``) and Wilson's score interval (better for few timelines or rates near 0)."""
    x = np.asarray(fell, dtype=np.float64)
    n, p, z = len(x), float(x.mean()), 1.96
    ci = float(z * x.std(ddof=1) / np.sqrt(n)) if n > 1 else 0.0
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return {"mean": p, "ci95": ci, "wilson95": [float(centre - half), float(centre + half)], "fell": int(x.sum()),
            "of": n}  # fmt: skip


def tracked_row(results) -> dict:
    """Fall rate, causes and mean Table 3 errors of ``learn.rl.track.TrackResult`` s (one per timeline)."""
    from robotmdm.kernels.tracking import ERROR_TERMS, TERMINATION_CAUSES

    fell = np.array([r.fell for r in results])
    return {
        "fall_rate": fall_interval(fell),
        "fall_rate_by_cause": {c: float(np.mean([c in r.fall_causes for r in results])) for c in TERMINATION_CAUSES},
        "mean_fall_time_s": float(np.mean([r.fall_time_s for r in results if r.fell])) if fell.any() else None,
        **{e: float(np.mean([r.errors[e] for r in results])) for e in ERROR_TERMS},
        "mean_reward": float(np.mean([r.mean_reward for r in results])),
    }


def load_candidates(path: str, texts: list[list[str]], n: int) -> list[np.ndarray]:
    """Candidates saved by ``--save-candidates`` for the same timelines and N (else a one-line error)."""
    try:
        with np.load(path) as z:
            feats, saved_n, saved = z["features"], int(z["candidates"]), [str(x) for x in z["texts"]]
    except (OSError, KeyError, ValueError) as e:
        raise SystemExit(f"--load-candidates {path}: not a candidates file ({e})") from None
    if saved_n != n or saved != [" | ".join(x) for x in texts]:
        raise SystemExit(f"--load-candidates {path}: saved for other timelines or N ({saved_n}); same --seed, "
                         "--track, --track-segments and --track-candidates as the run that saved it")  # fmt: skip
    return list(feats)


def track_verified(model, sched, tls, embedder, args, fps: float, save=None) -> dict:
    """``--track-candidates N``: candidates of every timeline in one batch, the verified pick, and the
    first / critic / verified picks tracked on the nominal and the randomised robot (module docstring).
    ``save(doc)``, when given, is called after the verification and after each robot's rows."""
    import torch

    from robotmdm.learn.app.verified import ROUND_SEED_STRIDE, SelectConfig, select_candidates, select_in_rounds
    from robotmdm.learn.diffusion.generate import sampling_generator
    from robotmdm.learn.diffusion.timeline import sample_timelines
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.fileio import atomic_save_npz
    from robotmdm.robot.motion import Motion

    n, t = args.track_candidates, len(tls)
    k = min(args.verify_top or n, n)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    texts = [[s.text for s in tl] for tl in tls]

    def plant(fs: list[np.ndarray]) -> list[np.ndarray]:
        """--plant-feet: each candidate's root path from its planted feet (generate --plant-feet)."""
        if not args.plant_feet:
            return fs
        from robotmdm.robot.plant_feet import plant_feet

        return [plant_feet(f, fps)[0] for f in fs]

    def sample(requests: list[int], round_k: int) -> list[np.ndarray]:
        """N candidates of each listed timeline, round ``round_k``'s noise (generate --verify-rounds' seeds)."""
        seed = args.seed + 1 + round_k * ROUND_SEED_STRIDE
        f, _ = sample_timelines(
            model, sched, [tls[r] for r in requests for _ in range(n)], embedder,
            generator=sampling_generator(seed, args.device), steps=args.steps, transition_s=args.transition,
            method="blend", batch_size=args.batch_size,
        )  # fmt: skip
        return [x.float().cpu().numpy() for x in f]

    sync()
    t0 = time.perf_counter()
    if args.load_candidates:
        raw = load_candidates(args.load_candidates, texts, n)
    else:
        raw = sample(list(range(t)), 0)
    sync()
    sample_s = time.perf_counter() - t0
    if args.save_candidates and not args.load_candidates:
        atomic_save_npz(args.save_candidates, features=np.stack(raw), candidates=n, texts=np.array(
            [" | ".join(x) for x in texts]), seed=args.seed, fps=fps)  # fmt: skip
    t0 = time.perf_counter()
    feats = plant(raw)
    plant_s = time.perf_counter() - t0
    labels = [f"timeline {r} ({' | '.join(s.text for s in tl)})" for r, tl in enumerate(tls)]

    def motions(fs: list[np.ndarray], requests: list[int]) -> list:
        return [Motion(features=f, fps=fps, texts=texts[requests[i // n]], meta={"sample": i % n})
                for i, f in enumerate(fs)]  # fmt: skip

    def candidates() -> list:
        return motions(feats, list(range(t)))

    sel = dict(candidates=n, top_k=k, critic=args.critic, policy=args.policy, device=args.device, seed=args.seed)
    by_critic = select_candidates(candidates(), labels, SelectConfig(**sel, verify=False), sample_s=sample_s)
    verified = select_candidates(candidates(), labels, SelectConfig(**sel, verify=True), sample_s=sample_s)
    picks = {"first": [r * n for r in range(t)], "critic": by_critic.picks, "verified": verified.picks}
    certs = [m.meta["certificate"] for m in verified.motions]
    robust = None
    if args.verify_randomized:
        # Verification on the randomised robot with pushes (generate --verify --randomize), under the
        # verification's seed: a different draw of masses, frictions and pushes from the held-out check's.
        draws = args.verify_draws
        robust = select_candidates(candidates(), labels, SelectConfig(**sel, verify=True, randomize=True, draws=draws))
        picks["verified_randomized"] = robust.picks
    rounds = None
    if args.verify_rounds > 1:
        # generate --verify-rounds: timelines whose verified pick fell get N fresh candidates per round.
        pool = list(feats)

        def sample_round(requests: list[int], round_k: int) -> list:
            if round_k == 0:
                return candidates()
            fresh = plant(sample(requests, round_k))
            pool.extend(fresh)
            return motions(fresh, requests)

        t1 = time.perf_counter()
        rounds = select_in_rounds(sample_round, labels, SelectConfig(**sel, verify=True, rounds=args.verify_rounds))
        feats = pool
        picks["verified_rounds"] = rounds.picks
        rounds_s = time.perf_counter() - t1
    doc: dict = {
        "timelines": t,
        "candidates": n,
        "verify_top": k,
        "verification": {"robot": "nominal", "seed": args.seed, "passed": int(sum(c["passed"] for c in certs)),
                         "proof_rate": float(np.mean([c["passed"] for c in certs])), "failures": verified.failures},
        "protocol": "each pick tracked once from the timeline's first frame to its end (learn.rl.track."
                    "simulate_tracking, 30-s timelines); fall = any termination",  # fmt: skip
        "picks": {name: [int(i % n) for i in p] for name, p in picks.items() if name != "verified_rounds"},
        "verification_rounds": None if rounds is None else {
            "robot": "nominal", "seed": args.seed, "rounds": args.verify_rounds,
            "round_seed": f"sampling seed + 1 + k * {ROUND_SEED_STRIDE} in round k (0-based)",
            "passed": int(sum(m.meta["certificate"]["passed"] for m in rounds.motions)),
            "rounds_used": [int(m.meta["selection"]["rounds"]) for m in rounds.motions],
            "pick_round_and_sample": [[int(m.meta["selection"]["round"]), int(m.meta["sample"])]
                                      for m in rounds.motions],
            "wall_s": rounds_s, "failures": rounds.failures},
        "verification_randomized": None if robust is None else {
            "robot": "randomized", "seed": args.seed, "draws": args.verify_draws,
            "passed": int(sum(m.meta["certificate"]["passed"] for m in robust.motions)),
            "verify_s": robust.timings_s["verify_s"], "failures": robust.failures},
        "timeline_texts": [[s.text for s in tl] for tl in tls],
        "candidates_file": args.load_candidates or args.save_candidates,
        "plant_feet": bool(args.plant_feet),
        "timings_s": {"sample_s": sample_s, "plant_s": plant_s, "rank_s": verified.timings_s["rank_s"],
                      "verify_s": verified.timings_s["verify_s"]},
        "rows": {},
    }  # fmt: skip
    save = save or (lambda d: None)
    save(doc)
    held_out = args.seed + 1000
    for robot, randomize, seed in (("nominal", False, args.seed), ("randomized", True, held_out)):
        doc["timings_s"][f"track_{robot}_s"] = 0.0
        for name, idx in picks.items():
            # One batch of T worlds per pick with the same seed: world r (timeline r) draws the same masses,
            # frictions and pushes in every row (kernels/randomization.py: streams by seed, world id and count).
            t1 = time.perf_counter()
            res = simulate_tracking(args.policy, [feats[i] for i in idx], fps,
                                    TrackConfig(device=None, randomize=randomize, seed=seed))  # fmt: skip
            doc["timings_s"][f"track_{robot}_s"] += time.perf_counter() - t1
            row = tracked_row(res)
            row["seed"] = seed
            if robot == "nominal" and name == "verified":
                same = sum(r.fell == c["fell"] for r, c in zip(res, certs))
                row["note"] = ("the verification's own rollout (nominal robot, same seed) again: its fall rate is "
                               "1 - the proof rate (the fraction of timelines with a passing certificate)")  # fmt: skip
                row["agrees_with_certificates"] = f"{same} of {t}"
            row["fell_per_timeline"] = [bool(r.fell) for r in res]
            doc["rows"].setdefault(name, {})[robot] = row
        save(doc)
    return doc


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import torch

    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import sampling_generator
    from robotmdm.learn.diffusion.text_encoder import TextEmbedder
    from robotmdm.learn.diffusion.timeline import ComposeConfig, SeamLimitConfig, limit_seams, sample_timelines
    from robotmdm.learn.diffusion.train_mdm import load_mdm
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=shipped("robotmdm.pt"))
    ap.add_argument("--dataset", required=True, help="dataset folder (test captions)")
    ap.add_argument("--texts", required=True, help="text-embedding cache (encoder used for missing texts)")
    ap.add_argument("--timelines", type=int, default=4, help="random timelines per join method")
    ap.add_argument("--seconds", type=float, default=60.0, help="timeline length [s]")
    ap.add_argument("--segments", type=int, default=6)
    ap.add_argument("--steps", type=int, default=None, help="sampling steps (default: all)")
    ap.add_argument("--transition", type=float, default=None, help="window overlap [s] (default: the generator's)")
    ap.add_argument("--seam-s", type=float, default=0.5, help="frames within this of a boundary are 'seam' [s]")
    ap.add_argument("--methods", default="hard,blend@1,blend,continue@1", help="joins; JOIN@S: an S-second overlap")
    ap.add_argument("--track", type=int, default=0, help="also track this many 30-s timelines (blend)")
    ap.add_argument("--track-segments", type=int, default=3, help="segments of each tracked 30-s timeline")
    ap.add_argument("--track-candidates", type=int, default=1, help="candidates per tracked timeline (> 1: verified)")
    ap.add_argument("--verify-top", type=int, default=None, help="candidates tracked per timeline (default: all)")
    ap.add_argument(
        "--verify-randomized",
        action="store_true",
        help="also verify on the randomised robot (seed --seed; the held-out check uses --seed + 1000)",
    )
    ap.add_argument("--verify-draws", type=int, default=1, help="randomised robots per candidate (--verify-randomized)")
    ap.add_argument(
        "--verify-rounds",
        type=int,
        default=1,
        help="also the generate --verify-rounds R pick: failed timelines re-sampled, up to R rounds",
    )
    ap.add_argument("--plant-feet", action="store_true", help="generate --plant-feet on every tracked candidate")
    ap.add_argument("--save-candidates", default=None, help="write the sampled candidates here (.npz)")
    ap.add_argument("--load-candidates", default=None, help="verify and track these saved candidates, no sampling")
    ap.add_argument("--batch-size", type=int, default=64, help="windows per denoiser call")
    ap.add_argument("--timing-only", action="store_true", help="time the joins, skip the seam statistics (no Warp)")
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--critic", default=shipped("critic.pt"), help="critic that ranks the candidates")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "timeline_cpu.json"))
    args = ap.parse_args(argv)
    if args.transition is None:
        args.transition = ComposeConfig.transition_s
    if args.track_candidates < 1 or (args.verify_top is not None and args.verify_top < 1) or args.verify_rounds < 1:
        ap.error("--track-candidates, --verify-top and --verify-rounds must be >= 1")
    methods = [m for m in args.methods.split(",") if m] if args.timelines > 0 else []

    model, sched, card = load_mdm(args.checkpoint, args.device)
    fps = model.config.fps
    captions = sorted({c for clip in load_dataset(args.dataset).split("test") for c in clip.captions})
    embedder = TextEmbedder(args.texts, allow_encoder=True)
    rng = np.random.default_rng(args.seed)
    timelines = random_timelines(captions, args.timelines, args.seconds, args.segments, rng)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    doc: dict = {
        "load_average_1min_at_start": os.getloadavg()[0],
        "what": "seams of timelines: frames within seam_s of a segment boundary vs the frames inside segments",
        "checkpoint": str(args.checkpoint),
        "checkpoint_sha256": card.get("sha256"),
        "device": args.device,
        "seed": args.seed,
        "card": torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.machine(),
        "threads": torch.get_num_threads(),
        "timelines": args.timelines,
        "seconds": args.seconds,
        "segments": args.segments,
        "steps": args.steps or sched.num_train_timesteps,
        "transition_s": args.transition,
        "seam_s": args.seam_s,
        "methods": {},
    }
    if methods:
        embedder.embed(list(dict.fromkeys(s.text for tl in timelines for s in tl)), "prompt")  # encoder outside timing
        sample_timelines(model, sched, timelines[:1], embedder, steps=2)  # warm-up (CUDA context, kernels)
    for method in methods:
        join, _, at = method.partition("@")
        overlap = 0.0 if join == "hard" else float(at) if at else args.transition
        join = "blend" if join == "hard" else join
        raw = SeamLimitConfig(speed_fraction=0.0)
        kw = dict(steps=args.steps, transition_s=overlap, method=join, seam_limit=raw)
        feats, limited, ranges, wall, cpu, wall_lim = [], [], [], [], [], []
        for k, tl in enumerate(timelines):  # one at a time (batch 1): each is timed
            sync()
            t0, c0 = time.perf_counter(), time.process_time()
            f, rg = sample_timelines(
                model, sched, [tl], embedder, generator=sampling_generator(args.seed + k, args.device), **kw
            )
            sync()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            feats.append(f[0].float().cpu().numpy())
            ranges += rg
            # The default's seams: the same samples projected onto the joint limits (timed on their own).
            t1 = time.perf_counter()
            limited.append(limit_seams(feats[-1], [a for a, _ in rg[0][1:]], fps)[0])
            wall_lim.append(time.perf_counter() - t1)
        dev = "cuda" if args.device.startswith("cuda") else "cpu"
        rows = {method: feats} if method == "hard" else {f"{method}:raw": feats, method: limited}
        for name, fs in rows.items():
            # --timing-only: no seam statistics (they need Warp's motion checks; a torch-only GPU call times).
            stats = {} if args.timing_only else seam_stats(fs, ranges, fps, int(round(args.seam_s * fps)), dev)
            stats["s_per_timeline_batch1"] = list(np.add(wall, wall_lim)) if fs is limited else wall
            stats["cpu_s_per_timeline_batch1"] = cpu  # process CPU time of the sampling, all threads
            stats["seam_limit_s_per_timeline"] = wall_lim
            stats["load_average_1min_after"] = os.getloadavg()[0]
            doc["methods"][name] = stats
        print(
            f"{method}: {np.mean(wall):.1f} s wall, {np.mean(cpu):.1f} s CPU per {args.seconds:g}-s timeline "
            f"(+ {np.mean(wall_lim):.2f} s for the seam projection)",
            flush=True,
        )
        atomic_write_json(args.out, doc)

    if args.track:
        from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking

        tls = random_timelines(captions, args.track, 30.0, args.track_segments, rng)
    if args.track and args.track_candidates > 1:
        embedder.embed(list(dict.fromkeys(s.text for tl in tls for s in tl)), "prompt")  # encoder outside timing

        def save(part: dict) -> None:
            doc["tracking_verified"] = part
            atomic_write_json(args.out, doc)

        tv = track_verified(model, sched, tls, embedder, args, fps, save)
        print(f"verified selection of {tv['candidates']} candidates per 30-s timeline, {tv['timelines']} timelines "
              f"(sampling {tv['timings_s']['sample_s']:.0f} s, verification {tv['timings_s']['verify_s']:.0f} s); "
              f"fall rate [95 % Wilson]:")  # fmt: skip
        print("| pick | nominal robot | randomised robot, pushes (held-out seed) |")
        print("|---|---:|---:|")
        for name, row in tv["rows"].items():
            cells = [row[r]["fall_rate"] for r in ("nominal", "randomized")]
            print(f"| {name} | " + " | ".join(f"{c['mean']:.3f} [{c['wilson95'][0]:.2f}, {c['wilson95'][1]:.2f}]"
                                               for c in cells) + " |")  # fmt: skip
    elif args.track:
        feats, _ = sample_timelines(
            model, sched, tls, embedder, generator=sampling_generator(args.seed + 1, args.device), steps=args.steps,
            transition_s=args.transition, method="blend",
        )  # fmt: skip
        res = evaluate_tracking(
            args.policy,
            [f.float().cpu().numpy() for f in feats],
            fps,
            EvaluateTrackingConfig(episodes=args.track, episode_seconds=30.0, device=None, progress=False),
        )
        doc["tracking"] = {"timelines": args.track, "segments": args.track_segments, "seconds": 30.0, **res}
        print(f"tracking: fall rate {res['fall_rate']['mean']:.3f} over {args.track} 30-s timelines")
        atomic_write_json(args.out, doc)

    if doc["methods"] and not args.timing_only:
        print("| join | frames | speed viol. (columns) | speed viol. (differences) | joint acc. RMS [rad/s^2] ", end="")
        print("| vel. mismatch [rad/s] |")
        print("|---|---|---:|---:|---:|---:|")
    for method, st in doc["methods"].items():
        for zone in ("seam", "inside") if not args.timing_only else ():
            s = st[zone]
            print(
                f"| {method} | {zone} | {s['speed_violation_columns']:.4f} | {s['speed_violation_differences']:.4f} "
                f"| {s['joint_acc_rms']:.1f} | {s['vel_column_mismatch_rms']:.3f} |"
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "timeline"))
