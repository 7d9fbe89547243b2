"""Text-annotated motion datasets on disk: one folder, three files.

``motions.npz``   ``features`` (total_frames, 47) float32 (all clips concatenated), ``offsets``
                  (n_clips + 1,) int64 (clip i is rows offsets[i]:offsets[i+1]), ``fps`` (n_clips,).
``clips.json``    a list, per clip: ``id``, ``captions``, ``split``, ``meta``, ``n_frames``.
``manifest.json`` ``format_version``, ``info`` (seed, builder config, ...), ``n_clips``, ``hours``,
                  ``data_hash`` (sha256 of the features, offsets, fps and the clips.json text).

The manifest is written last (each file atomically), so a folder without a valid manifest is an
incomplete build. Every problem on loading is an :class:`InputError` naming the file.
"""

from __future__ import annotations

import hashlib
import json
import time
import zipfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmdm.robot.clip import Clip
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_save_npz, atomic_write_bytes, atomic_write_json, json_default
from robotmdm.robot.motion import FEATURE_DIM

DATASET_FORMAT_VERSION = 1
SPLITS = ("train", "val", "test")


@dataclass
class Dataset:
    """A loaded dataset folder."""

    path: Path
    clips: list[Clip]
    info: dict
    data_hash: str

    def split(self, name: str) -> list[Clip]:
        if name not in SPLITS:
            raise InputError(f"unknown split {name!r}; splits: {', '.join(SPLITS)}")
        return [c for c in self.clips if c.split == name]

    def captions(self) -> list[str]:
        """All captions of all clips, in clip order."""
        return [text for c in self.clips for text in c.captions]

    @property
    def hours(self) -> float:
        return sum(c.duration_s for c in self.clips) / 3600.0


def _clips_json(clips: list[Clip]) -> bytes:
    rows = []
    for i, c in enumerate(clips):
        rows.append(
            {
                "id": str(c.meta.get("clip_id", f"clip_{i:06d}")),
                "captions": list(c.captions),
                "split": c.split,
                "meta": c.meta,
                "n_frames": c.n_frames,
            }
        )
    return (json.dumps(rows, sort_keys=True, default=json_default) + "\n").encode()


def _hash(features: np.ndarray, offsets: np.ndarray, fps: np.ndarray, clips_text: bytes) -> str:
    h = hashlib.sha256()
    for arr in (features.astype(np.float32), offsets.astype(np.int64), fps.astype(np.float64)):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(clips_text)
    return h.hexdigest()


