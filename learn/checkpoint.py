"""Checkpoints with a JSON card beside them.

``save_checkpoint(path, kind, state, card)`` writes ``path`` (a torch file) and ``path.json``
(the card: kind, format version, config, data hash, steps, wall time, device, the hardware it ran
on, metrics, and the SHA-256 of the torch file) atomically, the torch file first and the card last. The torch file
also carries a copy of the card and a random ``save_id``, so a job killed between the two writes
is recognised on load (a complete torch file whose ``save_id`` differs from the card's is a newer
save: its embedded card is used, in memory only: loading never writes) and not mistaken for corruption.
``load_checkpoint`` checks the card, the hash, the kind and the version, and reports any problem
as one :class:`InputError` line naming the file.
"""

from __future__ import annotations

import io
import json
import platform
import time
import uuid
from pathlib import Path
from typing import Any

import torch

from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json, sha256_file

CHECKPOINT_VERSION = 1

SHIPPED_DIR = Path(__file__).resolve().parents[1] / "checkpoints"
"""The checkpoints the repository ships (policy, critic, MDM, RobotMDM, evaluator), found from
the package's own location so that commands run from any folder use them by default."""


def shipped(name: str) -> str:
    """Path of a shipped checkpoint, e.g. ``shipped("policy.pt")``."""
    return str(SHIPPED_DIR / name)


def hardware_name(device: str | torch.device) -> str:
    """What a job on ``device`` runs on: the CUDA card's name (e.g. 'NVIDIA H100 80GB HBM3'), else
    the host CPU's model name."""
    dev = torch.device(device)
    if dev.type == "cuda" and torch.cuda.is_available():
        return torch.cuda.get_device_name(dev)
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "cpu"


def card_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".json")


