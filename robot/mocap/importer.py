"""The import pipelines: a HumanML3D folder, a folder of BVH files or of DeepMimic motion files -> a robot
dataset.

read (per file; a bad file is reported by name and skipped, the rest goes on) -> canonical
keypoints at 30 fps -> batched retargeting (robot/mocap/retarget.py) -> projection onto the robot's
limits (robot/mocap/feasibility.py; default on) -> sub-clips by caption ranges -> motions shorter
than ``min_seconds`` dropped -> mirrored copies (robot/mirror.py) -> ``robot.dataset.write_dataset``.
With the projection on, the unprojected reference is written beside it as a dataset of its own,
``<out>/unprojected``. The summary reports clips in and kept (originals and mirrors), hours, mean
keypoint error after retargeting [cm], joint-limit hits, foot skating of the source and of the
robot [cm/s], and per clip what the projection changed (frames clipped, peak speeds before/after).
"""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.mirror import mirror_caption, mirror_features
from robotmdm.robot.mocap.feasibility import FeasibilityConfig
from robotmdm.robot.mocap.retarget import RetargetConfig, retarget_clips
from robotmdm.robot.motion import MOTION_FPS

DEFECT_LIMIT_FRAC = 0.05
"""A clip whose solve clamped more than this fraction of joint-frames gets the 'joint_limits' defect."""
DEFECT_SKATE_CM_S = 5.0
"""A clip whose planted feet slide faster than this [cm/s] gets the 'foot_skate' defect."""


@dataclass
class ImportConfig:
    """Settings of the import pipelines."""

    min_seconds: float = 2.0
    """Motions shorter than this are dropped [s]."""
    mirror: bool = True
    """Add a left/right mirrored copy of every clip that the source does not mirror already."""
    units: str = "auto"
    """BVH length unit: auto, m, cm, mm, inch, cmu (0.056 m) or metres per unit."""
    up_axis: str = "auto"
    """BVH up axis: auto, x, y, z (optionally signed)."""
    progress: bool = True
    """tqdm progress bars."""
    repeat_loops: bool = True
    """DeepMimic: a clip marked ``Loop: wrap`` that is shorter than ``min_seconds`` is repeated cycle after cycle
    until it lasts ``min_seconds`` (:func:`robotmdm.robot.mocap.deepmimic.repeat_loop`; the clip's meta records
    ``loop_cycles``); False: it stays one cycle (and is dropped as too short)."""
    retarget: RetargetConfig = field(default_factory=RetargetConfig)
    """IK settings."""
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    """Projection of the retargeted reference onto the robot's limits (``enabled=False``: keep it raw)."""


