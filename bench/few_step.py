"""Few-step sampling: what 10- and 4-step DDIM cost against the 50-step DDPM sampler.

Per sampler (``--samplers``, default ``ddpm50,ddpm10,ddim10,ddim4``), with one checkpoint (default the
shipped RobotMDM):

- FID and R-precision top-3 (``learn.evaluation.metrics`` on ``checkpoints/evaluator.pt`` embeddings)
  of ``--motions`` motions generated from the dataset's test captions at the test clips' lengths
  (capped at the model's window), against those test clips; R-precision over batches of 32, both
  averaged over ``--replications`` caption draws;
- Realism: mean critic value (``checkpoints/critic.pt``) of the same motions;
- fall rate at the Table 3 protocol (``learn.rl.track.evaluate_tracking``, nominal robot, 30-s
  episodes, a new motion when one ends or the robot falls) over ``--episodes`` episodes of
  ``--track-motions`` generated 10-s motions, with ``checkpoints/policy.pt``;
- ms per motion: the wall time of the FID set's sampling divided by its size (batches of
  ``--batch-size``), and the latency of one 10-s motion (median of 3, batch 1).

Same seeds for every sampler (same captions, same initial noise where shapes agree). Writes the JSON
after each sampler and prints a table:

    python bench/few_step.py --dataset runs/full_local/dataset --texts runs/full_local/texts.npz \\
        --motions 128 --episodes 32 --out docs/bench/few_step_cpu.json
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


def parse_sampler(name: str) -> tuple[str, int]:
    for kind in ("ddpm", "ddim"):
        if name.startswith(kind) and name[len(kind) :].isdigit():
            return kind, int(name[len(kind) :])
    raise SystemExit(f"--samplers: {name!r} is not ddpmN or ddimN")


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import torch

    from robotmdm.kernels.tracking import ERROR_TERMS
    from robotmdm.learn.checkpoint import shipped
    from robotmdm.learn.diffusion.generate import fast_matmul, sample_motions, sampling_generator
    from robotmdm.learn.diffusion.text_encoder import TextEmbedder
    from robotmdm.learn.diffusion.train_mdm import load_mdm
    from robotmdm.learn.evaluation import metrics
    from robotmdm.learn.evaluation.evaluator import load_evaluator
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions
    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=shipped("robotmdm.pt"))
    ap.add_argument("--evaluator", default=shipped("evaluator.pt"))
    ap.add_argument("--critic", default=shipped("critic.pt"))
    ap.add_argument("--policy", default=shipped("policy.pt"))
    ap.add_argument("--dataset", required=True, help="dataset folder (its test split)")
    ap.add_argument("--texts", required=True, help="text-embedding cache with the test captions")
    ap.add_argument("--samplers", default="ddpm50,ddpm10,ddim10,ddim4")
    ap.add_argument("--motions", type=int, default=128, help="generated motions for FID / R-precision / Realism")
    ap.add_argument("--replications", type=int, default=5, help="caption draws averaged for R-precision / FID")
    ap.add_argument("--track-motions", type=int, default=32, help="generated 10-s motions for the fall rate")
    ap.add_argument("--episodes", type=int, default=32, help="Table 3 episodes (30 s each)")
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--batch-size", type=int, default=64)
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "few_step_cpu.json"))
    args = ap.parse_args(argv)

    dev = args.device
    is_cuda = dev.startswith("cuda")
    sync = torch.cuda.synchronize if is_cuda else (lambda: None)
    model, sched, card = load_mdm(args.checkpoint, dev)
    evaluator, _ = load_evaluator(args.evaluator, dev)
    critic = load_critic(args.critic, dev)
    max_frames = min(model.config.max_frames, evaluator.config.max_frames)
    clips = [c for c in load_dataset(args.dataset).split("test") if c.captions and c.features.shape[0] >= 8]
    rng = np.random.default_rng(args.seed)
    pick = rng.choice(len(clips), min(args.motions, len(clips)), replace=False)
    chosen = [clips[i] for i in pick]
    reference = [np.asarray(c.features[:max_frames], np.float32) for c in clips]
    ref_emb = evaluator.embed_motions(reference)
    embedder = TextEmbedder(args.texts, allow_encoder=True)  # the encoder only for captions not cached
    captions = [c.captions[int(rng.integers(len(c.captions)))] for c in chosen]
    text = torch.from_numpy(embedder.embed(captions, "caption")).to(dev)
    lengths = np.array([min(c.features.shape[0], max_frames) for c in chosen])
    track_caps = [clips[int(i)].captions[0] for i in rng.choice(len(clips), args.track_motions)]
    track_text = torch.from_numpy(embedder.embed(track_caps, "caption")).to(dev)
    n10 = min(int(round(10.0 * model.config.fps)), model.config.max_frames)
    t_eval = evaluator.embed_texts(text.cpu().numpy())

    doc: dict = {
        "what": "few-step sampling vs the 50-step sampler: FID, R-precision top-3, Realism, fall rate, ms per motion",
        "checkpoint": str(args.checkpoint),
        "checkpoint_sha256": card.get("sha256"),
        "device": dev,
        "card": torch.cuda.get_device_name() if is_cuda else (platform.processor() or platform.machine()),
        "threads": torch.get_num_threads(),
        "load_average_1min_at_start": os.getloadavg()[0],
        "torch": torch.__version__,
        "motions": len(chosen),
        "reference_clips": len(reference),
        "replications": args.replications,
        "track_motions": args.track_motions,
        "episodes": args.episodes,
        "guidance": args.guidance,
        "rows": {},
    }

    def sample(emb, n, lens, kind, steps, seed):
        g = sampling_generator(seed, dev)
        order = np.argsort(lens, kind="stable")
        res: list = [None] * len(lens)
        with fast_matmul(dev):
            for s in range(0, len(order), args.batch_size):
                chunk = order[s : s + args.batch_size]
                ln = lens[chunk]
                f = sample_motions(
                    model, sched, emb[torch.from_numpy(chunk).to(dev)], int(ln.max()), args.guidance, g, steps, kind,
                    lengths=ln,
                )  # fmt: skip
                f = f.float().cpu().numpy()
                for k, i in enumerate(chunk):
                    res[i] = f[k, : ln[k]]
        return res

    for name in args.samplers.split(","):
        kind, steps = parse_sampler(name)
        sync()
        t0, c0 = time.perf_counter(), time.process_time()
        motions = sample(text, max_frames, lengths, kind, steps, args.seed)
        sync()
        gen_s, gen_cpu = time.perf_counter() - t0, time.process_time() - c0
        lat = []
        for r in range(3):
            sync()
            t1 = time.perf_counter()
            sample(text[:1], n10, np.array([n10]), kind, steps, args.seed + r)
            sync()
            lat.append(time.perf_counter() - t1)
        m_eval = evaluator.embed_motions(motions)
        reps = [
            metrics.protocol_metrics(t_eval, m_eval, ref_emb, np.random.default_rng(args.seed + r))
            for r in range(args.replications)
        ]
        realism = float(realism_of_motions(critic, motions).mean())
        tmotions = sample(track_text, n10, np.full(args.track_motions, n10), kind, steps, args.seed + 7)
        track = evaluate_tracking(
            args.policy,
            tmotions,
            model.config.fps,
            EvaluateTrackingConfig(episodes=args.episodes, episode_seconds=30.0, device=dev, progress=False),
        )
        row = {
            "sampler": kind,
            "steps": steps,
            "fid": float(np.mean([r["fid"] for r in reps])),
            "r_precision_top3": float(np.mean([r["r_precision_top3"] for r in reps])),
            "r_precision_top3_ci95": float(metrics.confidence_interval([r["r_precision_top3"] for r in reps])[1]),
            "realism": realism,
            "fall_rate": track["fall_rate"]["mean"],
            "fall_rate_ci95": track["fall_rate"]["ci95"],
            "ms_per_motion_batched": 1000.0 * gen_s / len(motions),
            "cpu_ms_per_motion_batched": 1000.0 * gen_cpu / len(motions),  # process CPU time, all threads
            "ms_latency_10s_motion": 1000.0 * float(np.median(lat)),
            "tracking": {k: track[k] for k in ERROR_TERMS},
        }
        doc["rows"][name] = row
        atomic_write_json(args.out, doc)
        print(
            f"{name}: FID {row['fid']:.2f}, R@3 {row['r_precision_top3']:.3f}, Realism {realism:.2f}, "
            f"falls {row['fall_rate']:.3f}, {row['ms_per_motion_batched']:.0f} ms/motion",
            flush=True,
        )
    base = doc["rows"].get("ddpm50")
    print("| sampler | FID | R-precision top-3 | Realism | fall rate | ms/motion (batched) | ms latency (10 s) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, r in doc["rows"].items():
        speed = f" ({base['ms_per_motion_batched'] / r['ms_per_motion_batched']:.1f}x)" if base else ""
        print(
            f"| {name} | {r['fid']:.2f} | {r['r_precision_top3']:.3f} | {r['realism']:.2f} | "
            f"{r['fall_rate']:.3f} ± {r['fall_rate_ci95']:.3f} | {r['ms_per_motion_batched']:.0f}{speed} | "
            f"{r['ms_latency_10s_motion']:.0f} |"
        )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "few_step"))
