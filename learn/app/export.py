"""Slim exports of the diffusion-side checkpoints: what the repository ships.

A training checkpoint (``train-mdm``, ``finetune``, ``train-evaluator``) holds the raw weights, the
EMA copy, the optimiser state and RNG states, so that a run resumes exactly; an MDM of the default
size is ~37 MB that way. Generation, fine-tuning from a start point and evaluation need only the
weights they read:

- ``mdm`` (MDM and RobotMDM): the EMA weights (``state['ema']['model']``), the model and diffusion
  configs, the data hash and the step count;
- ``evaluator``: the weights and the model config.

Floating-point *parameters* are stored as float16 by default (half the size; the relative rounding
error 2^-11 ~ 5e-4 is far below the spread between training runs); buffers (the feature
normaliser's mean and std, positional tables) stay float32. Loading casts back to float32 through
``load_state_dict``. The export keeps the checkpoint kind, so every loader reads it unchanged; its
state carries ``slim: True`` and training refuses to resume from it with one clear line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from robotmdm.learn.checkpoint import load_checkpoint, read_card, save_checkpoint
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import sha256_file

DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32}
"""Storage dtypes a slim export may use for parameters."""


def _cast_parameters(weights: dict[str, torch.Tensor], param_names: set[str], dtype: torch.dtype):
    """Parameters (names in ``param_names``) cast to ``dtype``; buffers and integer tensors unchanged."""
    out = {}
    for k, v in weights.items():
        cast = k in param_names and v.is_floating_point()
        out[k] = v.detach().to("cpu", dtype if cast else v.dtype).clone()
    return out


def _param_names(kind: str, state: dict[str, Any]) -> set[str]:
    """Names of the learnable parameters of the model a state dict belongs to (not its buffers)."""
    if kind == "mdm":
        from robotmdm.learn.diffusion.mdm import MDM, MDMConfig

        module = MDM(MDMConfig.from_dict(state["model_config"]))
    else:
        from robotmdm.learn.evaluation.evaluator import Evaluator, EvaluatorConfig

        module = Evaluator(EvaluatorConfig.from_dict(state["model_config"]))
    return {name for name, _ in module.named_parameters()}


def export_slim(src: str | Path, dst: str | Path, dtype: str = "float16") -> Path:
    """Write the slim export of an ``mdm`` or ``evaluator`` checkpoint ``src`` to ``dst`` (atomic, with card)."""
    if dtype not in DTYPES:
        raise InputError(f"--dtype {dtype}: must be one of {', '.join(DTYPES)}")
    kind = read_card(src).get("kind")
    if kind not in ("mdm", "evaluator"):
        raise InputError(f"{src}: slim export handles 'mdm' and 'evaluator' checkpoints, not {kind!r}")
    state, card = load_checkpoint(src, kind)
    names = _param_names(kind, state)
    keep = ("model_config", "data_hash", "step", "wall_time_s")
    slim: dict[str, Any] = {k: state[k] for k in keep if k in state}
    if kind == "mdm":
        ema = state["ema"]
        slim["ema"] = {
            "model": _cast_parameters(ema["model"], names, DTYPES[dtype]),
            "num_updates": int(ema.get("num_updates", 0)),
            "decay": float(ema.get("decay", 0.0)),
        }
        slim["diffusion_config"] = state["diffusion_config"]
    else:
        slim["model"] = _cast_parameters(state["model"], names, DTYPES[dtype])
    slim["slim"] = True
    slim["parameter_dtype"] = dtype
    card = {k: v for k, v in card.items() if k not in ("kind", "version", "file", "bytes", "sha256", "saved_at")}
    card["exported_from"] = {"file": Path(src).name, "sha256": sha256_file(src)}
    card["slim"] = True
    card["parameter_dtype"] = dtype
    return save_checkpoint(dst, kind, slim, card)
