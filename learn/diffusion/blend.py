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

A **composite** (``robotmdm compose-models``, :func:`compose_mdm`) splits the reverse chain instead of the weights:
the base denoises the noisy steps t >= f T and the fine-tune the clean steps t < f T
(:class:`~robotmdm.learn.diffusion.mdm.SwitchedMDM`). A fine-tune made with ``--critic-max-step-fraction f`` was
scored by the critic only at t < f T, so the composite keeps what the base settles at high noise (the motion's
content) and takes the fine-tune's physical detail; with ``columns`` it splits by feature column as well (the
fine-tune's root and legs, the base's arms: both models run at each such step). It stores both weight sets
(twice a slim MDM's size), or with ``--base-by-reference`` the refiner's and the base's path and SHA-256, and loads
through ``load_mdm`` like any MDM; it cannot be fine-tuned, blended or exported again.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robotmdm.learn.checkpoint import load_checkpoint, save_checkpoint
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, sha256_file
from robotmdm.robot.motion import FEATURE_COLUMN_GROUPS


def _weights(state: dict[str, Any]) -> dict[str, torch.Tensor]:
    return state["ema"]["model"]


def blend_mdm(base: str | Path, tuned: str | Path, alpha: float, dst: str | Path) -> Path:
    """Write theta_base + alpha (theta_tuned - theta_base) of two 'mdm' checkpoints to ``dst`` (slim, float16
    parameters, atomic, with card). Raises InputError when the two are not the same model (configs, tensor
    names or shapes) or their normaliser buffers differ."""
    if not (np.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise InputError(f"--alpha: must be in [0, 1] (0: the base model, 1: the fine-tune), got {alpha}")
    pair = _load_pair(base, tuned, dst, "a blend")
    w0, w1 = _weights(pair.s0), _weights(pair.s1)
    blended: dict[str, torch.Tensor] = {}
    for name, a in w0.items():
        if name in pair.params and a.is_floating_point():
            a32, b32 = a.detach().float().cpu(), w1[name].detach().float().cpu()
            blended[name] = (a32 + alpha * (b32 - a32)).to(torch.float16)
        else:  # buffers: equal in both (checked)
            blended[name] = a.detach().cpu().clone()
    state = _slim_state(pair.s0, blended)
    return _save(pair, state, dst, "blend", {"alpha": float(alpha)})


def compose_mdm(
    base: str | Path,
    refiner: str | Path,
    switch_fraction: float,
    dst: str | Path,
    columns: str = "all",
    base_by_reference: bool = False,
) -> Path:
    """Write a composite of two 'mdm' checkpoints to ``dst``: ``base``'s weights at the diffusion steps
    t >= switch_fraction * T and ``refiner``'s at t < switch_fraction * T, there on the feature-column group
    ``columns`` only ('all', 'lower': the root and legs, 'upper'; the base predicts the other columns; see
    :class:`~robotmdm.learn.diffusion.mdm.SwitchedMDM`); float16 parameters, atomic, with card. The same refusals as
    :func:`blend_mdm`.

    ``base_by_reference``: store the base as its path relative to ``dst``'s folder and its SHA-256 instead of its
    weights (half the size; what the repository ships beside checkpoints/mdm.pt); loading reads the base from
    there and refuses, with one line, a base that is missing or has changed."""
    if not (np.isfinite(switch_fraction) and 0.0 < switch_fraction <= 1.0):
        raise InputError(f"--switch-fraction: must be in (0, 1] (the share of the chain the refiner denoises), "
                         f"got {switch_fraction}")  # fmt: skip
    if columns not in FEATURE_COLUMN_GROUPS:
        raise InputError(f"--columns: must be one of {', '.join(FEATURE_COLUMN_GROUPS)}, got {columns!r}")
    pair = _load_pair(base, refiner, dst, "a composite")
    T = int(pair.s0["diffusion_config"]["num_train_timesteps"])
    switch_step = int(round(switch_fraction * T))
    state = _slim_state(pair.s0, {} if base_by_reference else _half(_weights(pair.s0), pair.params))
    state["refiner"] = {"model": _half(_weights(pair.s1), pair.params), "switch_step": switch_step, "columns": columns}
    extra = {"switch_fraction": float(switch_fraction), "switch_step": switch_step, "num_train_timesteps": T,
             "columns": columns, "base_by_reference": bool(base_by_reference)}  # fmt: skip
    if base_by_reference:
        rel = os.path.relpath(Path(base).resolve(), Path(dst).resolve().parent)
        state[BASE_REFERENCE] = {"file": Path(rel).as_posix(), "sha256": sha256_file(base)}
    return _save(pair, state, dst, "composite", extra)


BASE_REFERENCE = "base_reference"
"""State key of a composite that names its base checkpoint ({"file": path relative to the composite's folder,
"sha256"}) instead of holding its weights."""


def referenced_base_weights(path: str | Path, state: dict[str, Any], device: str | torch.device) -> dict[str, Any]:
    """The EMA weights of the base that the composite ``path`` (its ``state``) references, after checking that the
    file exists, is the one composed (SHA-256) and has the composite's model and diffusion configs."""
    ref = state[BASE_REFERENCE]
    base = Path(path).resolve().parent / ref["file"]
    if not base.is_file():
        raise InputError(f"{path}: its base MDM {ref['file']} is not beside it ({base}); keep the two together")
    s0, card0 = load_checkpoint(base, "mdm", map_location=device)  # its card's SHA-256 is the file's (verified there)
    if card0.get("sha256") != ref["sha256"]:
        raise InputError(f"{path}: its base MDM {base} has changed since it was composed; compose the two again")
    if "refiner" in s0 or any(s0[k] != state[k] for k in ("model_config", "diffusion_config")):
        raise InputError(f"{path}: its base {base} is not a plain MDM of the same model and diffusion configs")
    return _weights(s0)


TUNED_CARD_KEYS = ("config", "steps", "critic", "finetuned_from", "value_cap", "hardware", "wall_time_s", "metrics")
"""Fields of the fine-tune's card that a blend's or composite's card keeps under ``<kind>.tuned_card``."""


@dataclass
class _Pair:
    base: Path
    tuned: Path
    s0: dict[str, Any]
    s1: dict[str, Any]
    card0: dict[str, Any]
    card1: dict[str, Any]
    params: set[str]
    """Names of the learnt parameters (the rest are buffers, which must agree)."""


def _load_pair(base: str | Path, tuned: str | Path, dst: str | Path, what: str) -> _Pair:
    base, tuned, dst = Path(base), Path(tuned), Path(dst)
    if dst.resolve() in (base.resolve(), tuned.resolve()):
        raise InputError(f"{dst}: the output must differ from both inputs")
    s0, card0 = load_checkpoint(base, "mdm")
    s1, card1 = load_checkpoint(tuned, "mdm")
    for path, state in ((base, s0), (tuned, s1)):
        if "refiner" in state:
            raise InputError(f"{path}: a composed checkpoint (compose-models); give its parts instead")
    for key in ("model_config", "diffusion_config"):
        if s0[key] != s1[key]:
            raise InputError(f"{tuned}: its {key} differs from {base}'s; {what} needs the same model")
    w0, w1 = _weights(s0), _weights(s1)
    if set(w0) != set(w1):
        raise InputError(f"{tuned}: its weight names differ from {base}'s ({len(set(w0) ^ set(w1))} not shared)")
    from robotmdm.learn.diffusion.mdm import MDM, MDMConfig

    params = {name for name, _ in MDM(MDMConfig.from_dict(s0["model_config"])).named_parameters()}
    for name, a in w0.items():
        b = w1[name]
        if a.shape != b.shape:
            raise InputError(f"{tuned}: weight {name} has shape {tuple(b.shape)}, {base} {tuple(a.shape)}")
        if (name not in params or not a.is_floating_point()) and not torch.equal(a.float(), b.float()):
            raise InputError(f"{tuned}: buffer {name} differs from {base}'s (not a fine-tune of it)")
    return _Pair(base, tuned, s0, s1, card0, card1, params)


def _half(weights: dict[str, torch.Tensor], params: set[str]) -> dict[str, torch.Tensor]:
    """Learnt floating-point parameters as float16 (a slim export's storage), buffers unchanged."""
    out = {}
    for k, v in weights.items():
        half = k in params and v.is_floating_point()
        out[k] = v.detach().cpu().to(torch.float16 if half else v.dtype).clone()
    return out


def _slim_state(s0: dict[str, Any], weights: dict[str, torch.Tensor]) -> dict[str, Any]:
    keep = ("model_config", "data_hash", "step", "wall_time_s", "diffusion_config")
    state: dict[str, Any] = {k: s0[k] for k in keep if k in s0}
    state["ema"] = {"model": weights, "num_updates": int(s0["ema"].get("num_updates", 0)),
                    "decay": float(s0["ema"].get("decay", 0.0))}  # fmt: skip
    state["slim"] = True
    state["parameter_dtype"] = "float16"
    return state


def _save(pair: _Pair, state: dict[str, Any], dst: str | Path, kind: str, extra: dict[str, Any]) -> Path:
    card = {k: pair.card0[k] for k in ("config", "data_hash", "steps", "train_clips") if k in pair.card0}
    card[kind] = {
        **extra,
        "base": {"path": str(pair.base), "sha256": sha256_file(pair.base)},
        "tuned": {"path": str(pair.tuned), "sha256": sha256_file(pair.tuned)},
        # How the fine-tune was made (its recipe, critic, start point and card), so this card alone says it.
        "tuned_card": {k: pair.card1[k] for k in TUNED_CARD_KEYS if k in pair.card1},
    }
    card["slim"] = True
    card["parameter_dtype"] = "float16"
    out = save_checkpoint(dst, "mdm", state, card)
    index = Path(str(pair.base) + ".captions.npz")  # the training-caption index (both share the base's data)
    if index.is_file():
        atomic_write_bytes(Path(str(dst) + ".captions.npz"), index.read_bytes())
    return out
