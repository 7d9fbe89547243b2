"""What int8 storage of an MDM costs: size against float16, and the motions it generates against float16's.

Per model (``--models name=path``, default the shipped MDM and RobotMDM, both float16 slim exports): the
int8 export (``export-model --dtype int8``: one float32 scale per weight row), then, for the held-out
paraphrases of every library family (``learn/evaluation/paraphrases.json``; their embeddings ship in
``paraphrases.texts.npz``, so no encoder is needed), one motion of ``--seconds`` per prompt from both
exports with the *same* initial and step noise (50 DDPM steps, guidance 2.5 by default). Reported:

- the file sizes and their ratio;
- weights: the largest relative row error max|W - s q| / max|W_r| (<= 1/254 by construction);
- motions: RMS and 99th percentile of the joint-angle difference [deg] and the root-position difference
  [m] int8 - float16, next to the *seed spread*: the same numbers between float16 with two different seeds,
  the scale on which a change would be visible;
- the evaluator's motion embeddings: mean cosine between the int8 and float16 motion of each prompt;
- Realism (shipped critic): mean of each, and the mean absolute difference per motion.

Prints a table and writes JSON (default docs/bench/export_int8_cpu.json):

    python bench/export_int8.py                      # 2-core CPU: about 3 min with 50 steps
    python bench/export_int8.py --steps 10 --per-family 1 --out /tmp/q.json   # quick
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from robotmdm.robot.errors import name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.learn.app.export import export_slim
    from robotmdm.learn.checkpoint import load_checkpoint, shipped
    from robotmdm.learn.diffusion.generate import sample_motions, sampling_generator
    from robotmdm.learn.diffusion.text_encoder import EmbeddingCache
    from robotmdm.learn.diffusion.train_mdm import load_mdm
    from robotmdm.learn.evaluation.evaluator import load_evaluator
    from robotmdm.learn.evaluation.paraphrases import PARAPHRASES_PATH, load_paraphrases
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions
    from robotmdm.robot.fileio import atomic_write_json
    from robotmdm.robot.motion import JOINT_POS, MOTION_FPS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default=f"mdm={shipped('mdm.pt')},robotmdm={shipped('robotmdm.pt')}")
    ap.add_argument("--per-family", type=int, default=2, help="paraphrases per family")
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--guidance", type=float, default=2.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "export_int8_cpu.json"))
    args = ap.parse_args(argv)

    families = load_paraphrases()
    prompts = [p for fam in sorted(families) for p in families[fam][: args.per_family]]
    cache = EmbeddingCache(Path(PARAPHRASES_PATH).with_suffix(".texts.npz"))
    emb = np.stack([cache.get(p) for p in prompts]).astype(np.float32)
    text = torch.from_numpy(emb)
    n_frames = int(round(args.seconds * MOTION_FPS))
    evaluator, _ = load_evaluator(shipped("evaluator.pt"))
    critic = load_critic(shipped("critic.pt"))

    def sample(model, sched, seed):
        g = sampling_generator(seed, "cpu")
        x_T = torch.randn((len(prompts), n_frames, model.config.feature_dim), generator=g)
        m = sample_motions(model, sched, text, n_frames, args.guidance, generator=g, steps=args.steps, x_T=x_T)
        return m.numpy()

    def diff(a, b):
        dq = np.degrees(a[..., JOINT_POS] - b[..., JOINT_POS]).ravel()
        return {"joint_rms_deg": float(np.sqrt(np.mean(dq**2))), "joint_p99_deg": float(np.quantile(np.abs(dq), 0.99))}

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, path in name_value_pairs(args.models.split(","), "--models", "NAME=CHECKPOINT").items():
            q_path = export_slim(path, Path(tmp) / f"{name}_int8.pt", "int8")
            t0 = time.perf_counter()
            model, sched, _ = load_mdm(path)
            q_model, q_sched, _ = load_mdm(q_path)
            w, wq = model.state_dict(), q_model.state_dict()
            rel = 0.0  # largest row error of the int8 matrices, relative to the row's largest |w|
            for k in load_checkpoint(q_path, "mdm")[0]["int8_scales"]:
                w_r, q_r = w[k].reshape(w[k].shape[0], -1), wq[k].reshape(w[k].shape[0], -1)
                err = (w_r - q_r).abs().amax(dim=1) / w_r.abs().amax(dim=1).clamp_min(1e-30)
                rel = max(rel, float(err.max()))
            ref = sample(model, sched, args.seed)
            spread = sample(model, sched, args.seed + 1)
            out = sample(q_model, q_sched, args.seed)
            e_ref, e_q = evaluator.embed_motions(list(ref)), evaluator.embed_motions(list(out))
            cos = np.sum(e_ref * e_q, 1) / (np.linalg.norm(e_ref, axis=1) * np.linalg.norm(e_q, axis=1))
            r_ref = realism_of_motions(critic, list(ref.astype(np.float32)))
            r_q = realism_of_motions(critic, list(out.astype(np.float32)))
            rows[name] = {
                "float16_bytes": Path(path).stat().st_size,
                "int8_bytes": q_path.stat().st_size,
                "size_ratio": q_path.stat().st_size / Path(path).stat().st_size,
                "max_rel_row_error": rel,
                "int8_vs_float16": diff(out, ref),
                "seed_spread_float16": diff(spread, ref),
                "evaluator_cosine_mean": float(np.mean(cos)),
                "realism_float16": float(np.nanmean(r_ref)),
                "realism_int8": float(np.nanmean(r_q)),
                "realism_abs_diff_mean": float(np.nanmean(np.abs(r_q - r_ref))),
                "seconds": time.perf_counter() - t0,
            }
    result = {
        "bench": "export_int8",
        "host": platform.processor() or platform.machine(),
        "prompts": len(prompts),
        "frames": n_frames,
        "steps": args.steps,
        "guidance": args.guidance,
        "seed": args.seed,
        "models": rows,
    }
    atomic_write_json(args.out, result)
    print(f"{len(prompts)} paraphrase prompts, {n_frames} frames, {args.steps} steps -> {args.out}")
    print(
        "| model | float16 MB | int8 MB | ratio | joint RMS int8 vs fp16 [deg] | seed spread [deg] | emb. cosine "
        "| Realism fp16 / int8 |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['float16_bytes'] / 1e6:.2f} | {r['int8_bytes'] / 1e6:.2f} | {r['size_ratio']:.2f} | "
            f"{r['int8_vs_float16']['joint_rms_deg']:.2f} | {r['seed_spread_float16']['joint_rms_deg']:.2f} | "
            f"{r['evaluator_cosine_mean']:.4f} | {r['realism_float16']:.3f} / {r['realism_int8']:.3f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "export_int8"))