@dataclass
class ImportSummary:
    source: str
    out: Path | None = None
    clips_in: int = 0
    clips_kept: int = 0
    originals_kept: int = 0
    mirrors_kept: int = 0
    hours: float = 0.0
    keypoint_error_cm: float = float("nan")
    limit_hits: int = 0
    limit_hit_frac: float = 0.0
    skate_source_cm_s: float = float("nan")
    skate_robot_cm_s: float = float("nan")
    dropped_short: int = 0
    skipped: list[str] = field(default_factory=list)
    seconds: float = 0.0
    retargeted_seconds: float = 0.0
    projected: bool = False
    flagged: list[str] = field(default_factory=list)
    """Files kept with a warning (e.g. a caption stem matched by path)."""
    per_clip: list[dict] = field(default_factory=list)
    """Per source clip: id, and what the projection changed (frames clipped, speeds before/after)."""

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["out"] = str(self.out) if self.out else None
        return d

    def text(self) -> str:
        lines = [
            f"{self.source} import -> {self.out}",
            f"  clips in             {self.clips_in}",
            f"  clips kept           {self.clips_kept} ({self.originals_kept} originals, {self.mirrors_kept} mirrors; "
            f"{self.dropped_short} shorter than the minimum dropped)",
            f"  hours                {self.hours:.3f}",
            f"  keypoint error       {self.keypoint_error_cm:.2f} cm (mean, after retargeting)",
            f"  joint-limit hits     {self.limit_hits} joint-frames ({100 * self.limit_hit_frac:.2f} %)",
            f"  foot skate           {self.skate_source_cm_s:.2f} cm/s source -> "
            f"{self.skate_robot_cm_s:.2f} cm/s robot",
            f"  retargeting speed    {self.retargeted_seconds / max(self.seconds, 1e-9):.1f} clip-seconds per second",
        ]
        if self.per_clip:
            lines.append("  projection onto the robot's limits" + ("" if self.projected else " (off: measured only)"))
            lines.append(
                f"    {'clip':<24}{'frames':>7}{'clipped':>8}{'changed':>8}{'arm peak':>16}{'leg peak':>16}"
                f"{'arm p99':>14}{'tilt':>6}{'height':>7}{'ZMP out':>9}"
            )
            for c in self.per_clip[:40]:
                b, a = c["before"], c["after"]
                lines.append(
                    f"    {c['clip_id'][:23]:<24}{c['frames']:>7}{c.get('frames_range_clipped', 0):>8}"
                    f"{c.get('frames_changed_1deg', 0):>8}"
                    f"{b['peak_speed_arm_rad_s']:>7.1f} ->{a['peak_speed_arm_rad_s']:>5.1f}"
                    f"{b['peak_speed_leg_rad_s']:>9.1f} ->{a['peak_speed_leg_rad_s']:>5.1f}"
                    f"{b['p99_speed_arm_rad_s']:>6.1f} ->{a['p99_speed_arm_rad_s']:>4.1f}"
                    f"{a['root_tilt_median_deg']:>6.1f}{a['root_height_median_m']:>7.3f}"
                    f"{100 * a['zmp_outside_frac']:>8.0f}%"
                )
            if len(self.per_clip) > 40:
                lines.append(f"    ... and {len(self.per_clip) - 40} more")
            lines.append(
                "    (speeds rad/s; limits: legs 21, arms/neck 4.8; tilt: median root tilt deg; height m; ZMP out: "
                "supported frames whose zero-moment point of the robot's CoM is outside its feet)"
            )
        lines.append(f"  flagged files        {len(self.flagged)}")
        lines += [f"    {s}" for s in self.flagged[:20]]
        lines.append(f"  skipped files        {len(self.skipped)}")
        lines += [f"    {s}" for s in self.skipped[:20]]
        if len(self.skipped) > 20:
            lines.append(f"    ... and {len(self.skipped) - 20} more")
        return "\n".join(lines)


@dataclass
class _Source:
    clip_id: str
    keypoints: np.ndarray
    groups: list[tuple[int, int, list[str]]]
    """(frame0, frame1, captions) sub-clips."""
    split: str
    source: str
    params: dict
    mirror_groups: list[tuple[int, int, list[str]]] | None = None
    mirror_id: str | None = None


def _tqdm(iterable=None, **kw):
    from tqdm import tqdm

    return tqdm(iterable, **kw)


