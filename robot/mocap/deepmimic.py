"""DeepMimic character and motion files (xbpeng/DeepMimic: data/characters/, data/motions/) and their FK.

Both are JSON text (a UTF-8 BOM is dropped). Lengths are metres, y is up; the humanoid3d character
faces +x (its foot boxes reach forward along +x, its knees bend backward for negative angles about z)
and its right side is +z (``right_hip`` is attached at z = +0.085 m), so x forward, y up, z right.

Character file: ``{"Skeleton": {"Joints": [...]}, "BodyDefs": [...], ...}``. Each joint has a ``Name``,
a ``Type`` (``none``: the root, first in the list; ``spherical``; ``revolute``; ``fixed``), a ``Parent``
(index into the list, -1 for the root, parents listed first) and ``AttachX/Y/Z``: the joint's origin in
its parent's frame [m]. Each body def has the ``Name`` of the joint whose frame carries it, a ``Shape``
(sphere, capsule, box), ``AttachX/Y/Z``: the shape's centre in that frame [m], and ``Param0/1/2``: its
full extents along the frame's x, y, z [m] (a sphere's diameter, a capsule's diameter and length).

Motion file: ``{"Loop": "wrap" | "none", "Frames": [frame, ...]}``, one frame =
``[dt, root position x y z, root rotation w x y z, then per joint after the root, in skeleton order:
spherical -> local rotation w x y z, revolute -> angle [rad] about the joint's z axis, fixed -> nothing]``.
``dt`` is the time from this frame to the next [s]; the last frame's dt ends the clip (DeepMimic
writes 0). Quaternions are Hamilton, (w, x, y, z), rotating vectors of the child frame into the parent
frame; they are normalised on reading.

Forward kinematics (world frames, batched over frames):
    R_0 = R(q_root),  x_0 = root position;
    R_j = R_p R_local,j,   x_j = x_p + R_p a_j   (p = parent of j, a_j its Attach offset),
with R_local = R(q) (spherical), R_z(theta) (revolute), I (fixed).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.rotations import quat_from_axis_angle, quat_mul, quat_rotate

JOINT_TYPES: dict[str, int] = {"none": 0, "spherical": 4, "revolute": 1, "fixed": 0}
"""Values per frame of each joint type (the root, type none, has its 3 + 4 root values instead)."""
ROOT_VALUES = 8
"""Frame values before the joints: dt, root position (3), root rotation (4)."""

DEEPMIMIC_MAPPING: dict[str, str] = {
    "pelvis": "root",
    "left_hip": "left_hip",
    "right_hip": "right_hip",
    "left_knee": "left_knee",
    "right_knee": "right_knee",
    "left_ankle": "left_ankle",
    "right_ankle": "right_ankle",
    "left_toe": "left_ankle",
    "right_toe": "right_ankle",
    "spine": "chest",
    "neck": "neck",
    "head": "neck",
    "left_shoulder": "left_shoulder",
    "right_shoulder": "right_shoulder",
    "left_elbow": "left_elbow",
    "right_elbow": "right_elbow",
    "left_wrist": "left_wrist",
    "right_wrist": "right_wrist",
}
"""DeepMimic humanoid3d joint whose frame carries each canonical keypoint. Every keypoint is that joint's
origin except the pelvis, the toes and the head, which are points of the joint's body: see
:data:`BODY_KEYPOINTS`."""

BODY_KEYPOINTS: dict[str, str] = {"pelvis": "centre", "left_toe": "toe", "right_toe": "toe", "head": "centre"}
"""Keypoints placed on a body of :data:`DEEPMIMIC_MAPPING`'s joint (``BodyDefs``), and where:
``toe`` = the front edge of the foot box at its sole, (c_x + s_x / 2, c_y - s_y / 2, c_z) for a box of
centre c and extents s in the ankle's frame; ``centre`` = the centre of the shape (the root body is the
pelvis sphere, the neck body the head sphere).

Why: humanoid3d has no toe or head joint, and its root joint sits at the height of the hip joints,
while the other sources' pelvis (CMU Hips, SMPL pelvis) and the robot's lie above the hips (the
robot's hips: 7 cm below the pelvis keypoint and 7 cm to the side). Retargeting keeps each segment's
direction (robot/mocap/retarget.py), so a pelvis at hip height would lift every hip, knee and ankle
target towards the pelvis (on humanoid3d_walk, during development: a larger keypoint error after
retargeting and the neck pitch held at its limit, which the centre of the pelvis sphere, 7 cm above the
root joint, avoids). The front of the sole gives the ankle -> toe direction of the
robot's own toe keypoint (DeepMimic 20.5 deg, the robot 21 deg below the foot's forward axis), so a
flat source foot is a flat robot foot. The head sphere's centre lies on the neck's y axis: the
neck -> head direction is the neck's."""


