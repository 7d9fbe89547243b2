"""Slim exports of the diffusion-side checkpoints: what the repository ships.

A training checkpoint (``train-mdm``, ``finetune``, ``train-evaluator``) holds the raw weights, the
EMA copy, the optimiser state and RNG states, so that a run resumes exactly; an MDM of the default
size is ~37 MB that way. Generation, fine-tuning from a start point and evaluation need only the
weights they read:

- ``mdm`` (MDM and RobotMDM): the EMA weights (``state['ema']['model']``), the model and diffusion
  configs, the data hash and the step count;
- ``evaluator``: the weights and the model config;
- ``motion_critic`` (the critic of Eq. 7): the weights with its feature normaliser and the architecture (a training
  checkpoint also holds Adam's two moments, twice the weights again: 2.5 MB of which 0.8 MB are the weights).

Floating-point *parameters* are stored as float16 by default (half the size; the relative rounding
error 2^-11 ~ 5e-4 is far below the spread between training runs); buffers (the feature
normaliser's mean and std, positional tables) stay float32. Loading casts back to float32 through
``load_state_dict``. The export keeps the checkpoint kind, so every loader reads it unchanged; its
state carries ``slim: True`` and training refuses to resume from it with one clear line.

``--dtype int8`` stores each weight matrix as int8 with one float32 scale per output row
(:func:`robotmdm.learn.checkpoint.quantize_int8`; about half the float16 size) and the other
parameters as float16; ``load_checkpoint`` turns it back into float32 weights, so the loaders do not
change either. What it costs in the generated motions is measured by ``bench/export_int8.py``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from robotmdm.learn.checkpoint import load_checkpoint, quantize_int8, read_card, save_checkpoint
from robotmdm.learn.rl.critic import CHECKPOINT_KIND as CRITIC_KIND
from robotmdm.learn.rl.critic import MotionCritic, full_arch
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, sha256_file

DTYPES = {"float16": torch.float16, "bfloat16": torch.bfloat16, "float32": torch.float32, "int8": torch.int8}
"""Storage dtypes a slim export may use for parameters (int8: per-row scaled matrices, the rest float16)."""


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
    elif kind == CRITIC_KIND:
        a = full_arch(state["arch"])
        module = MotionCritic(a["future_frames"], tuple(a["hidden"]), a["activation"], a["members"], a["kappa"])
    else:
        from robotmdm.learn.evaluation.evaluator import Evaluator, EvaluatorConfig

        module = Evaluator(EvaluatorConfig.from_dict(state["model_config"]))
    return {name for name, _ in module.named_parameters()}


def export_slim(src: str | Path, dst: str | Path, dtype: str = "float16", captions: bool = True) -> Path:
    """Write the slim export of an ``mdm``, ``evaluator`` or ``motion_critic`` checkpoint ``src`` to ``dst`` (atomic,
    with card).

    ``captions``: also copy the training-caption index ``<src>.captions.npz`` (train-mdm's, read by
    ``generate`` for a prompt's nearest captions) to ``<dst>.captions.npz`` when it exists.
    """
    if dtype not in DTYPES:
        raise InputError(f"--dtype {dtype}: must be one of {', '.join(DTYPES)}")
    kind = read_card(src).get("kind")
    if kind not in ("mdm", "evaluator", CRITIC_KIND):
        raise InputError(f"{src}: slim export handles 'mdm', 'evaluator' and '{CRITIC_KIND}' checkpoints, not {kind!r}")
    state, card = load_checkpoint(src, kind)
    if "refiner" in state:
        raise InputError(f"{src}: a composed checkpoint (compose-models) is already slim; export its parts instead")
    names = _param_names(kind, state)
    keep = ("model_config", "data_hash", "step", "wall_time_s", "arch", "iteration", "samples")
    slim: dict[str, Any] = {k: state[k] for k in keep if k in state}
    weights = state["ema"]["model"] if kind == "mdm" else state["model"]
    if dtype == "int8":
        stored, slim["int8_scales"] = quantize_int8(weights, names)
    else:
        stored = _cast_parameters(weights, names, DTYPES[dtype])
    if kind == "mdm":
        ema = state["ema"]
        slim["ema"] = {
            "model": stored,
            "num_updates": int(ema.get("num_updates", 0)),
            "decay": float(ema.get("decay", 0.0)),
        }
        slim["diffusion_config"] = state["diffusion_config"]
    else:
        slim["model"] = stored
    slim["slim"] = True
    slim["parameter_dtype"] = dtype
    card = {k: v for k, v in card.items() if k not in ("kind", "version", "file", "bytes", "sha256", "saved_at")}
    card["exported_from"] = {"file": Path(src).name, "sha256": sha256_file(src)}
    card["slim"] = True
    card["parameter_dtype"] = dtype
    out = save_checkpoint(dst, kind, slim, card)
    index = Path(str(src) + ".captions.npz")
    if captions and index.is_file():
        atomic_write_bytes(Path(str(dst) + ".captions.npz"), index.read_bytes())
    return out
