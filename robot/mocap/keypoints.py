"""Canonical keypoints shared by every mocap source, and joint-name mappings onto them.

Every reader turns its skeleton into ``(T, K, 3)`` positions of the :data:`KEYPOINTS` below, in
metres, z up, at :data:`robotmdm.robot.motion.MOTION_FPS`. The character's left is the left of the
performer (a reader must not mirror).

Mappings name, for each canonical keypoint, the source joint whose position it takes. Built in:
the CMU 31-joint skeleton (the cgspeed BVH conversion), a Mixamo-like skeleton (``mixamorig:``
prefixes stripped) and the SMPL 22-joint order of HumanML3D. A user mapping is a JSON file
``{"pelvis": "Hips", "left_hip": "LeftUpLeg", ...}`` or ``{"mapping": {...}, "units": "cm",
"up_axis": "y"}``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError

KEYPOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_toe",
    "right_toe",
    "spine",
    "neck",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
"""Canonical keypoint names, in the order of the keypoint axis of every (T, K, 3) array."""
KP = {name: i for i, name in enumerate(KEYPOINTS)}

KEYPOINT_PARENT: dict[str, str | None] = {
    "pelvis": None,
    "left_hip": "pelvis",
    "right_hip": "pelvis",
    "left_knee": "left_hip",
    "right_knee": "right_hip",
    "left_ankle": "left_knee",
    "right_ankle": "right_knee",
    "left_toe": "left_ankle",
    "right_toe": "right_ankle",
    "spine": "pelvis",
    "neck": "spine",
    "head": "neck",
    "left_shoulder": "neck",
    "right_shoulder": "neck",
    "left_elbow": "left_shoulder",
    "right_elbow": "right_shoulder",
    "left_wrist": "left_elbow",
    "right_wrist": "right_elbow",
}
"""Tree used to rescale a source skeleton: each keypoint hangs from its parent (parents first)."""

ROBOT_KEYPOINTS: dict[str, tuple[str, tuple[float, float, float]]] = {
    "pelvis": ("torso", (0.0, 0.0, 0.0)),
    "left_hip": ("left_thigh", (0.0, 0.0, 0.0)),
    "right_hip": ("right_thigh", (0.0, 0.0, 0.0)),
    "left_knee": ("left_shank", (0.0, 0.0, 0.0)),
    "right_knee": ("right_shank", (0.0, 0.0, 0.0)),
    "left_ankle": ("left_foot", (0.0, 0.0, 0.0)),
    "right_ankle": ("right_foot", (0.0, 0.0, 0.0)),
    "left_toe": ("left_foot", (0.09, 0.0, -0.035)),
    "right_toe": ("right_foot", (0.09, 0.0, -0.035)),
    "spine": ("torso", (0.0, 0.0, 0.12)),
    "neck": ("neck", (0.0, 0.0, 0.0)),
    "head": ("head", (0.0, 0.0, 0.01)),
    "left_shoulder": ("left_upper_arm", (0.0, 0.0, 0.0)),
    "right_shoulder": ("right_upper_arm", (0.0, 0.0, 0.0)),
    "left_elbow": ("left_forearm", (0.0, 0.0, 0.0)),
    "right_elbow": ("right_forearm", (0.0, 0.0, 0.0)),
    "left_wrist": ("left_forearm", (0.0, 0.0, -0.13)),
    "right_wrist": ("right_forearm", (0.0, 0.0, -0.13)),
}
"""Where each canonical keypoint sits on the robot: (body name, offset in the body frame [m])."""

CMU_MAPPING: dict[str, str] = {
    "pelvis": "Hips",
    "left_hip": "LeftHip",
    "right_hip": "RightHip",
    "left_knee": "LeftKnee",
    "right_knee": "RightKnee",
    "left_ankle": "LeftAnkle",
    "right_ankle": "RightAnkle",
    "left_toe": "LeftToe",
    "right_toe": "RightToe",
    "spine": "Chest",
    "neck": "Neck",
    "head": "Head",
    "left_shoulder": "LeftShoulder",
    "right_shoulder": "RightShoulder",
    "left_elbow": "LeftElbow",
    "right_elbow": "RightElbow",
    "left_wrist": "LeftWrist",
    "right_wrist": "RightWrist",
}
"""CMU 31-joint skeleton (cgspeed BVH conversion: Hips, LHipJoint, LeftHip, ..., RThumb)."""

MIXAMO_MAPPING: dict[str, str] = {
    "pelvis": "Hips",
    "left_hip": "LeftUpLeg",
    "right_hip": "RightUpLeg",
    "left_knee": "LeftLeg",
    "right_knee": "RightLeg",
    "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot",
    "left_toe": "LeftToeBase",
    "right_toe": "RightToeBase",
    "spine": "Spine1",
    "neck": "Neck",
    "head": "Head",
    "left_shoulder": "LeftArm",
    "right_shoulder": "RightArm",
    "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm",
    "left_wrist": "LeftHand",
    "right_wrist": "RightHand",
}
"""Mixamo-like skeleton (``mixamorig:`` or other ``prefix:`` namespaces are ignored)."""

BUILTIN_MAPPINGS: dict[str, dict[str, str]] = {"cmu": CMU_MAPPING, "mixamo": MIXAMO_MAPPING}

SMPL22_INDEX: dict[str, int] = {
    "pelvis": 0,
    "left_hip": 1,
    "right_hip": 2,
    "left_knee": 4,
    "right_knee": 5,
    "left_ankle": 7,
    "right_ankle": 8,
    "left_toe": 10,
    "right_toe": 11,
    "spine": 6,
    "neck": 12,
    "head": 15,
    "left_shoulder": 16,
    "right_shoulder": 17,
    "left_elbow": 18,
    "right_elbow": 19,
    "left_wrist": 20,
    "right_wrist": 21,
}
"""SMPL joint index of each keypoint in HumanML3D's ``new_joints`` (22 joints)."""


