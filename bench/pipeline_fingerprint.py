"""Fingerprint of a pipeline run folder: what its stages computed, without what changes every run.

Checkpoints carry a fresh ``save_id`` and ``saved_at`` on every save, so two runs that compute the
same weights never have the same bytes. This script hashes what they computed:

* ``.pt`` checkpoints: every tensor of the saved state (name, dtype, shape, bytes), in key order;
* ``.npz`` files: every array (name, dtype, shape, bytes);
* ``.json`` files: the JSON with its volatile keys dropped (wall times, timestamps, save ids,
  hashes of checkpoint files, absolute paths), so metrics and counts still count;
* any other file: its bytes.

Use it to check that a refactor left the tiny pipeline's outputs unchanged::

    robotmdm pipeline --config tiny --out runs/tiny_before     # before the change
    python bench/pipeline_fingerprint.py runs/tiny_before --write docs/bench/tiny_pipeline_fingerprint.json
    robotmdm pipeline --config tiny --out runs/tiny_after      # after it
    python bench/pipeline_fingerprint.py runs/tiny_after --check docs/bench/tiny_pipeline_fingerprint.json

``--check`` prints a table of the files that differ and exits 1 if any does.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import sys
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors

VOLATILE_KEYS = {
    "save_id", "saved_at", "finished_at", "created", "wall_time_s", "timing_s", "steps_per_s", "sha256",
    "checkpoint_sha256", "source_sha256", "start_sha256", "critic_sha256", "hardware", "bytes", "outputs",
}  # fmt: skip
"""JSON keys whose values differ between two identical computations: times, save ids, and the SHA-256 of
files that embed a save id (a stage marker's ``outputs``). Absolute paths are kept, with the run
folder written as ``<RUN>``."""

SKIP_NAMES = {"summary.json", "pipeline.json"}
"""Bookkeeping files of the run folder itself (module paths and wall times only)."""


ROOT = ["<RUN>"]
"""The run folder being fingerprinted (replaced by ``<RUN>`` in every string)."""


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in sorted(obj.items()) if k not in VOLATILE_KEYS}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    if isinstance(obj, str):
        if obj[:1] in "{[":
            try:
                return _strip(json.loads(obj))  # a JSON document inside a string (cards, motion meta)
            except json.JSONDecodeError:
                pass
        return obj.replace(ROOT[0], "<RUN>")
    return obj


def _hash_arrays(items) -> str:
    h = hashlib.sha256()
    for name, a in items:
        a = np.ascontiguousarray(a)
        h.update(f"{name}|{a.dtype}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _flatten_state(prefix: str, obj, out: list) -> None:
    import torch

    if prefix.rsplit("/", 1)[-1] in VOLATILE_KEYS:
        return
    if isinstance(obj, torch.Tensor):
        out.append((prefix, obj.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy()))
        out.append((prefix + "#meta", np.frombuffer(f"{obj.dtype}{tuple(obj.shape)}".encode(), dtype=np.uint8)))
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            _flatten_state(f"{prefix}/{k}", obj[k], out)
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _flatten_state(f"{prefix}[{i}]", v, out)
    elif isinstance(obj, int | float | bool | str) or obj is None:
        out.append((prefix, np.frombuffer(repr(_strip(obj)).encode(), dtype=np.uint8)))


def file_fingerprint(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".pt":
        import torch

        blob = torch.load(path, map_location="cpu", weights_only=True)
        items: list = []
        _flatten_state("state", blob.get("state", blob) if isinstance(blob, dict) else blob, items)
        return "pt:" + _hash_arrays(items)
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            arrays = [(k, z[k]) for k in sorted(z.files)]
        text = [(k, np.array(json.dumps(_strip(str(a)), sort_keys=True))) for k, a in arrays if a.dtype.kind == "U"]
        arrays = [(k, a) for k, a in arrays if a.dtype.kind != "U"] + text
        return "npz:" + _hash_arrays(arrays)
    if suffix == ".json":
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            pass
        else:
            return "json:" + hashlib.sha256(json.dumps(_strip(data), sort_keys=True).encode()).hexdigest()
    return "bytes:" + hashlib.sha256(path.read_bytes()).hexdigest()


def run_fingerprint(root: Path) -> dict[str, str]:
    """Relative path -> fingerprint of every file in the run folder (logs and bookkeeping skipped)."""
    ROOT[0] = str(Path(root).absolute())
    out = {}
    for p in sorted(root.rglob("*")):
        if not p.is_file() or p.is_symlink() or p.name in SKIP_NAMES or p.suffix in (".log", ".csv", ".tmp"):
            continue
        rel = p.relative_to(root)
        if rel.parts[0] in ("figures",) and p.suffix == ".png":
            continue  # matplotlib embeds its version and fonts; the figures' inputs are fingerprinted
        out[str(rel)] = file_fingerprint(p)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--write", type=Path, help="write the fingerprint as JSON")
    ap.add_argument("--check", type=Path, help="compare with a recorded fingerprint; exit 1 on any difference")
    a = ap.parse_args(argv)
    if not a.run_dir.is_dir():
        print(f"{a.run_dir}: not a folder", file=sys.stderr)
        return 2
    fp = run_fingerprint(a.run_dir)
    if a.write:
        buf = io.StringIO()
        json.dump({"files": fp}, buf, indent=1, sort_keys=True)
        a.write.write_text(buf.getvalue() + "\n")
        print(f"{len(fp)} files fingerprinted -> {a.write}")
    if a.check:
        ref = json.loads(a.check.read_text())["files"]
        names = sorted(set(ref) | set(fp))
        bad = [(n, ref.get(n, "(absent)")[:20], fp.get(n, "(absent)")[:20]) for n in names if ref.get(n) != fp.get(n)]
        print(f"{'file':<48} {'recorded':<22} {'this run':<22}")
        for n, r, f in bad:
            print(f"{n:<48} {r:<22} {f:<22}")
        print(f"{len(names) - len(bad)} of {len(names)} files identical")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "pipeline_fingerprint"))