def _run(sources: list[_Source], summary: ImportSummary, family: str, out: Path, cfg: ImportConfig, info: dict):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    t0 = time.perf_counter()
    total = sum(len(s.keypoints) for s in sources)
    bar = _tqdm(total=total, desc="retargeting", unit="frame", disable=not cfg.progress)
    results = []
    # Feed the solver clip batches so the bar moves; retarget_clips batches internally too.
    chunk: list[_Source] = []
    frames = 0
    for i, s in enumerate(sources):
        chunk.append(s)
        frames += len(s.keypoints)
        if frames >= cfg.retarget.batch_frames or i == len(sources) - 1:
            results += retarget_clips([c.keypoints for c in chunk], cfg=cfg.retarget)
            bar.update(frames)
            chunk, frames = [], 0
    bar.close()
    summary.seconds = time.perf_counter() - t0
    summary.retargeted_seconds = total / cfg.retarget.fps
    raw_features = [r.features for r in results]
    summary.projected = cfg.feasibility.enabled
    results = [_project(r, s.clip_id, cfg, summary) for s, r in zip(sources, results)]
    clips, raw_clips = [], []
    min_frames = int(np.ceil(cfg.min_seconds * cfg.retarget.fps))
    w = np.array([r.metrics["frames"] for r in results], dtype=np.float64)
    if len(results):
        mean = lambda k: float(np.average([r.metrics[k] for r in results], weights=w))
        summary.keypoint_error_cm = mean("keypoint_error_cm")
        summary.limit_hits = int(sum(r.metrics["limit_hits"] for r in results))
        summary.limit_hit_frac = mean("limit_hit_frac")
        summary.skate_source_cm_s = mean("skate_source_cm_s")
        summary.skate_robot_cm_s = mean("skate_robot_cm_s")
    for s, r, raw in zip(sources, results, raw_features):
        defects = []
        if r.metrics["limit_hit_frac"] > DEFECT_LIMIT_FRAC:
            defects.append("joint_limits")
        if r.metrics["skate_robot_cm_s"] > DEFECT_SKATE_CM_S:
            defects.append("foot_skate")
        variants = [(s.clip_id, r.features, raw, s.groups, False)]
        if s.mirror_groups is not None:
            variants.append((s.mirror_id, mirror_features(r.features), mirror_features(raw), s.mirror_groups, True))
        for cid, feats, raw_feats, groups, mirrored in variants:
            for f0, f1, caps in groups:
                if f1 - f0 < min_frames:
                    summary.dropped_short += 1
                    continue
                sub = f"{cid}" if (f0, f1) == (0, len(feats)) else f"{cid}_{f0}_{f1}"
                meta = {
                    "family": family,
                    "params": dict(
                        s.params, mirrored=mirrored, start_s=f0 / cfg.retarget.fps, end_s=f1 / cfg.retarget.fps
                    ),
                    "defects": list(defects),
                    "source": s.source,
                    "clip_id": sub,
                    "retarget": {
                        k: r.metrics[k] for k in ("keypoint_error_cm", "limit_hit_frac", "skate_robot_cm_s", "scale")
                    },
                    "feasibility": r.metrics.get("feasibility"),
                }
                clips.append(
                    Clip(np.ascontiguousarray(feats[f0:f1], dtype=np.float32), list(caps), s.split, meta, MOTION_FPS)
                )
                raw_meta = dict(meta, projected=False)
                raw_clips.append(
                    Clip(np.ascontiguousarray(raw_feats[f0:f1], dtype=np.float32), list(caps), s.split, raw_meta)
                )
                if mirrored:
                    summary.mirrors_kept += 1
                else:
                    summary.originals_kept += 1
    summary.clips_kept = len(clips)
    summary.hours = sum(c.features.shape[0] for c in clips) / cfg.retarget.fps / 3600.0
    if not clips:
        first = f"; first problem: {summary.skipped[0]}" if summary.skipped else ""
        raise InputError(f"{summary.source}: no clips kept ({len(summary.skipped)} files skipped{first})")
    info = dict(
        info,
        retarget=dataclasses.asdict(cfg.retarget),
        feasibility=dataclasses.asdict(cfg.feasibility),
        summary=summary.as_dict(),
    )
    summary.out = write_dataset(out, clips, info)
    if cfg.feasibility.enabled:
        write_dataset(out / "unprojected", raw_clips, dict(info, projected=False))
    return summary


def _project(r, clip_id: str, cfg: ImportConfig, summary: ImportSummary):
    """Project one retargeted clip onto the robot's limits (when enabled); record before/after."""
    from robotmdm.robot.mocap.feasibility import motion_feasibility, project_motion
    from robotmdm.robot.mocap.retarget import RetargetResult, foot_skate, robot_keypoints_np
    from robotmdm.robot.motion import features_from_states

    fps = cfg.retarget.fps
    before = motion_feasibility(r.features, fps)
    report: dict = {"clip_id": clip_id, "frames": int(len(r.features)), "before": before}
    if not cfg.feasibility.enabled:
        report["after"] = before
        summary.per_clip.append(report)
        r.metrics["feasibility"] = report
        return r
    if cfg.feasibility.balance:
        from robotmdm.robot.mocap.retarget import rebalance

        r, report["rebalance"] = rebalance(r, cfg=cfg.retarget, margin=cfg.feasibility.balance_margin)
    states, changes = project_motion(r.root_pos, r.root_quat, r.joint_pos, r.contacts, fps, cfg=cfg.feasibility)
    feats = features_from_states(states)
    report.update(changes)
    report["after"] = motion_feasibility(feats, fps)
    kp = robot_keypoints_np(_robot(), states.root_pos, states.root_quat, states.joint_pos)
    report["skate_robot_cm_s_after"] = 100.0 * foot_skate(kp, r.contacts, fps)
    summary.per_clip.append(report)
    metrics = dict(r.metrics, feasibility=report)
    return RetargetResult(feats, states.root_pos, states.root_quat, states.joint_pos, r.contacts, metrics)