def normalize_joint_name(name: str) -> str:
    """Case-insensitive name without a ``namespace:`` prefix (``mixamorig:LeftArm`` -> ``leftarm``)."""
    return name.rsplit(":", 1)[-1].strip().lower()


def load_mapping(path: str | Path) -> tuple[dict[str, str], dict]:
    """Read a user JSON mapping. Returns (mapping canonical -> joint name, options such as units)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: mapping file not found")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: mapping is not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: mapping must be a JSON object")
    options = {k: data[k] for k in ("units", "up_axis") if k in data}
    mapping = data.get("mapping", {k: v for k, v in data.items() if k not in ("units", "up_axis")})
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise InputError(f"{path}: mapping must map keypoint names to joint names (strings)")
    unknown = sorted(set(mapping) - set(KEYPOINTS))
    if unknown:
        raise InputError(f"{path}: unknown keypoints {', '.join(unknown)}; known: {', '.join(KEYPOINTS)}")
    missing = [k for k in KEYPOINTS if k not in mapping]
    if missing:
        raise InputError(f"{path}: mapping lacks keypoints {', '.join(missing)}")
    return dict(mapping), options


def resolve_mapping(joint_names: list[str], mapping: dict[str, str] | None, what: str) -> tuple[list[int], str]:
    """Index of the source joint of each canonical keypoint, and the mapping's name.

    With ``mapping`` None the built-in mappings are tried in turn; names match case-insensitively
    without namespace prefixes.
    """
    lookup = {}
    for i, n in enumerate(joint_names):
        lookup.setdefault(normalize_joint_name(n), i)
    candidates = [("user", mapping)] if mapping is not None else list(BUILTIN_MAPPINGS.items())
    best_missing: list[str] = []
    for name, m in candidates:
        missing = [f"{k}={m[k]}" for k in KEYPOINTS if normalize_joint_name(m[k]) not in lookup]
        if not missing:
            return [lookup[normalize_joint_name(m[k])] for k in KEYPOINTS], name
        if not best_missing or len(missing) < len(best_missing):
            best_missing = missing
    shown = ", ".join(joint_names[:12]) + (", ..." if len(joint_names) > 12 else "")
    hint = "" if mapping is not None else " (no built-in CMU/Mixamo mapping fits; pass --mapping FILE)"
    raise InputError(f"{what}: unknown joint names{hint}: missing {', '.join(best_missing[:6])}; joints: {shown}")


UNIT_SCALES: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.056}
"""Length units [m per unit]; ``cmu`` is the CMU database's own unit (its FAQ: about 0.056 m)."""


