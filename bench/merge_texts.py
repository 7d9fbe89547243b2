"""Merge text-embedding caches into one (the GPU machine has no sentence encoder, so the paraphrase test
needs the training captions' cache and learn/evaluation/paraphrases.texts.npz in one file):

    python bench/merge_texts.py OUT.npz IN.npz [IN.npz ...]
"""

from __future__ import annotations

import sys

from robotmdm.robot.errors import run_reporting_user_errors


def main(argv: list[str] | None = None) -> int:
    from robotmdm.learn.diffusion.text_encoder import EmbeddingCache

    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        print("usage: python bench/merge_texts.py OUT.npz IN.npz [IN.npz ...]", file=sys.stderr)
        return 2
    cache = EmbeddingCache(args[0])
    for path in args[1:]:
        cache.merge_file(path)
    cache.save()
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "merge_texts"))
