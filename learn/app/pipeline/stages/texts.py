"""Pipeline stage ``texts``: caption embeddings (learn.diffusion.text_encoder) -> texts.npz: every caption and the demo
prompt."""

from __future__ import annotations

from pathlib import Path

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome
from robotmdm.robot.errors import InputError


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    from robotmdm.learn.diffusion.text_encoder import TextEmbedder, check_texts
    from robotmdm.robot.dataset import load_dataset

    texts = list(dict.fromkeys(load_dataset(run.dataset).captions() + list(cfg.texts.extra_prompts)))
    texts = list(dict.fromkeys(check_texts(texts, "caption")))
    source = cfg.texts.cache
    if source is not None and not Path(source).is_file():
        if not cfg.texts.allow_encoder:
            raise InputError(f"{source}: text-embedding cache not found (and the encoder is disabled)")
        source = None
    # Read the source cache into memory (it is never written), embed the rest, export exactly these texts.
    embedder = TextEmbedder(None, allow_encoder=cfg.texts.allow_encoder)
    if source is not None:
        embedder.cache.merge_file(source)
    embedder.embed(texts, "caption")
    embedder.cache.export(run.texts, texts)
    return StageOutcome({"texts": run.texts}, f"{len(texts)} texts")
