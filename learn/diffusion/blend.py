"""Weight-space interpolation between an MDM and its RobotMDM fine-tune (``robotmdm blend-models``).

For a base model with weights theta_0 (MDM) and a fine-tune theta_1 of it (RobotMDM, Eq. 7), the blend at
alpha is the model with

    theta(alpha) = theta_0 + alpha (theta_1 - theta_0),        alpha in [0, 1]

(WiSE-FT, Wortsman et al. 2022, "Robust fine-tuning of zero-shot models": the straight line between a model
and its fine-tune often keeps most of the fine-tune's gain at a fraction of its drift from the base). Here it
trades the critic's physical alignment (falls, tracking error: Table 3) against closeness to MDM's text
following (FID, R-precision: Table 2) after training, with no GPU, one number per model: alpha = 0 is MDM,
alpha = 1 the fine-tune.

Both checkpoints must be of kind 'mdm' with the same model and diffusion configs (a fine-tune starts from the
base, so they do); buffers that are not learnt (the feature normaliser, positional tables) must agree, since a
blend of two normalisations would de-normalise neither model's outputs correctly. The EMA weights are the ones
blended (what generation uses). The output is a slim export (float16 parameters, as ``export-model``) whose card
records both sources (path, SHA-256) and alpha; ``generate`` and the evaluations load it unchanged.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from robotmdm.learn.checkpoint import load_checkpoint, save_checkpoint
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, sha256_file

TUNED_CARD_KEYS = ("config", "steps", "critic", "finetuned_from", "value_cap", "hardware", "wall_time_s", "metrics")
"""Fields of the fine-tune's card that a blend's card keeps under ``blend.tuned_card``."""


def _weights(state: dict[str, Any]) -> dict[str, torch.Tensor]:
    return state["ema"]["model"]


def blend_mdm(base: str | Path, tuned: str | Path, alpha: float, dst: str | Path) -> Path:
    """Write theta_base + alpha (theta_tuned - theta_base) of two 'mdm' checkpoints to ``dst`` (slim, float16
    parameters, atomic, with card). Raises InputError when the two are not the same model (configs, tensor
    names or shapes) or their normaliser buffers differ."""
    if not (np.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise InputError(f"--alpha: must be in [0, 1] (0: the base model, 1: the fine-tune), got {alpha}")
    base, tuned, dst = Path(base), Path(tuned), Path(dst)
    if dst.resolve() in (base.resolve(), tuned.resolve()):
        raise InputError(f"{dst}: the output must differ from both inputs")
    s0, card0 = load_checkpoint(base, "mdm")
    s1, card1 = load_checkpoint(tuned, "mdm")
    for key in ("model_config", "diffusion_config"):
        if s0[key] != s1[key]:
            raise InputError(f"{tuned}: its {key} differs from {base}'s; a blend needs the same model")
    w0, w1 = _weights(s0), _weights(s1)
    if set(w0) != set(w1):
        raise InputError(f"{tuned}: its weight names differ from {base}'s ({len(set(w0) ^ set(w1))} not shared)")
    from robotmdm.learn.diffusion.mdm import MDM, MDMConfig

    params = {name for name, _ in MDM(MDMConfig.from_dict(s0["model_config"])).named_parameters()}
    blended: dict[str, torch.Tensor] = {}
    for name, a in w0.items():
        b = w1[name]
        if a.shape != b.shape:
            raise InputError(f"{tuned}: weight {name} has shape {tuple(b.shape)}, {base} {tuple(a.shape)}")
        if name not in params or not a.is_floating_point():
            if not torch.equal(a.float(), b.float()):
                raise InputError(f"{tuned}: buffer {name} differs from {base}'s (not a fine-tune of it)")
            blended[name] = a.detach().cpu().clone()
            continue
        a32, b32 = a.detach().float().cpu(), b.detach().float().cpu()
        blended[name] = (a32 + alpha * (b32 - a32)).to(torch.float16)
    keep = ("model_config", "data_hash", "step", "wall_time_s", "diffusion_config")
    state: dict[str, Any] = {k: s0[k] for k in keep if k in s0}
    state["ema"] = {"model": blended, "num_updates": int(s0["ema"].get("num_updates", 0)),
                    "decay": float(s0["ema"].get("decay", 0.0))}  # fmt: skip
    state["slim"] = True
    state["parameter_dtype"] = "float16"
    card = {k: card0[k] for k in ("config", "data_hash", "steps", "train_clips") if k in card0}
    card["blend"] = {
        "alpha": float(alpha),
        "base": {"path": str(base), "sha256": sha256_file(base)},
        "tuned": {"path": str(tuned), "sha256": sha256_file(tuned)},
        # How the fine-tune was made (its recipe, critic, start point and card), so the blend's card alone says it.
        "tuned_card": {k: card1[k] for k in TUNED_CARD_KEYS if k in card1},
    }
    card["slim"] = True
    card["parameter_dtype"] = "float16"
    out = save_checkpoint(dst, "mdm", state, card)
    index = Path(str(base) + ".captions.npz")  # the training-caption index (both share the base's data)
    if index.is_file():
        atomic_write_bytes(Path(str(dst) + ".captions.npz"), index.read_bytes())
    return out
