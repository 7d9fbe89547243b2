"""How far is a prompt from everything a model was trained on? The best cosine similarity (sentence
embedding) between a prompt and the training captions (the checkpoint's caption index), for the held-out
paraphrases of every library family (learn/evaluation/paraphrases.json: prompts the model should know)
against unrelated prompts (same file: "a cat jumps onto the table", ...); the threshold of generate's
unknown-prompt warning (learn.diffusion.caption_index.KNOWN_PROMPT_COSINE) is chosen from these.

    python bench/prompt_novelty.py                       # checkpoints/captions.npz, the sentence encoder

Writes docs/bench/prompt_novelty_cpu.json: both distributions (quantiles), the balanced-accuracy-best
threshold, and at the shipped threshold the fraction of paraphrases warned about and of unrelated
prompts let through, with every prompt's nearest caption.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from robotmdm.learn.diffusion.caption_index import KNOWN_PROMPT_COSINE, CaptionIndex
from robotmdm.learn.diffusion.text_encoder import TextEmbedder
from robotmdm.learn.evaluation.paraphrases import PARAPHRASES_PATH, load_paraphrases, load_unrelated
from robotmdm.robot.errors import run_reporting_user_errors
from robotmdm.robot.fileio import atomic_write_json

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--index", default=str(ROOT / "checkpoints" / "captions.npz"), help="caption index (.npz)")
    ap.add_argument("--paraphrases", default=str(PARAPHRASES_PATH))
    ap.add_argument("--text-cache", default="runs/paraphrase_texts.npz")
    ap.add_argument("--no-encoder", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "prompt_novelty_cpu.json"))
    args = ap.parse_args()

    index = CaptionIndex.load(args.index)
    para = load_paraphrases(args.paraphrases)
    known = [p for f in sorted(para) for p in para[f]]
    unrelated = load_unrelated(args.paraphrases)
    emb = TextEmbedder(args.text_cache, allow_encoder=not args.no_encoder).embed(known + unrelated, "prompt")
    near = index.nearest(emb, 1)
    best = np.array([n[0][1] for n in near])
    s_known, s_unrel = best[: len(known)], best[len(known) :]

    # Balanced accuracy of "warn when best cosine < c" over candidate thresholds c.
    cands = np.unique(np.round(best, 3))
    bal = [(np.mean(s_known >= c) + np.mean(s_unrel < c)) / 2 for c in cands]
    c_best = float(cands[int(np.argmax(bal))])
    q = [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0]
    doc = {
        "benchmark": "bench/prompt_novelty.py",
        "command": " ".join(sys.argv),
        "index": args.index,
        "index_captions": len(index.texts),
        "paraphrases": len(known),
        "unrelated": len(unrelated),
        "quantiles": q,
        "paraphrase_cosine_quantiles": np.quantile(s_known, q).round(4).tolist(),
        "unrelated_cosine_quantiles": np.quantile(s_unrel, q).round(4).tolist(),
        "best_balanced_threshold": c_best,
        "best_balanced_accuracy": float(max(bal)),
        "shipped_threshold": KNOWN_PROMPT_COSINE,
        "at_shipped_threshold": {
            "paraphrases_warned": float(np.mean(s_known < KNOWN_PROMPT_COSINE)),
            "unrelated_not_warned": float(np.mean(s_unrel >= KNOWN_PROMPT_COSINE)),
        },
        "nearest": {p: [n[0][0], round(n[0][1], 4)] for p, n in zip(known + unrelated, near)},
    }
    atomic_write_json(args.out, doc)
    print(f"paraphrases: best cosine quantiles {doc['paraphrase_cosine_quantiles']}")
    print(f"unrelated:   best cosine quantiles {doc['unrelated_cosine_quantiles']}")
    print(f"best balanced threshold {c_best:.3f} (balanced accuracy {max(bal):.3f}); at {KNOWN_PROMPT_COSINE}: "
          f"{doc['at_shipped_threshold']}")  # fmt: skip
    for p, s in sorted(zip(unrelated, s_unrel), key=lambda x: -x[1])[:8]:
        print(f"  unrelated {s:.3f} {p!r} -> {doc['nearest'][p][0]!r}")
    for p, s in sorted(zip(known, s_known), key=lambda x: x[1])[:8]:
        print(f"  paraphrase {s:.3f} {p!r} -> {doc['nearest'][p][0]!r}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "prompt_novelty"))