def _robot():
    from robotmdm.robot.description import load_robot

    return load_robot()


# ----------------------------------------------------------------------------------------------
# HumanML3D
# ----------------------------------------------------------------------------------------------
def import_humanml3d(src: str | Path, out: str | Path, cfg: ImportConfig | None = None) -> ImportSummary:
    """Import a HumanML3D folder (new_joints/, texts/, split files) into a dataset at ``out``."""
    from robotmdm.robot.mocap.humanml3d import load_joints, scan_humanml3d, subclips

    cfg = cfg or ImportConfig()
    fps = cfg.retarget.fps
    items, problems = scan_humanml3d(src)
    summary = ImportSummary(source=f"HumanML3D {src}", skipped=list(problems))
    summary.clips_in = len(items) + sum(1 for p in problems if p.endswith("skipped"))
    by_id = {it.clip_id: it for it in items}
    sources: list[_Source] = []
    for it in _tqdm(items, desc="reading", unit="clip", disable=not cfg.progress):
        if it.mirrored and it.clip_id[1:] in by_id:
            continue  # made from its original by mirror_features below
        try:
            kp = load_joints(it, fps)
        except InputError as err:
            summary.skipped.append(str(err))
            continue
        groups = subclips(it, len(kp), fps)
        s = _Source(it.clip_id, kp, groups, it.split, str(it.joints_path), {"mirrored_source": it.mirrored})
        twin = by_id.get("M" + it.clip_id)
        if twin is not None:
            s.mirror_id, s.mirror_groups = twin.clip_id, subclips(twin, len(kp), fps)
        elif cfg.mirror and not it.mirrored:
            s.mirror_id = "M" + it.clip_id
            s.mirror_groups = [(a, b, [mirror_caption(c) for c in caps]) for a, b, caps in groups]
        sources.append(s)
    info = {"source": "humanml3d", "src": str(src)}
    return _run(sources, summary, "humanml3d", Path(out), cfg, info)


# ----------------------------------------------------------------------------------------------
# BVH
# ----------------------------------------------------------------------------------------------
_HEADER = {"file", "filename", "name", "path", "clip", "motion"}


CAPTION_SUFFIXES = (".bvh", ".txt", ".json")
"""Motion-file suffixes a captions row may name a file with (BVH; DeepMimic's JSON ``.txt`` / ``.json``)."""


def caption_key(cell: str) -> str:
    """The file named by a captions row: its path relative to the motion folder, '/'-separated,
    without a ``.bvh``, ``.txt`` or ``.json`` suffix (``sub/walk.bvh`` -> ``sub/walk``;
    ``humanoid3d_walk.txt`` -> ``humanoid3d_walk``; ``walk`` -> ``walk``)."""
    key = cell.strip().replace("\\", "/")
    while key.startswith("./"):
        key = key[2:]
    low = key.lower()
    suffix = next((x for x in CAPTION_SUFFIXES if low.endswith(x)), "")
    return key[: len(key) - len(suffix)]