def save_checkpoint(path: str | Path, kind: str, state: dict[str, Any], card: dict[str, Any]) -> Path:
    """Write ``state`` (tensors, numbers, strings, nested dicts) and its card atomically.

    ``card`` should hold at least ``config``; ``kind``, ``version``, ``sha256``, ``saved_at`` are
    added here, and ``hardware`` (:func:`hardware_name` of the card's ``device``) for a checkpoint that
    is not an export (an export keeps its source's).
    """
    path = Path(path)
    full = dict(card)
    if "device" in full and "hardware" not in full and "exported_from" not in full:
        full["hardware"] = hardware_name(full["device"])
    full.update(
        kind=kind,
        version=CHECKPOINT_VERSION,
        file=path.name,
        save_id=uuid.uuid4().hex,
        saved_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    buf = io.BytesIO()
    blob = {"kind": kind, "version": CHECKPOINT_VERSION, "state": state, "card": json.dumps(full, default=str)}
    torch.save(blob, buf)
    atomic_write_bytes(path, buf.getvalue())
    _write_card(path, full)
    return path


def _write_card(path: Path, card: dict[str, Any]) -> dict[str, Any]:
    full = dict(card, bytes=path.stat().st_size, sha256=sha256_file(path))
    atomic_write_json(card_path(path), full)
    return full


def update_card(path: str | Path, **fields: Any) -> dict[str, Any]:
    """Add or replace fields of a checkpoint's card (e.g. validation metrics computed after the
    save); the checkpoint file and its hash are untouched."""
    card = read_card(path)
    card.update(fields)
    atomic_write_json(card_path(path), card)
    return card


def read_card(path: str | Path) -> dict[str, Any]:
    cp = card_path(path)
    if not cp.is_file():
        raise InputError(f"{cp}: checkpoint card missing (the checkpoint may be incomplete)")
    try:
        card = json.loads(cp.read_text())
    except json.JSONDecodeError as err:
        raise InputError(f"{cp}: checkpoint card is not valid JSON ({err.msg})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{cp}: cannot read checkpoint card ({type(err).__name__})") from None
    if not isinstance(card, dict):
        raise InputError(f"{cp}: checkpoint card is not a JSON object")
    return card


def load_checkpoint(
    path: str | Path, kind: str, map_location: str | torch.device = "cpu", verify_hash: bool = True
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Load and verify a checkpoint of the given ``kind``. Returns (state, card)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: checkpoint not found")
    card = _read_or_repair_card(path) if verify_hash else read_card(path)
    if card.get("kind") != kind:
        raise InputError(f"{path}: is a {card.get('kind')!r} checkpoint, expected {kind!r}")
    if card.get("version") != CHECKPOINT_VERSION:
        raise InputError(
            f"{path}: checkpoint version {card.get('version')} is not supported (expected {CHECKPOINT_VERSION})"
        )
    try:
        blob = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # torch raises many types for damaged files
        raise InputError(f"{path}: cannot read checkpoint ({type(err).__name__})") from None
    if not isinstance(blob, dict) or blob.get("kind") != kind or "state" not in blob:
        raise InputError(f"{path}: not a {kind!r} checkpoint")
    state = blob["state"]
    if isinstance(state, dict) and state.get("parameter_dtype") == "int8":
        state = _dequantize_state(path, state)
    return state, card


INT8_MIN_NUMEL = 1024
"""Parameters with fewer elements (biases, norms, small tables) stay float16 in an int8 export."""


def int8_rows(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric per-row int8 of ``w`` (rows, ...): q = round(w_r / s_r) with s_r = max|w_r| / 127, so that
    |w - s q| <= s / 2. Returns (q int8, the shape of ``w``; s float32 (rows,)). Also the caption index's
    storage (learn.diffusion.caption_index)."""
    rows = w.float().reshape(w.shape[0], -1)
    s = (rows.abs().amax(dim=1) / 127.0).clamp_min(torch.finfo(torch.float32).tiny)
    q = torch.round(rows / s[:, None]).clamp(-127, 127).to(torch.int8).reshape(w.shape)
    return q.contiguous(), s


def quantize_int8(weights: dict[str, torch.Tensor], names: set[str]) -> tuple[dict, dict]:
    """Symmetric per-row int8 of the matrices among ``names`` (floating, >= 2-D, >= INT8_MIN_NUMEL elements).

    Row r of a weight W (out x in...) is stored as q_r = round(W_r / s_r) in [-127, 127] with
    s_r = max|W_r| / 127 (float32), so |W - s q| <= s / 2 elementwise: the error is relative to each output
    channel's own range. Returns (weights with the int8 tensors in place, {name: s (out,)}); other floating
    parameters are float16, buffers and integer tensors unchanged.
    """
    out, scales = {}, {}
    for k, v in weights.items():
        v = v.detach().to("cpu")
        if k in names and v.is_floating_point() and v.dim() >= 2 and v.numel() >= INT8_MIN_NUMEL:
            out[k], scales[k] = int8_rows(v)
        elif k in names and v.is_floating_point():
            out[k] = v.to(torch.float16).clone()
        else:
            out[k] = v.clone()
    return out, scales


def dequantize_int8(weights: dict[str, torch.Tensor], scales: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Inverse of :func:`quantize_int8`: W = s q (float32) for every name in ``scales``."""
    out = dict(weights)
    for k, s in scales.items():
        q = weights[k]
        out[k] = (q.float().reshape(q.shape[0], -1) * s.float()[:, None]).reshape(q.shape)
    return out


def _dequantize_state(path: Path, state: dict[str, Any]) -> dict[str, Any]:
    """An int8 slim export's state with its weights back in float32 (every loader reads it unchanged)."""
    scales = state.get("int8_scales")
    if not isinstance(scales, dict):
        raise InputError(f"{path}: int8 export without its scales (damaged or written by another tool)")
    state = dict(state)
    if "ema" in state:
        state["ema"] = dict(state["ema"], model=dequantize_int8(state["ema"]["model"], scales))
    else:
        state["model"] = dequantize_int8(state["model"], scales)
    return state


def _read_or_repair_card(path: Path) -> dict[str, Any]:
    """The card, verified against the file's SHA-256; after a kill between the torch write and
    the card write, the card of the (complete, newer) torch file is the copy inside it, with its size
    and hash. Loading only reads: the card file is left as it is (the next save writes a new one)."""
    cp = card_path(path)
    card = read_card(path) if cp.is_file() else None
    if card is not None and sha256_file(path) == card.get("sha256"):
        return card
    embedded = _embedded_card(path)
    if embedded is None or (card is not None and embedded.get("save_id") == card.get("save_id")):
        if card is None:
            raise InputError(f"{cp}: checkpoint card missing (the checkpoint may be incomplete)")
        raise InputError(f"{path}: checkpoint is corrupt or truncated (SHA-256 does not match its card)")
    return dict(embedded, bytes=path.stat().st_size, sha256=sha256_file(path))


def _embedded_card(path: Path) -> dict[str, Any] | None:
    """The card saved inside a torch checkpoint, or None when the file cannot be read."""
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
        card = json.loads(blob["card"]) if isinstance(blob, dict) and "card" in blob else None
    except Exception:  # a truncated or damaged file: the caller reports it
        return None
    return card if isinstance(card, dict) else None


def check_shapes(path: str | Path, module: torch.nn.Module, state_dict: dict[str, torch.Tensor]) -> None:
    """Raise one InputError line if ``state_dict`` does not fit ``module`` (names or shapes)."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    extra = sorted(set(state_dict) - set(own))
    if missing or extra:
        raise InputError(f"{path}: parameters do not match the model (missing {missing[:3]}, unexpected {extra[:3]})")
    for k, v in own.items():
        if tuple(v.shape) != tuple(state_dict[k].shape):
            raise InputError(
                f"{path}: parameter {k} has shape {tuple(state_dict[k].shape)}, model expects {tuple(v.shape)}"
            )


def is_slim(state: dict[str, Any]) -> bool:
    """True for the state of a slim export (no optimiser, no RNG: not resumable)."""
    return bool(state.get("slim", False))


def refuse_slim_resume(path: str | Path, state: dict[str, Any]) -> None:
    """One InputError line when a training run would resume from a slim export."""
    if is_slim(state):
        raise InputError(
            f"{path}: is a slim export (weights only) and cannot be resumed; "
            "pass a new --out (and the export as the start point) or --no-resume"
        )
