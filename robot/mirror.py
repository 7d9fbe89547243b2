"""Left/right mirroring of motion features (the paper's data augmentation).

Mirroring is the reflection M = diag(1, -1, 1) through the robot's sagittal (x-z) plane. Vectors
map as v -> M v; rotations (axial vectors) as w -> det(M) M w = (-w_x, w_y, -w_z). Per column:
    root height: unchanged;  heading-frame velocity (v_x, v_y) -> (v_x, -v_y);
    yaw rate -> -yaw rate;   root rotation vector (r_x, r_y, r_z) -> (-r_x, r_y, -r_z);
    joint j -> s_j * q_{m(j)}, m(j) the mirror partner (left_* <-> right_*, itself for central
    joints) and s_j = (-M a_j) . a_{m(j)} from the joints' world axes a at the rest pose:
    +1 for pitch axes (y), -1 for roll (x) and yaw (z) axes.
"""

from __future__ import annotations

import functools

import numpy as np

from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, ROOT_ROT, ROOT_VEL_XY, ROOT_YAW_RATE

_M = np.diag([1.0, -1.0, 1.0])


def _partner(name: str) -> str:
    if name.startswith("left_"):
        return "right_" + name[5:]
    if name.startswith("right_"):
        return "left_" + name[6:]
    return name


@functools.lru_cache(maxsize=2)
def _mirror_table(mjcf: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    robot = load_robot(mjcf)
    return mirror_table(robot)


def mirror_table(robot: RobotDescription) -> tuple[np.ndarray, np.ndarray]:
    """Partner index (J,) and sign (J,) of every joint, derived from the joint axes."""
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.rotations import quat_rotate

    _, bq = forward_kinematics(
        robot, robot.default_root_pos, np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(robot.joint_count)
    )
    axes_w = quat_rotate(bq[robot.joint_body], robot.joint_axis)
    names = list(robot.joint_names)
    partner = np.zeros(robot.joint_count, dtype=np.int64)
    sign = np.zeros(robot.joint_count)
    for j, n in enumerate(names):
        p = _partner(n)
        if p not in names:
            raise InputError(f"{robot.mjcf_path}: joint {n!r} has no mirror partner {p!r}")
        partner[j] = names.index(p)
        s = float(-(_M @ axes_w[j]) @ axes_w[partner[j]])
        if abs(abs(s) - 1.0) > 1e-6:
            raise InputError(f"{robot.mjcf_path}: joints {n!r} and {p!r} are not mirror-symmetric")
        sign[j] = np.sign(s)
    return partner, sign


def mirror_features(features: np.ndarray, robot: RobotDescription | None = None) -> np.ndarray:
    """Mirror (n, 47) motion features left <-> right. Applying it twice gives the input back."""
    f = np.asarray(features)
    if f.ndim != 2 or f.shape[1] != FEATURE_DIM:
        raise InputError(f"features: expected shape (n, {FEATURE_DIM}), got {tuple(f.shape)}")
    partner, sign = mirror_table(robot) if robot is not None else _mirror_table(None)
    out = np.array(f, copy=True)
    out[:, ROOT_VEL_XY.start + 1] = -f[:, ROOT_VEL_XY.start + 1]
    out[:, ROOT_YAW_RATE] = -f[:, ROOT_YAW_RATE]
    out[:, ROOT_ROT] = f[:, ROOT_ROT] * np.array([-1.0, 1.0, -1.0])
    out[:, JOINT_POS] = f[:, JOINT_POS][:, partner] * sign
    out[:, JOINT_VEL] = f[:, JOINT_VEL][:, partner] * sign
    return out.astype(f.dtype, copy=False)


_SWAPS = (("left", "right"), ("Left", "Right"), ("LEFT", "RIGHT"), ("clockwise", "counterclockwise"))


def mirror_caption(text: str) -> str:
    """Swap left/right words in a caption (and clockwise/counterclockwise)."""
    import re

    table = {}
    for a, b in _SWAPS:
        table[a], table[b] = b, a
    pattern = re.compile(r"\b(" + "|".join(sorted(table, key=len, reverse=True)) + r")\b")
    return pattern.sub(lambda m: table[m.group(0)], text)