def write_dataset(out_dir: str | Path, clips: list[Clip], info: dict) -> Path:
    """Write ``clips`` to ``out_dir`` (motions.npz, clips.json, then manifest.json). Returns the folder."""
    out = Path(out_dir)
    if not clips:
        raise InputError(f"{out}: no clips to write")
    for i, c in enumerate(clips):
        f = np.asarray(c.features)
        if f.ndim != 2 or f.shape[1] != FEATURE_DIM or f.shape[0] < 1 or not np.all(np.isfinite(f)):
            raise InputError(f"clip {i}: features must be finite (n, {FEATURE_DIM}), got {f.shape}")
        if c.split not in SPLITS:
            raise InputError(f"clip {i}: split must be one of {', '.join(SPLITS)}, got {c.split!r}")
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        manifest_path.unlink()  # the folder is incomplete until the new manifest is written
    lengths = np.array([c.n_frames for c in clips], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    features = np.concatenate([np.asarray(c.features, dtype=np.float32) for c in clips], axis=0)
    fps = np.array([c.fps for c in clips], dtype=np.float64)
    clips_text = _clips_json(clips)
    atomic_save_npz(out / "motions.npz", features=features, offsets=offsets, fps=fps)
    atomic_write_bytes(out / "clips.json", clips_text)
    manifest = {
        "format_version": DATASET_FORMAT_VERSION,
        "info": info,
        "n_clips": len(clips),
        "n_frames": int(offsets[-1]),
        "hours": float((lengths / fps).sum() / 3600.0),
        "data_hash": _hash(features, offsets, fps, clips_text),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    atomic_write_json(manifest_path, manifest)
    return out


def read_manifest(path: str | Path) -> dict:
    """The manifest of a dataset folder; InputError if missing or invalid."""
    folder = Path(path)
    if not folder.is_dir():
        raise InputError(f"{folder}: dataset folder not found")
    mpath = folder / "manifest.json"
    if not mpath.is_file():
        raise InputError(f"{mpath}: missing (incomplete or not a dataset folder)")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{mpath}: not valid JSON ({err})") from None
    if not isinstance(manifest, dict):
        raise InputError(f"{mpath}: expected a JSON object")
    missing = {"format_version", "info", "n_clips", "data_hash"} - manifest.keys()
    if missing:
        raise InputError(f"{mpath}: missing {', '.join(sorted(missing))}")
    if int(manifest["format_version"]) > DATASET_FORMAT_VERSION:
        raise InputError(f"{mpath}: format_version {manifest['format_version']} is newer than supported")
    return manifest


def load_dataset(path: str | Path, verify_hash: bool = True) -> Dataset:
    """Load and validate a dataset folder written by :func:`write_dataset`."""
    folder = Path(path)
    manifest = read_manifest(folder)
    npz = folder / "motions.npz"
    if not npz.is_file():
        raise InputError(f"{npz}: missing")
    try:
        with np.load(npz, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as err:
        raise InputError(f"{npz}: not a readable .npz file ({err})") from None
    missing = {"features", "offsets", "fps"} - data.keys()
    if missing:
        raise InputError(f"{npz}: missing arrays {', '.join(sorted(missing))}")
    features, offsets, fps = data["features"], data["offsets"], data["fps"]
    if features.ndim != 2 or features.shape[1] != FEATURE_DIM or features.dtype.kind != "f":
        raise InputError(f"{npz}: features must be float (total_frames, {FEATURE_DIM}), got {features.shape}")
    if not np.all(np.isfinite(features)):
        raise InputError(f"{npz}: features contain NaN or Inf")
    n_clips = int(manifest["n_clips"])
    if offsets.shape != (n_clips + 1,) or offsets.dtype.kind not in "iu":
        raise InputError(f"{npz}: offsets must be integer ({n_clips + 1},), got {offsets.shape}")
    if offsets[0] != 0 or offsets[-1] != features.shape[0] or np.any(np.diff(offsets) < 1):
        raise InputError(f"{npz}: offsets inconsistent with {features.shape[0]} frames (must rise from 0)")
    if fps.shape != (n_clips,) or not np.all(np.isfinite(fps) & (fps > 0)):
        raise InputError(f"{npz}: fps must be positive, shape ({n_clips},), got {fps.shape}")
    cpath = folder / "clips.json"
    if not cpath.is_file():
        raise InputError(f"{cpath}: missing")
    clips_text = cpath.read_bytes()
    try:
        rows = json.loads(clips_text)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{cpath}: not valid JSON ({err})") from None
    if not isinstance(rows, list) or len(rows) != n_clips:
        raise InputError(f"{cpath}: expected a list of {n_clips} clips")
    if verify_hash and _hash(features, offsets, fps, clips_text) != manifest["data_hash"]:
        raise InputError(f"{folder}: data_hash does not match the manifest (files changed or corrupt)")
    clips = []
    for i, row in enumerate(rows):
        try:
            n = int(row["n_frames"])
            split = str(row["split"])
            captions = [str(s) for s in row["captions"]]
            meta = dict(row.get("meta", {}))
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{cpath}: clip {i} lacks id/captions/split/n_frames") from None
        if n != offsets[i + 1] - offsets[i]:
            raise InputError(
                f"{cpath}: clip {i} has n_frames {n}, motions.npz offsets say {offsets[i + 1] - offsets[i]}"
            )
        if split not in SPLITS:
            raise InputError(f"{cpath}: clip {i} has unknown split {split!r}")
        meta.setdefault("clip_id", row.get("id"))
        clips.append(Clip(features[offsets[i] : offsets[i + 1]], captions, split, meta, float(fps[i])))
    return Dataset(folder, clips, manifest["info"], manifest["data_hash"])


def load_dataset_motions(
    path: str | Path, split: str = "train", clean_only: bool = False
) -> tuple[list[np.ndarray], float]:
    """Features (n_i, 47) and fps of a dataset's ``split`` clips (with ``clean_only``: those without
    injected defects), the motions `evaluate tracking --dataset` and bench/tracking_real.py track."""
    clips = load_dataset(path).split(split)
    if clean_only:
        clips = [c for c in clips if not c.meta.get("defects")]
    if not clips:
        raise InputError(f"{path}: split {split!r} has no (clean) clips")
    return [c.features for c in clips], float(clips[0].fps)


# ----------------------------------------------------------------------------------------------
# Building with a cache, and statistics.
# ----------------------------------------------------------------------------------------------


def build_dataset(out_dir: str | Path, config=None, progress: bool = True) -> tuple[Path, bool, float]:
    """Build the procedural library into ``out_dir`` unless it already holds the same build.

    Returns (folder, built, seconds); ``built`` is False when a valid manifest with the same
    builder config (seed included) was found and the build was skipped.
    """
    from robotmdm.robot.library import LibraryConfig, build_library

    config = config or LibraryConfig()
    out = Path(out_dir)
    wanted = config.builder_config()
    try:
        manifest = read_manifest(out)
        if manifest["info"].get("builder_config") == wanted and (out / "motions.npz").is_file():
            return out, False, 0.0
    except InputError:
        pass
    t0 = time.perf_counter()
    clips = build_library(config, progress=progress)
    info = {"source": "procedural library", "seed": config.seed, "builder_config": wanted}
    write_dataset(out, clips, info)
    return out, True, time.perf_counter() - t0


def dataset_stats(path: str | Path) -> dict:
    """Counts of a dataset: clips, hours, captions, splits, families and defects (clean vs defective).

    The physical-check rates (joint limits, speeds, self-collision, foot skating) need the Warp
    checks: ``robotmdm.kernels.motion_checks.dataset_check_stats`` adds them.
    """
    ds = load_dataset(path)
    caps = ds.captions()
    family = Counter(str(c.meta.get("family", c.meta.get("source", "?"))) for c in ds.clips)
    defects = Counter(d for c in ds.clips for d in c.meta.get("defects", []))
    splits = Counter(c.split for c in ds.clips)
    stats: dict = {
        "path": str(ds.path),
        "clips": len(ds.clips),
        "hours": ds.hours,
        "captions": len(caps),
        "unique_captions": len(set(caps)),
        "splits": dict(splits),
        "families": dict(sorted(family.items())),
        "defects": dict(sorted(defects.items())),
        "n_clean": sum(1 for c in ds.clips if not c.meta.get("defects")),
    }
    stats["n_defective"] = stats["clips"] - stats["n_clean"]
    return stats


def format_stats(stats: dict) -> str:
    """A readable report of :func:`dataset_stats`."""
    lines = [
        f"dataset {stats['path']}",
        f"clips {stats['clips']} ({stats['n_clean']} clean, {stats['n_defective']} with defects), "
        f"{stats['hours']:.2f} hours, captions {stats['captions']} ({stats['unique_captions']} unique), "
        "splits " + ", ".join(f"{k} {v}" for k, v in sorted(stats["splits"].items())),
        "",
        "family counts:",
    ]
    fams = list(stats["families"].items())
    for i in range(0, len(fams), 3):
        lines.append("  " + "".join(f"{k:<26}{v:>5}   " for k, v in fams[i : i + 3]).rstrip())
    lines += ["", "defect counts:"]
    lines += [f"  {k:<26}{v:>5}" for k, v in stats["defects"].items()] or ["  (none)"]
    lines += ["", f"{'rates (fraction of frames / of clips)':<40}{'clean':>16}{'defective':>16}"]
    rates = stats.get("rates", {})
    for key, label in (
        ("joint_limit", "joint-limit violation"),
        ("joint_speed", "joint-speed violation"),
        ("self_collision", "self-collision"),
        ("foot_skating", "foot skating (contact frames)"),
    ):
        row = f"  {label:<38}"
        for g in ("clean", "defective"):
            r = rates.get(g)
            if not r or r.get(key) is None:
                row += f"{'-':>16}"
                continue
            clip_key = f"clips_{key}"
            cell = f"{r[key]:.4f}" + (f" / {r[clip_key]:.3f}" if clip_key in r else "")
            row += f"{cell:>16}"
        lines.append(row)
    return "\n".join(lines)