@dataclass
class DeepMimicBody:
    """One ``BodyDefs`` entry: a collision shape in its joint's frame."""

    shape: str
    """sphere, capsule or box."""
    centre: np.ndarray
    """Shape centre in the joint's frame [m], shape (3,)."""
    size: np.ndarray
    """Full extents along the joint frame's x, y, z [m] (Param0/1/2), shape (3,)."""
    rotated: bool
    """The shape is rotated in the joint's frame (non-zero AttachTheta)."""


@dataclass
class DeepMimicSkeleton:
    """The ``Skeleton`` of a DeepMimic character file."""

    names: list[str]
    """Joint names, parents first, shape (J,)."""
    types: list[str]
    """Joint types (none for the root, spherical, revolute, fixed), shape (J,)."""
    parents: np.ndarray
    """Parent joint index, -1 for the root, shape (J,), int."""
    offsets: np.ndarray
    """Joint origin in the parent's frame (AttachX/Y/Z) [m], shape (J, 3)."""
    path: Path
    bodies: dict[str, DeepMimicBody] = field(default_factory=dict)
    """BodyDefs by joint name."""

    @property
    def frame_width(self) -> int:
        """Values per motion frame: dt, root position and rotation, then the joints' values."""
        return ROOT_VALUES + sum(JOINT_TYPES[t] for t in self.types[1:])


@dataclass
class DeepMimicMotion:
    """A DeepMimic motion clip for a skeleton."""

    skeleton: DeepMimicSkeleton
    dt: np.ndarray
    """Per-frame duration to the next frame [s], shape (T,) (the last one is not used)."""
    root_pos: np.ndarray
    """Root position [m], y up, shape (T, 3)."""
    local_quat: np.ndarray
    """Unit local rotation of every joint (root: its world rotation; revolute: about z; fixed: identity),
    (w, x, y, z), shape (T, J, 4)."""
    loop: str
    """The file's ``Loop`` value (wrap, none, ...)."""
    path: Path

    @property
    def times(self) -> np.ndarray:
        """Frame times from the first frame [s], shape (T,): t_0 = 0, t_i = sum_{k < i} dt_k."""
        return np.concatenate([[0.0], np.cumsum(self.dt[:-1])])

    @property
    def fps(self) -> float:
        """Source frame rate: 1 / median dt [Hz]."""
        return float(1.0 / np.median(self.dt[:-1]))

    @property
    def constant_rate(self) -> bool:
        """Every dt (but the last) within 1e-4 of the median, relatively."""
        d = self.dt[:-1]
        return bool(np.all(np.abs(d - np.median(d)) <= 1e-4 * np.median(d)))


