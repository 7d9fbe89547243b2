"""HumanML3D reader.

Layout of a HumanML3D folder:
    new_joints/<id>.npy   (T, 22, 3) SMPL joint positions, y up, metres, 20 fps
    texts/<id>.txt        one caption a line: ``caption#tokens#start#end`` (seconds); a non-zero
                          start/end selects a sub-clip of the motion for that caption
    train.txt, val.txt, test.txt   one id a line
Mirrored clips are named ``M<id>``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.mocap.keypoints import KEYPOINTS, SMPL22_INDEX, check_finite, resample_keypoints, to_canonical

HUMANML3D_FPS = 20.0
SPLITS = ("train", "val", "test")


@dataclass
class Caption:
    text: str
    start_s: float = 0.0
    end_s: float = 0.0


@dataclass
class HumanML3DItem:
    clip_id: str
    joints_path: Path
    split: str | None
    captions: list[Caption] = field(default_factory=list)

    @property
    def mirrored(self) -> bool:
        return self.clip_id.startswith("M")


def read_texts(path: Path) -> list[Caption]:
    """Parse ``caption#tokens#start#end`` lines; a line without ranges has start = end = 0."""
    out = []
    for n, line in enumerate(path.read_text(errors="replace").splitlines()):
        if not line.strip():
            continue
        parts = line.strip().split("#")
        start = end = 0.0
        if len(parts) >= 4:
            try:
                start, end = float(parts[2] or 0), float(parts[3] or 0)
            except ValueError:
                raise InputError(f"{path}: line {n + 1}: start/end are not numbers") from None
        start = 0.0 if not np.isfinite(start) else start
        end = 0.0 if not np.isfinite(end) else end
        out.append(Caption(parts[0].strip(), start, end))
    return out


def scan_humanml3d(root: str | Path) -> tuple[list[HumanML3DItem], list[str]]:
    """List the clips of a HumanML3D folder. Returns (items, problems), one line per problem."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: HumanML3D folder not found")
    jdir = root / "new_joints"
    if not jdir.is_dir():
        raise InputError(f"{root}: no new_joints/ folder (HumanML3D layout expected)")
    split_of: dict[str, str] = {}
    for s in SPLITS:
        f = root / f"{s}.txt"
        if f.is_file():
            for line in f.read_text().split():
                split_of.setdefault(line.strip(), s)
    problems = []
    items = []
    files = sorted(jdir.glob("*.npy"))
    if not files:
        raise InputError(f"{jdir}: empty folder, no .npy motions")
    for p in files:
        cid = p.stem
        split = split_of.get(cid)
        if split is None and cid.startswith("M"):
            split = split_of.get(cid[1:])
        if split is None and split_of:
            problems.append(f"{p}: not listed in train/val/test.txt, skipped")
            continue
        tpath = root / "texts" / f"{cid}.txt"
        captions = read_texts(tpath) if tpath.is_file() else []
        if not captions:
            problems.append(f"{tpath}: no captions for {cid}, skipped")
            continue
        items.append(HumanML3DItem(cid, p, split or "train", captions))
    known = {p.stem for p in files}
    for s in SPLITS:
        f = root / f"{s}.txt"
        if f.is_file():
            for cid in f.read_text().split():
                if cid not in known:
                    problems.append(f"{f}: lists {cid} but {jdir / (cid + '.npy')} is missing")
    return items, problems


def load_joints(item: HumanML3DItem, fps_out: float) -> np.ndarray:
    """Canonical keypoints (T', K, 3) of a HumanML3D clip at ``fps_out``."""
    try:
        j = np.load(item.joints_path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise InputError(f"{item.joints_path}: not a readable .npy ({err})") from None
    if j.ndim != 3 or j.shape[1] < 22 or j.shape[2] != 3:
        raise InputError(f"{item.joints_path}: expected (T, 22, 3) joint positions, got {j.shape}")
    kp = j[:, [SMPL22_INDEX[k] for k in KEYPOINTS]].astype(np.float64)
    check_finite(kp, str(item.joints_path))
    kp, _ = to_canonical(kp, units="m", up="y", what=str(item.joints_path))
    return resample_keypoints(kp, HUMANML3D_FPS, fps_out)


def subclips(item: HumanML3DItem, n_frames: int, fps: float) -> list[tuple[int, int, list[str]]]:
    """Group captions by their (start, end) range: [(frame0, frame1, captions)], full clip first."""
    groups: dict[tuple[int, int], list[str]] = {}
    for c in item.captions:
        if c.start_s == 0.0 and c.end_s == 0.0:
            key = (0, n_frames)
        else:
            f0 = max(0, int(round(c.start_s * fps)))
            f1 = min(n_frames, int(round(c.end_s * fps))) if c.end_s > 0 else n_frames
            key = (f0, f1)
        groups.setdefault(key, []).append(c.text)
    return [(a, b, caps) for (a, b), caps in groups.items() if b > a]
