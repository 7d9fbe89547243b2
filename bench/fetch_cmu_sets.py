"""Build the two real-mocap sets of issue #17 (scope 2) from a snapshot of the GitHub repository
DragonForgedTheArtist/IClone-CMU-Mocap: CMU Graphics Lab motion capture (mocap.cs.cmu.edu; "free
for all uses"), converted from the AMC files and re-exported from iClone on its CC_Base rig.

    python bench/fetch_cmu_sets.py --git /work/.mirror/DragonForgedTheArtist+IClone-CMU-Mocap/repo --out runs/cmu_sets
    python cli.py dataset import-bvh runs/cmu_sets/train/bvh --captions runs/cmu_sets/train/caps.tsv \
        --mapping runs/cmu_sets/cc_base_mapping.json --out runs/cmu_sets/train/dataset --quiet
    (the same for heldout/)

The snapshot is read with ``git show`` (a bare mirror has no work tree). Only the clips listed
below are written: everyday motion a small biped could follow (walks, slow and brisk walks,
walking while dribbling, standing arm motion); no dance, climbing, running, jumps or ground work.
Subject 131 (the shared clips of ../shared/data, the target set) is not in the repository, and
the two sets are disjoint by subject. Files the snapshot lacks (large files kept out of it) are
reported and left out. The iClone re-exports whose first frame is the T-pose that the
repository's fix script prepends (the root jumps by metres to the first captured frame) lose that
frame; nothing else in a file is changed. Writes BVH files, a captions TSV (``file, caption,
split``; every clip in split ``train``, the split ``train-policy --extra-motions`` reads) per set,
the joint mapping of the CC_Base rig for ``import-bvh --mapping``, and ``sets.json``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from robotmdm.robot.errors import run_reporting_user_errors

COMMIT = "79529f962ade3274163af53cd92179cee2ed9407"
"""The snapshot the lists below were chosen from (its newest commit on 2026-12-18)."""

# CMU subject -> (trial, caption): the CMU database's own motion descriptions, made into sentences.
TRAIN: dict[int, list[tuple[str, str]]] = {
    3: [("03_01", "a person walks on uneven ground"), ("03_02", "a person walks on uneven ground")],
    # 06_08 and 06_09 (sideways dribble) are left out: the body leans 37 deg over the ball
    # (median pelvis->head tilt; import-bvh flags them), a posture the robot cannot hold.
    # 06_13 (fast dribble through the legs) and 06_14/15 (shots: jumps) are not everyday motion.
    6: [
        ("06_01", "a person walks forward"),
        ("06_02", "a person walks forward dribbling a ball"),
        ("06_03", "a person walks forward dribbling a ball"),
        ("06_04", "a person walks forward dribbling a ball"),
        ("06_05", "a person walks forward dribbling a ball"),
        ("06_06", "a person walks backward dribbling a ball"),
        ("06_07", "a person walks backward dribbling a ball"),
        ("06_10", "a person walks forward dribbling a ball and turns left"),
        ("06_11", "a person walks forward dribbling a ball and turns right"),
        ("06_12", "a person walks forward dribbling a ball and turns right"),
    ],
    7: [
        ("07_01", "a person walks forward"),
        ("07_02", "a person walks forward"),
        ("07_03", "a person walks forward"),
        ("07_04", "a person walks forward slowly"),
        ("07_05", "a person walks forward slowly"),
        ("07_06", "a person walks forward"),
        ("07_07", "a person walks forward"),
        ("07_08", "a person walks forward"),
        ("07_09", "a person walks forward"),
        ("07_10", "a person walks forward"),
        ("07_11", "a person walks forward"),
        ("07_12", "a person walks forward briskly"),
    ],
}
HELDOUT: dict[int, list[tuple[str, str]]] = {
    2: [
        ("02_01", "a person walks forward"),
        ("02_02", "a person walks forward"),
        ("02_05", "a person punches and strikes"),
        ("02_06", "a person bends over, scoops something up, rises and lifts an arm"),
        ("02_07", "a person fights with a sword"),
        ("02_08", "a person fights with a sword"),
        ("02_09", "a person fights with a sword"),
        ("02_10", "a person washes themselves"),
    ],
    5: [("05_01", "a person walks forward")],
}

CC_BASE_MAPPING = {
    "pelvis": "CC_Base_Waist",
    "left_hip": "CC_Base_L_Thigh",
    "right_hip": "CC_Base_R_Thigh",
    "left_knee": "CC_Base_L_Calf",
    "right_knee": "CC_Base_R_Calf",
    "left_ankle": "CC_Base_L_Foot",
    "right_ankle": "CC_Base_R_Foot",
    "left_toe": "CC_Base_L_ToeBase",
    "right_toe": "CC_Base_R_ToeBase",
    "spine": "CC_Base_Spine02",
    "neck": "CC_Base_NeckTwist01",
    "head": "CC_Base_Head",
    "left_shoulder": "CC_Base_L_Upperarm",
    "right_shoulder": "CC_Base_R_Upperarm",
    "left_elbow": "CC_Base_L_Forearm",
    "right_elbow": "CC_Base_R_Forearm",
    "left_wrist": "CC_Base_L_Hand",
    "right_wrist": "CC_Base_R_Hand",
}
"""Canonical keypoints on the iClone CC_Base rig (cm, y up). The retargeter places the hips at the
robot's pelvis-hip length along the source's pelvis->hip direction, so the pelvis keypoint must sit
above the hip joints as the CMU rig's Hips does (12 % of the leg): CC_Base_Waist (10 cm of a 97-cm
leg). CC_Base_Hip, 2 cm above them, put the hip targets level with the pelvis and crouched every
clip (root 0.47 m instead of 0.50 m; keypoint error 2.1 cm against 1.1 cm on the training set).
The spine keypoint is Spine02, the chest (with Spine01 the root leans forward by 20-30 deg)."""

TPOSE_JUMP_CM = 50.0
"""A first frame whose root position is farther than this from the second frame's [cm] is the
prepended T-pose (captured frames move the root by under 6 cm at 60 fps)."""


def _git(git_dir: str, *args: str) -> bytes:
    return subprocess.run(["git", "--git-dir", git_dir, *args], check=True, capture_output=True).stdout


def _drop_tpose(text: str) -> tuple[str, bool]:
    """The BVH text without its first frame when that frame is the prepended T-pose."""
    lines = text.splitlines()
    m = next(i for i, line in enumerate(lines) if line.strip().upper() == "MOTION")
    f0 = m + 3  # MOTION, Frames:, Frame Time:, then one line per frame
    a, b = lines[f0].split(), lines[f0 + 1].split()
    # Both root variants (RL_BoneRoot, CC_Base_Hip) start with Xposition Yposition Zposition.
    jump = sum((float(x) - float(y)) ** 2 for x, y in zip(a[:3], b[:3])) ** 0.5
    if jump <= TPOSE_JUMP_CM:
        return text, False
    frames = len(lines) - f0 - 1
    lines = lines[:f0] + lines[f0 + 1 :]
    lines[m + 1] = f"Frames: {frames}"
    return "\n".join(lines) + "\n", True


def build(git_dir: str, out: Path, commit: str) -> dict:
    from robotmdm.robot.fileio import atomic_write_bytes

    present = set(_git(git_dir, "ls-tree", "-r", "--name-only", commit).decode().split("\n"))
    report: dict = {"repository": "DragonForgedTheArtist/IClone-CMU-Mocap", "commit": commit, "sets": {}}
    out.mkdir(parents=True, exist_ok=True)
    mapping = {"mapping": CC_BASE_MAPPING, "units": "cm", "up_axis": "y"}
    atomic_write_bytes(out / "cc_base_mapping.json", json.dumps(mapping, indent=1).encode())
    for name, table in (("train", TRAIN), ("heldout", HELDOUT)):
        bvh_dir = out / name / "bvh"
        bvh_dir.mkdir(parents=True, exist_ok=True)
        rows, missing, tposed, seconds, by_subject = [], [], [], 0.0, {}
        for subject, clips in table.items():
            by_subject[subject] = 0
            for trial, caption in clips:
                s, t = trial.split("_")
                rel = f"All_BVH/subjects/{int(s):03d}/{int(s):03d}_{t}.bvh"
                if rel not in present:
                    missing.append(trial)
                    continue
                try:
                    text = _git(git_dir, "show", f"{commit}:{rel}").decode("utf-8", errors="replace")
                except subprocess.CalledProcessError:
                    missing.append(trial)
                    continue
                text, dropped = _drop_tpose(text)
                if dropped:
                    tposed.append(trial)
                head = text[: text.upper().index("MOTION") + 200].splitlines()
                n = int(next(x for x in head if x.startswith("Frames:")).split()[1])
                dt = float(next(x for x in head if x.startswith("Frame Time:")).split()[2])
                seconds += n * dt
                atomic_write_bytes(bvh_dir / f"{trial}.bvh", text.encode())
                rows.append(f"{trial}\t{caption}\ttrain")
                by_subject[subject] += 1
        atomic_write_bytes(out / name / "caps.tsv", ("file\tcaption\tsplit\n" + "\n".join(rows) + "\n").encode())
        report["sets"][name] = {
            "subjects": sorted(table),
            "clips": len(rows),
            "clips_by_subject": by_subject,
            "seconds": round(seconds, 1),
            "missing_in_snapshot": missing,
            "tpose_frame_dropped": tposed,
        }
    atomic_write_bytes(out / "sets.json", json.dumps(report, indent=1).encode())
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--git", required=True, help="git directory of the fetched snapshot (bare, no work tree)")
    ap.add_argument("--out", required=True, help="output folder (train/, heldout/, cc_base_mapping.json)")
    ap.add_argument("--commit", default=COMMIT, help="commit to read (default: the one the lists were chosen from)")
    a = ap.parse_args(argv)
    if not Path(a.git).is_dir():
        print(f"error: {a.git}: git directory not found", file=sys.stderr)
        return 2
    try:
        report = build(a.git, Path(a.out), a.commit)
    except subprocess.CalledProcessError as err:
        print(f"error: {a.git}: git failed ({err.stderr.decode(errors='replace').strip()})", file=sys.stderr)
        return 2
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "fetch_cmu_sets"))