def load_json(path: str | Path, what: str) -> object:
    """The JSON content of a file; an unreadable file or bad JSON is one InputError naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found")
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")  # utf-8-sig: a UTF-8 BOM is dropped
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read {what} ({err})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise InputError(f"{path}: not a DeepMimic {what}: invalid JSON ({err})") from None


def _number(entry: dict, key: str, where: str, default: float | None = None) -> float:
    v = entry.get(key, default)
    if type(v) not in (int, float) or not np.isfinite(v):
        raise InputError(f"{where}: {key} must be a finite number, got {v!r}")
    return float(v)


def skeleton_from_json(data: object, path: str | Path) -> DeepMimicSkeleton:
    """The skeleton of a parsed character file; anything malformed is an InputError naming the file."""
    path = Path(path)
    sk = data.get("Skeleton") if isinstance(data, dict) else None
    joints = sk.get("Joints") if isinstance(sk, dict) else None
    if not isinstance(joints, list) or not joints:
        raise InputError(f"{path}: not a DeepMimic character file (no 'Skeleton' with a list of 'Joints')")
    names: list[str] = []
    types: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    for i, j in enumerate(joints):
        where = f"{path}: joint {i}"
        if not isinstance(j, dict):
            raise InputError(f"{where}: expected an object, got {type(j).__name__}")
        name, kind, parent = j.get("Name"), j.get("Type"), j.get("Parent")
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{where}: Name must be a non-empty string, got {name!r}")
        where = f"{path}: joint {i} ({name})"
        if name in names:
            raise InputError(f"{where}: the name is used twice")
        if "ID" in j and j["ID"] != i:
            raise InputError(f"{where}: ID {j['ID']!r} differs from its place in the list (joints in ID order)")
        if kind not in JOINT_TYPES:
            raise InputError(f"{where}: Type must be one of {', '.join(JOINT_TYPES)}, got {kind!r}")
        if type(parent) is not int:
            raise InputError(f"{where}: Parent must be an integer, got {parent!r}")
        if i == 0 and (parent != -1 or kind != "none"):
            raise InputError(f"{where}: the first joint must be the root (Parent -1, Type none)")
        if i > 0 and not 0 <= parent < i:
            raise InputError(f"{where}: Parent {parent} must name an earlier joint (0..{i - 1})")
        if i > 0 and kind == "none":
            raise InputError(f"{where}: only the root has Type none")
        if any(_number(j, f"AttachTheta{a}", where, 0.0) != 0.0 for a in "XYZ"):
            raise InputError(f"{where}: rotated joint frames (non-zero AttachTheta) are not supported")
        names.append(name)
        types.append(kind)
        parents.append(parent)
        offsets.append([_number(j, f"Attach{a}", where) for a in "XYZ"])
    bodies: dict[str, DeepMimicBody] = {}
    defs = data.get("BodyDefs", [])
    if not isinstance(defs, list):
        raise InputError(f"{path}: BodyDefs must be a list")
    for i, b in enumerate(defs):
        where = f"{path}: BodyDefs {i}"
        if not isinstance(b, dict) or not isinstance(b.get("Name"), str) or not isinstance(b.get("Shape"), str):
            raise InputError(f"{where}: expected an object with a Name and a Shape")
        where = f"{where} ({b['Name']})"
        theta = [_number(b, f"AttachTheta{a}", where, 0.0) for a in "XYZ"]
        bodies[b["Name"]] = DeepMimicBody(
            shape=b["Shape"],
            centre=np.array([_number(b, f"Attach{a}", where) for a in "XYZ"]),
            size=np.array([_number(b, f"Param{k}", where) for k in range(3)]),
            rotated=any(t != 0.0 for t in theta),
        )
    return DeepMimicSkeleton(names, types, np.array(parents, dtype=np.int64), np.array(offsets), path, bodies)


def parse_character(path: str | Path) -> DeepMimicSkeleton:
    """Read a DeepMimic character file (e.g. data/characters/humanoid3d.txt)."""
    return skeleton_from_json(load_json(path, "character file"), path)


def motion_from_json(data: object, skeleton: DeepMimicSkeleton, path: str | Path) -> DeepMimicMotion:
    """A parsed motion file for ``skeleton``: frame widths, numbers, timing and quaternions are checked; any
    problem is one InputError naming the file."""
    path = Path(path)
    frames = data.get("Frames") if isinstance(data, dict) else None
    if not isinstance(frames, list):
        raise InputError(f"{path}: not a DeepMimic motion file (no 'Frames' list)")
    if len(frames) < 2:
        raise InputError(f"{path}: a motion needs at least 2 frames, got {len(frames)}")
    width = skeleton.frame_width
    for k, f in enumerate(frames):
        if not isinstance(f, list) or len(f) != width:
            got = f"{len(f)} values" if isinstance(f, list) else type(f).__name__
            raise InputError(
                f"{path}: frame {k + 1} has {got}, expected {width} for {skeleton.path.name} "
                f"(dt, root position 3, root rotation 4, then {width - ROOT_VALUES} joint values)"
            )
        if not all(type(v) in (int, float) for v in f):
            raise InputError(f"{path}: frame {k + 1}: non-numeric values")
    a = np.array(frames, dtype=np.float64)
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        raise InputError(
            f"{path}: NaN or Inf values in {int(bad.sum())} of {len(a)} frames (first: {np.argmax(bad) + 1})"
        )
    dt = a[:, 0]
    if (dt[:-1] <= 0).any() or dt[-1] < 0:
        k = int(np.argmax(np.append(dt[:-1] <= 0, dt[-1] < 0)))
        raise InputError(f"{path}: frame {k + 1}: dt must be positive (the last may be 0), got {dt[k]:g}")
    t, nj = len(a), len(skeleton.names)
    quat = np.zeros((t, nj, 4))
    quat[..., 0] = 1.0
    quat[:, 0] = a[:, 4:8]
    col = ROOT_VALUES
    for j, kind in enumerate(skeleton.types[1:], start=1):
        if kind == "spherical":
            quat[:, j] = a[:, col : col + 4]
        elif kind == "revolute":
            quat[:, j] = quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), a[:, col])
        col += JOINT_TYPES[kind]
    norm = np.linalg.norm(quat, axis=-1)
    if (norm < 1e-6).any():
        k, j = np.argwhere(norm < 1e-6)[0]
        raise InputError(f"{path}: frame {k + 1}: zero quaternion for joint {skeleton.names[j]}")
    loop = data.get("Loop", "none")
    return DeepMimicMotion(skeleton, dt, a[:, 1:4].copy(), quat / norm[..., None], str(loop), path)


def repeat_loop(motion: DeepMimicMotion, min_seconds: float) -> tuple[DeepMimicMotion, int]:
    """A ``Loop: wrap`` clip repeated cycle after cycle until it lasts at least ``min_seconds`` [s]; (motion, cycles).

    The last frame closes the cycle (its dt ends the clip): cycle k (k = 0, 1, ...) after the first is frames
    1 .. T-1 again with the root moved on by k times the cycle's ground-plane displacement,
    p_i^(k) = p_i + k (p_{T-1} - p_0) with the height component (y) of the displacement zeroed; rotations repeat as
    they are. The heading is not turned per cycle: the source's pelvis yaw need not close over a cycle even on a
    straight walk (humanoid3d_walk's differs by several degrees between its first and last frame while the root
    moves straight along x), so a clip that really turns per cycle keeps that jump once per seam, as does a pose
    whose last frame differs from its first (the projection's smoothing then acts on it). A clip that does not loop
    or is long enough is returned as it is, with 1 cycle."""
    duration = float(motion.dt[:-1].sum())
    if motion.loop != "wrap" or duration <= 0 or duration >= min_seconds or len(motion.dt) < 3:
        return motion, 1
    cycles = int(np.ceil(min_seconds / duration))
    shift = motion.root_pos[-1] - motion.root_pos[0]
    shift[1] = 0.0  # ground plane only (y is up)
    pos = [motion.root_pos] + [motion.root_pos[1:] + k * shift for k in range(1, cycles)]
    quat = [motion.local_quat] + [motion.local_quat[1:]] * (cycles - 1)
    dt = np.append(np.tile(motion.dt[:-1], cycles), 0.0)  # frame n lasts dt_(n mod (T - 1)); the last ends the clip
    out = DeepMimicMotion(motion.skeleton, dt, np.concatenate(pos), np.concatenate(quat), motion.loop, motion.path)
    return out, cycles


def parse_motion(path: str | Path, skeleton: DeepMimicSkeleton) -> DeepMimicMotion:
    """Read a DeepMimic motion file (e.g. data/motions/humanoid3d_walk.txt) for ``skeleton``."""
    return motion_from_json(load_json(path, "motion file"), skeleton, path)


def deepmimic_joint_frames(motion: DeepMimicMotion) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions [m] (T, J, 3) and rotations (w, x, y, z) (T, J, 4), y up (module docstring)."""
    sk = motion.skeleton
    t, nj = motion.local_quat.shape[:2]
    pos = np.zeros((t, nj, 3))
    rot = np.zeros((t, nj, 4))
    pos[:, 0] = motion.root_pos
    rot[:, 0] = motion.local_quat[:, 0]
    for j in range(1, nj):
        p = sk.parents[j]
        # x_j = x_p + R_p a_j;  R_j = R_p R_local,j
        pos[:, j] = pos[:, p] + quat_rotate(rot[:, p], np.broadcast_to(sk.offsets[j], (t, 3)))
        rot[:, j] = quat_mul(rot[:, p], motion.local_quat[:, j])
    return pos, rot


def deepmimic_forward_kinematics(motion: DeepMimicMotion) -> np.ndarray:
    """World joint positions [m], y up, shape (T, J, 3)."""
    return deepmimic_joint_frames(motion)[0]


def keypoint_offsets(skeleton: DeepMimicSkeleton) -> np.ndarray:
    """Each canonical keypoint's point in the frame of its :data:`DEEPMIMIC_MAPPING` joint [m], (K, 3).

    Zero (the joint's origin) but for :data:`BODY_KEYPOINTS`, read off the character's BodyDefs. For
    humanoid3d: pelvis = (0, 0.07, 0) from the root (the centre of the root sphere), toe = (0.1335,
    -0.05, 0) from the ankle (the foot box, centre (0.045, -0.0225, 0) and extents (0.177, 0.055, 0.09):
    its front edge, at the sole), head = (0, 0.175, 0) from the neck (the centre of the head sphere).
    """
    from robotmdm.robot.mocap.keypoints import KEYPOINTS

    out = np.zeros((len(KEYPOINTS), 3))
    for k, name in enumerate(KEYPOINTS):
        where = BODY_KEYPOINTS.get(name)
        if where is None:
            continue
        joint = DEEPMIMIC_MAPPING[name]
        body = skeleton.bodies.get(joint)
        if body is None:
            raise InputError(f"{skeleton.path}: no BodyDefs entry for {joint!r}: cannot place the {name} keypoint")
        if body.rotated:
            raise InputError(f"{skeleton.path}: the {joint} body is rotated (AttachTheta): cannot place {name}")
        if where == "toe":
            if body.shape != "box":
                raise InputError(f"{skeleton.path}: the {joint} body is a {body.shape}, expected a foot box for {name}")
            out[k] = body.centre + np.array([0.5, -0.5, 0.0]) * body.size
        else:
            out[k] = body.centre
    return out


def deepmimic_keypoints(motion: DeepMimicMotion, fps_out: float | None = None) -> tuple[np.ndarray, dict]:
    """Canonical keypoints of a DeepMimic motion: (T', K, 3) metres, z up, resampled to ``fps_out``.

    The steps of :func:`robotmdm.robot.mocap.bvh.bvh_keypoints`: FK, finite check, to z up (units are
    metres; y up -> z up is the cyclic permutation (x, y, z) -> (z, x, y), a proper rotation, so the
    character's left stays the performer's left), plausibility, resampling. The clip's time is the
    cumulative dt: a constant dt resamples like a BVH clip at 1 / dt, a varying one on the frame times.
    The pelvis, the toes and the head are points of the root, foot and head bodies (:data:`BODY_KEYPOINTS`
    says which and why, :func:`keypoint_offsets` where).

    Returns the keypoints and an info dict (mapping, units, up rotation, source fps and frame count,
    loop, timing, warnings).
    """
    from robotmdm.robot.mocap.keypoints import (
        check_finite,
        check_plausible,
        resample_keypoints,
        resample_keypoints_at,
        resolve_mapping,
        to_canonical,
    )
    from robotmdm.robot.motion import MOTION_FPS

    what = str(motion.path)
    idx, _ = resolve_mapping(motion.skeleton.names, DEEPMIMIC_MAPPING, str(motion.skeleton.path))
    pos, rot = deepmimic_joint_frames(motion)
    off = keypoint_offsets(motion.skeleton)
    kp = pos[:, idx] + quat_rotate(rot[:, idx], np.broadcast_to(off, (len(pos), *off.shape)))
    check_finite(kp, what)
    kp, info = to_canonical(kp, 1.0, "y", what)
    # A varying dt makes this per-frame speed an estimate (1 / median dt); the refusal threshold is 30 m/s.
    info["warnings"] = check_plausible(kp, what, motion.fps, axes_known=True)
    fps_out = MOTION_FPS if fps_out is None else fps_out
    if motion.constant_rate:
        kp = resample_keypoints(kp, motion.fps, fps_out)
    else:
        kp = resample_keypoints_at(kp, motion.times, fps_out)
    info.update(
        mapping="deepmimic",
        source_fps=motion.fps,
        source_frames=int(len(motion.dt)),
        loop=motion.loop,
        timing="constant" if motion.constant_rate else "varying",
    )
    return kp, info


def write_deepmimic_motion(path: str | Path, frames: np.ndarray, loop: str = "wrap") -> Path:
    """Write a DeepMimic motion file of (T, width) frame values (used by tests and benches)."""
    path = Path(path)
    rows = ",\n".join("[" + ", ".join(json.dumps(float(v)) for v in row) + "]" for row in np.asarray(frames))
    path.write_text(f'{{\n"Loop": "{loop}",\n"Frames":\n[\n{rows}\n]\n}}\n')
    return path