def read_captions(path: str | Path) -> dict[str, tuple[list[str], str | None]]:
    """CSV/TSV side file: ``file, caption[, split]`` rows -> {file key: (captions, split)}.

    ``file`` is a file name or a path relative to the motion folder (:func:`caption_key`); a bare
    name matches the file of that name in any subfolder when only one has it. Several rows for one
    file give several captions; a caption cell may also hold several captions separated by ``|``.
    A first row whose first cell is ``file``/``name``/... is a header. A UTF-8 BOM is dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: captions file not found")
    text = path.read_text(encoding="utf-8-sig", errors="replace")
    first = text.splitlines()[0] if text.strip() else ""
    delim = "\t" if path.suffix.lower() == ".tsv" or "\t" in first else ","
    out: dict[str, tuple[list[str], str | None]] = {}
    for n, row in enumerate(csv.reader(text.splitlines(), delimiter=delim)):
        if not row or not any(c.strip() for c in row):
            continue
        if n == 0 and row[0].strip().lower() in _HEADER:
            continue
        if len(row) < 2 or not row[1].strip():
            raise InputError(f"{path}: line {n + 1}: expected 'file{delim!r}caption[{delim!r}split]'")
        stem = caption_key(row[0])
        split = row[2].strip().lower() if len(row) > 2 and row[2].strip() else None
        if split is not None and split not in ("train", "val", "test"):
            raise InputError(f"{path}: line {n + 1}: split must be train, val or test, got {split!r}")
        caps, old_split = out.get(stem, ([], None))
        caps += [c.strip() for c in row[1].split("|") if c.strip()]
        out[stem] = (caps, split or old_split)
    if not out:
        raise InputError(f"{path}: no captions")
    return out


class _FileNames:
    """Names of the motion files of a folder: each file is named by its path relative to the folder
    without its suffix; a stem shared by files in several folders is ambiguous: such files get path-based
    ids (``sub__walk``) and need path-keyed captions."""

    def __init__(self, files: list[Path], src_dir: Path):
        self.rel = {f: f.relative_to(src_dir).with_suffix("").as_posix() for f in files}
        self.stem_files: dict[str, list[Path]] = {}
        for f in files:
            self.stem_files.setdefault(f.stem, []).append(f)
        self.src_dir = src_dir
        self.by_rel: dict[str, list[Path]] = {}
        for f in files:
            self.by_rel.setdefault(self.rel[f], []).append(f)

    def unused_captions(self, caps: dict, captions: str | Path, suffix: str) -> list[str]:
        """One problem per captions key that names no file."""
        keys = sorted(set(caps) - set(self.rel.values()) - set(self.stem_files))
        return [f"{captions}: captions for {k!r} but no {k}{suffix} in {self.src_dir}" for k in keys]

    def caption_key(self, f: Path, caps: dict, captions: str | Path) -> tuple[str | None, str | None]:
        """(key of ``f``'s captions, None) or (None, why it has none)."""
        twins = self.by_rel[self.rel[f]]
        if len(twins) > 1:
            listed = ", ".join(g.name for g in twins)
            return None, f"{f}: {len(twins)} files are named {self.rel[f]!r} but for their suffix ({listed}), skipped"
        key = self.rel[f] if self.rel[f] in caps else f.stem
        if key not in caps:
            return None, f"{f}: no caption in {captions}, skipped"
        same = self.stem_files[f.stem]
        if len(same) > 1 and key == f.stem and self.rel[f] != f.stem:
            others = ", ".join(self.rel[g] for g in same)
            return None, (
                f"{f}: ambiguous caption {f.stem!r}: {len(same)} files have that name ({others}); "
                f"name the file by its path ({self.rel[f]}) in {captions}, skipped"
            )
        return key, None

    def clip_id(self, f: Path) -> str:
        return self.rel[f].replace("/", "__") if len(self.stem_files[f.stem]) > 1 else f.stem


def import_bvh(
    src_dir: str | Path,
    captions: str | Path,
    out: str | Path,
    mapping: str | Path | None = None,
    cfg: ImportConfig | None = None,
) -> ImportSummary:
    """Import every ``*.bvh`` under ``src_dir`` with captions from a CSV/TSV side file."""
    from robotmdm.robot.mocap.bvh import bvh_keypoints, parse_bvh
    from robotmdm.robot.mocap.keypoints import load_mapping

    cfg = cfg or ImportConfig()
    src_dir = Path(src_dir)
    if not src_dir.is_dir():
        raise InputError(f"{src_dir}: BVH folder not found")
    files = sorted(src_dir.rglob("*.bvh"))
    if not files:
        raise InputError(f"{src_dir}: empty folder, no .bvh files")
    caps = read_captions(captions)
    user_map, opts = (None, {})
    if mapping is not None:
        user_map, opts = load_mapping(mapping)
    units = opts.get("units", cfg.units)
    up = opts.get("up_axis", cfg.up_axis)
    summary = ImportSummary(source=f"BVH {src_dir}", clips_in=len(files))
    names = _FileNames(files, src_dir)
    summary.skipped += names.unused_captions(caps, captions, ".bvh")
    sources: list[_Source] = []
    fps = cfg.retarget.fps
    for f in _tqdm(files, desc="reading", unit="file", disable=not cfg.progress):
        key, problem = names.caption_key(f, caps, captions)
        if problem:
            summary.skipped.append(problem)
            continue
        try:
            kp, kinfo = bvh_keypoints(parse_bvh(f), user_map, units, up, fps)
        except InputError as err:
            summary.skipped.append(f"{err}, skipped")
            continue
        summary.flagged += [f"{f}: {w}" for w in kinfo.get("warnings", [])]
        texts, split = caps[key]
        clip_id = names.clip_id(f)
        params = {k: kinfo[k] for k in ("mapping", "metres_per_unit", "source_fps")}
        groups = [(0, len(kp), texts)]
        s = _Source(clip_id, kp, groups, split or "train", str(f), params)
        if cfg.mirror:
            s.mirror_id = "M" + clip_id
            s.mirror_groups = [(0, len(kp), [mirror_caption(t) for t in texts])]
        sources.append(s)
    info = {
        "source": "bvh",
        "src": str(src_dir),
        "captions": str(captions),
        "mapping": str(mapping) if mapping else None,
    }
    return _run(sources, summary, "bvh", Path(out), cfg, info)


# ----------------------------------------------------------------------------------------------
# DeepMimic
# ----------------------------------------------------------------------------------------------
MIRROR_SUFFIX = "_mirror"
"""DeepMimic names a left/right mirrored copy of a clip ``<clip>_mirror`` (data/motions/long/)."""
CHARACTER_NAME = "humanoid3d.txt"
"""The character file looked for in the motion folder and its parent when none is given."""


def find_character(src_dir: str | Path) -> Path:
    """``humanoid3d.txt`` holding a ``Skeleton`` in ``src_dir`` or its parent, else an InputError."""
    from robotmdm.robot.mocap.deepmimic import load_json

    src_dir = Path(src_dir)
    for d in (src_dir, src_dir.parent):
        p = d / CHARACTER_NAME
        if p.is_file():
            try:
                if isinstance(data := load_json(p, "character file"), dict) and "Skeleton" in data:
                    return p
            except InputError:
                continue
    raise InputError(
        f"{src_dir}: no DeepMimic character file ({CHARACTER_NAME} with a 'Skeleton' in the folder or its "
        f"parent); pass --character FILE (DeepMimic's data/characters/{CHARACTER_NAME})"
    )


def import_deepmimic(
    src_dir: str | Path,
    out: str | Path,
    character: str | Path | None = None,
    captions: str | Path | None = None,
    cfg: ImportConfig | None = None,
) -> ImportSummary:
    """Import every DeepMimic motion file (``*.txt`` / ``*.json`` whose JSON has ``Frames``) under ``src_dir``,
    with captions from a CSV/TSV side file (:func:`read_captions`), for the skeleton of ``character``
    (default: :func:`find_character`).

    Files whose JSON has no ``Frames`` (the character file, other DeepMimic settings) are reported as
    skipped and not counted as clips in; a file that is not valid JSON is counted and reported as
    skipped. A clip named ``<clip>_mirror`` is the source's own mirror of ``<clip>``: when ``<clip>`` is
    imported too, it is not read but made from ``<clip>`` by ``mirror_features`` (with its own
    captions, or the original's mirrored; in the original's split), like HumanML3D's ``M`` clips; a
    mirror clip imported without its original gets no second mirror.
    """
    from robotmdm.robot.mocap.deepmimic import (
        deepmimic_keypoints,
        load_json,
        motion_from_json,
        parse_character,
        repeat_loop,
    )

    cfg = cfg or ImportConfig()
    src_dir = Path(src_dir)
    if not src_dir.is_dir():
        raise InputError(f"{src_dir}: DeepMimic motion folder not found")
    if captions is None:
        raise InputError("--captions: captions file not given (DeepMimic motion files carry no text)")
    caps = read_captions(captions)
    char_path = Path(character) if character is not None else find_character(src_dir)
    skeleton = parse_character(char_path)
    skip = {Path(captions).resolve()}
    files = sorted(
        f
        for f in src_dir.rglob("*")
        if f.suffix.lower() in (".txt", ".json") and f.is_file() and f.resolve() not in skip
    )
    if not files:
        raise InputError(f"{src_dir}: empty folder, no .txt or .json motion files")
    summary = ImportSummary(source=f"DeepMimic {src_dir}")
    names = _FileNames(files, src_dir)
    summary.skipped += names.unused_captions(caps, captions, ".txt")
    ids = {names.clip_id(f): f for f in files}
    keys = {f: names.caption_key(f, caps, captions) for f in files}
    not_motion = 0
    fps = cfg.retarget.fps

    def is_twin(f: Path) -> bool:
        """A ``_mirror`` file whose captioned original is in the folder."""
        cid = names.clip_id(f)
        orig = ids.get(cid[: -len(MIRROR_SUFFIX)]) if cid.endswith(MIRROR_SUFFIX) else None
        return orig is not None and keys[orig][0] is not None

    def read(f: Path, mirrored_source: bool) -> _Source | None:
        nonlocal not_motion
        key, problem = keys[f]
        try:
            data = load_json(f, "motion file")
        except InputError as err:
            summary.skipped.append(f"{err}, skipped")
            return None
        if not isinstance(data, dict) or "Frames" not in data:
            not_motion += 1
            what = "a character file (Skeleton)" if isinstance(data, dict) and "Skeleton" in data else "JSON"
            summary.skipped.append(f"{f}: not a motion file ({what} without 'Frames'), skipped")
            return None
        if problem:
            summary.skipped.append(problem)
            return None
        try:
            motion, cycles = motion_from_json(data, skeleton, f), 1
            if cfg.repeat_loops:
                motion, cycles = repeat_loop(motion, cfg.min_seconds)
            kp, kinfo = deepmimic_keypoints(motion, fps)
        except InputError as err:
            summary.skipped.append(f"{err}, skipped")
            return None
        summary.flagged += [f"{f}: {w}" for w in kinfo.get("warnings", [])]
        texts, split = caps[key]
        params = {k: kinfo[k] for k in ("mapping", "source_fps", "loop", "timing")}
        params["mirrored_source"] = mirrored_source
        params["loop_cycles"] = cycles
        clip_id = names.clip_id(f)
        s = _Source(clip_id, kp, [(0, len(kp), texts)], split or "train", str(f), params)
        if cfg.mirror and not mirrored_source:
            s.mirror_id = "M" + clip_id
            s.mirror_groups = [(0, len(kp), [mirror_caption(t) for t in texts])]
        return s

    by_id: dict[str, _Source] = {}
    twins = [f for f in files if is_twin(f)]
    twin_set = set(twins)
    rest = [f for f in files if f not in twin_set]
    for f in _tqdm(rest, desc="reading", unit="file", disable=not cfg.progress):
        s = read(f, names.clip_id(f).endswith(MIRROR_SUFFIX))
        if s is not None:
            by_id[s.clip_id] = s
    for f in twins:
        cid = names.clip_id(f)
        orig = by_id.get(cid[: -len(MIRROR_SUFFIX)])
        key, problem = keys[f]
        if orig is None:  # the original was skipped: the mirror is a clip of its own
            s = read(f, True)
            if s is not None:
                by_id[s.clip_id] = s
        elif key is not None or cfg.mirror:  # made from its original by mirror_features in _run
            texts = caps[key][0] if key is not None else [mirror_caption(t) for t in orig.groups[0][2]]
            orig.mirror_id, orig.mirror_groups = cid, [(0, len(orig.keypoints), texts)]
            orig.params["mirror_file"] = str(f)
        else:
            summary.skipped.append(problem)
    summary.clips_in = len(files) - not_motion
    sources = sorted(by_id.values(), key=lambda s: s.clip_id)
    info = {
        "source": "deepmimic",
        "src": str(src_dir),
        "captions": str(captions),
        "character": str(char_path),
    }
    return _run(sources, summary, "deepmimic", Path(out), cfg, info)