def leg_length(kp: np.ndarray) -> float:
    """Median hip-knee-ankle length over frames and both legs, in the array's units."""
    total = []
    for side in ("left", "right"):
        h, k, a = (kp[:, KP[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        total.append(np.linalg.norm(h - k, axis=-1) + np.linalg.norm(k - a, axis=-1))
    return float(np.median(np.concatenate(total)))


def unit_scale(units: str | float | None, kp: np.ndarray, what: str) -> float:
    """Metres per source unit: explicit, or 'auto' = the unit making the leg closest to 0.85 m."""
    if units is None or units == "auto":
        leg = leg_length(kp)
        if not np.isfinite(leg) or leg <= 0:
            raise InputError(f"{what}: cannot infer units, degenerate legs")
        return min(UNIT_SCALES.values(), key=lambda s: abs(np.log(leg * s / 0.85)))
    if isinstance(units, int | float):
        return float(units)
    if units not in UNIT_SCALES:
        try:
            return float(units)
        except ValueError:
            raise InputError(f"{what}: unknown units {units!r}; use {', '.join(UNIT_SCALES)} or a number") from None
    return UNIT_SCALES[units]


def up_rotation(up: str | None, kp: np.ndarray, what: str) -> np.ndarray:
    """Proper rotation (3, 3) taking the source's up axis to +z ('auto': pelvis -> head direction)."""
    if up is None or up == "auto":
        d = np.nanmean(kp[:, KP["head"]] - kp[:, KP["pelvis"]], axis=0)
        if not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise InputError(f"{what}: cannot infer the up axis")
        axis = int(np.argmax(np.abs(d)))
        sign = float(np.sign(d[axis]))
    else:
        s = up.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in ("x", "y", "z"):
            raise InputError(f"{what}: up axis must be x, y or z (optionally signed), got {up!r}")
        axis = "xyz".index(s)
    # Cyclic permutations are proper rotations: y up -> (x, y, z) becomes (z, x, y).
    perm = {2: [0, 1, 2], 1: [2, 0, 1], 0: [1, 2, 0]}[axis]
    r = np.zeros((3, 3))
    for new, old in enumerate(perm):
        r[new, old] = 1.0
    if sign < 0:  # a half turn about the new x axis flips up
        r = np.diag([1.0, -1.0, -1.0]) @ r
    return r


def to_canonical(
    kp: np.ndarray, units: str | float | None = "auto", up: str | None = "auto", what: str = "motion"
) -> tuple[np.ndarray, dict]:
    """Source keypoints (T, K, 3) in any units and up axis -> metres, z up. Returns (kp, info)."""
    scale = unit_scale(units, kp, what)
    rot = up_rotation(up, kp, what)
    out = np.einsum("ij,tkj->tki", rot, kp) * scale
    return out, {"metres_per_unit": scale, "up_rotation": rot.tolist()}


def check_finite(kp: np.ndarray, what: str) -> None:
    if kp.ndim != 3 or kp.shape[1:] != (len(KEYPOINTS), 3):
        raise InputError(f"{what}: expected keypoints (T, {len(KEYPOINTS)}, 3), got {kp.shape}")
    bad = ~np.isfinite(kp).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{what}: NaN or Inf positions in {int(bad.sum())} of {len(kp)} frames")


def resample_keypoints(kp: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling of (T, K, 3) positions to a new frame rate, keeping the duration."""
    t = kp.shape[0]
    if t < 2 or abs(fps_in - fps_out) < 1e-9:
        return np.array(kp, dtype=np.float64, copy=True)
    return resample_keypoints_at(kp, np.arange(t) / fps_in, fps_out)  # frame i at i / fps_in


def resample_keypoints_at(kp: np.ndarray, times: np.ndarray, fps_out: float) -> np.ndarray:
    """Linear resampling of (T, K, 3) positions at increasing frame times (T,) [s] to a constant rate from
    the first frame to the last: frame i of the output lies at times[0] + i / fps_out."""
    t = kp.shape[0]
    if t < 2:
        return np.array(kp, dtype=np.float64, copy=True)
    span = float(times[-1] - times[0])
    t_out = times[0] + np.arange(int(np.floor(span * fps_out + 1e-9)) + 1) / fps_out
    # Interval [times[i0], times[i0 + 1]] holding each output time; w its fraction along it.
    i0 = np.clip(np.searchsorted(times, t_out, side="right") - 1, 0, t - 2)
    w = ((t_out - times[i0]) / (times[i0 + 1] - times[i0]))[:, None, None]
    return kp[i0] * (1.0 - w) + kp[i0 + 1] * w


MAX_POSITION_M = 1000.0
"""Keypoints farther than this from the origin [m] are absurd (a corrupt frame, wrong units)."""
MAX_SPEED_M_S = 30.0
"""A pelvis faster than this between two frames [m/s] is a teleport (a corrupt frame)."""
UP_REFUSE_DEG = 60.0
"""Refuse a clip whose pelvis->head direction is farther than this from vertical in most frames."""
UP_WARN_DEG = 35.0
"""Flag (keep, with a warning) a clip whose median pelvis->head tilt from vertical exceeds this."""


def check_plausible(kp: np.ndarray, what: str, fps: float, axes_known: bool = False) -> list[str]:
    """Refuse (InputError) canonical keypoints (T, K, 3) [m, z up] that cannot be a person standing
    on the ground: absurd positions, teleporting frames, a body lying along the ground in most
    frames (the up axis is wrong). Returns warnings for suspicious but kept clips.

    ``axes_known``: the format fixes units and up axis (DeepMimic): the messages do not suggest
    --units / --up-axis, a body lying down is the motion itself."""
    units = "" if axes_known else " or wrong --units"
    far = np.abs(kp).max(axis=(1, 2))
    if (far > MAX_POSITION_M).any():
        k = int(np.argmax(far > MAX_POSITION_M))
        raise InputError(
            f"{what}: absurd positions ({far[k]:.3g} m from the origin at frame {k + 1}; more than "
            f"{MAX_POSITION_M:g} m): corrupt data{units}"
        )
    warnings: list[str] = []
    if kp.shape[0] > 1:
        speed = np.linalg.norm(np.diff(kp[:, KP["pelvis"]], axis=0), axis=-1) * fps
        if (speed > MAX_SPEED_M_S).any():
            k = int(np.argmax(speed > MAX_SPEED_M_S))
            raise InputError(
                f"{what}: the pelvis jumps {speed[k] / fps:.3g} m between frames {k + 1} and {k + 2} "
                f"({speed[k]:.3g} m/s; more than {MAX_SPEED_M_S:g} m/s): corrupt frames{units}"
            )
    d = kp[:, KP["head"]] - kp[:, KP["pelvis"]]
    n = np.linalg.norm(d, axis=-1)
    tilt = np.degrees(np.arccos(np.clip(d[:, 2] / np.maximum(n, 1e-12), -1.0, 1.0)))
    med = float(np.median(tilt))
    if med > UP_REFUSE_DEG:
        if axes_known:
            raise InputError(
                f"{what}: the body lies down: the pelvis->head direction is {med:.0f} deg from vertical in half "
                f"the frames (more than {UP_REFUSE_DEG:g}; the robot would lie down)"
            )
        raise InputError(
            f"{what}: implausible up axis: the pelvis->head direction is {med:.0f} deg from vertical in "
            f"half the frames (the robot would lie down); pass --up-axis x, y or z (optionally signed)"
        )
    if med > UP_WARN_DEG:
        why = "(a bent-over or lying motion)" if axes_known else "(is the up axis right?)"
        warnings.append(f"median pelvis->head tilt {med:.0f} deg from vertical {why}")
    return warnings
