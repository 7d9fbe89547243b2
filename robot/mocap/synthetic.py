"""Synthetic sources with known answers, for tests and benches.

:func:`robot_source` makes a motion by the robot's own FK from known joint angles (smooth random
sinusoids inside the joint limits, the root lowered so the lowest sole touches the ground), then
rescales it to a human size: retargeting it must recover the robot's keypoints.
:func:`walking_skeleton` makes a simple human-sized walking skeleton (hierarchy, offsets and
per-frame Euler angles) for writing BVH files.
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.kinematics import forward_kinematics, shape_frames, shape_z_extent
from robotmdm.robot.mocap.keypoints import KP
from robotmdm.robot.motion import MOTION_FPS
from robotmdm.robot.rotations import quat_from_yaw


def robot_source(
    n_frames: int,
    seed: int = 0,
    fps: float = MOTION_FPS,
    amplitude: float = 0.35,
    robot: RobotDescription | None = None,
) -> dict[str, np.ndarray]:
    """Known robot motion and its keypoints. Returns root_pos, root_quat, joint_pos, keypoints."""
    from robotmdm.robot.mocap.retarget import robot_keypoints_np

    robot = robot or load_robot()
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / fps
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    mid = np.clip(0.0, lo + 0.15 * (hi - lo), hi - 0.15 * (hi - lo))
    q = np.zeros((n_frames, robot.joint_count))
    for j in range(robot.joint_count):
        for _ in range(2):
            f = rng.uniform(0.2, 1.0)
            ph = rng.uniform(0, 2 * np.pi)
            q[:, j] += 0.5 * amplitude * (hi[j] - lo[j]) * 0.5 * np.sin(2 * np.pi * f * t + ph)
        q[:, j] += mid[j]
    q = np.clip(q, lo + 0.02, hi - 0.02)
    yaw = 0.3 * np.sin(2 * np.pi * 0.1 * t + rng.uniform(0, 6))
    root_quat = quat_from_yaw(yaw)
    root_pos = np.zeros((n_frames, 3))
    root_pos[:, 0] = 0.2 * t
    root_pos[:, 1] = 0.05 * np.sin(2 * np.pi * 0.2 * t)
    root_pos[:, 2] = robot.default_root_pos[2]
    bp, bq = forward_kinematics(robot, root_pos, root_quat, q)
    sp, sq = shape_frames(robot, bp, bq)
    lo_z = shape_z_extent(robot, sp, sq)[0]
    feet = np.isin(robot.shape_body, robot.foot_bodies)
    root_pos[:, 2] -= lo_z[:, feet].min(axis=1)
    kp = robot_keypoints_np(robot, root_pos, root_quat, q)
    return {"root_pos": root_pos, "root_quat": root_quat, "joint_pos": q, "keypoints": kp}


WALK_NAMES = [
    "Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
    "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase",
    "Spine", "Spine1", "Neck", "Head",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
]  # fmt: skip
WALK_PARENTS = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 10, 13, 14, 15, 10, 17, 18, 19]


def walking_skeleton(seconds: float = 3.0, fps: float = 60.0, speed: float = 1.1) -> dict:
    """A human-sized (metres, y up, facing +z, left = +x) walking skeleton in Mixamo-like names.

    Returns names, parents, offsets (J, 3) [m], root translation (T, 3) [m] and local Euler angles
    (T, J, 3) [deg] about (x, y, z).
    """
    off = np.array(
        [
            [0, 0, 0], [0.09, -0.06, 0], [0, -0.42, 0], [0, -0.40, 0], [0, -0.07, 0.13],
            [-0.09, -0.06, 0], [0, -0.42, 0], [0, -0.40, 0], [0, -0.07, 0.13],
            [0, 0.12, 0], [0, 0.15, 0], [0, 0.2, 0], [0, 0.1, 0],
            [0.05, 0.15, 0], [0.13, 0, 0], [0, -0.28, 0], [0, -0.25, 0],
            [-0.05, 0.15, 0], [-0.13, 0, 0], [0, -0.28, 0], [0, -0.25, 0],
        ],
        dtype=np.float64,
    )  # fmt: skip
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    f = speed / 1.2  # step frequency: stride about 1.2 m per gait cycle
    ph = 2 * np.pi * f * t
    ang = np.zeros((n, len(WALK_NAMES), 3))
    # Hip flexion about x (positive x rotation swings the leg backward for y-up, z-forward).
    for side, sgn in (("Left", 1.0), ("Right", -1.0)):
        up = WALK_NAMES.index(f"{side}UpLeg")
        leg = WALK_NAMES.index(f"{side}Leg")
        foot = WALK_NAMES.index(f"{side}Foot")
        arm = WALK_NAMES.index(f"{side}Arm")
        ang[:, up, 0] = -25.0 * np.sin(ph) * sgn
        ang[:, leg, 0] = 30.0 * np.clip(np.sin(ph * sgn * -1 + 0.8), 0, None) + 5.0
        ang[:, foot, 0] = -5.0 * np.sin(ph) * sgn
        ang[:, arm, 0] = 20.0 * np.sin(ph) * sgn
        ang[:, arm, 2] = -70.0 * sgn  # arms down from the T pose
    root = np.zeros((n, 3))
    root[:, 1] = 0.92 + 0.02 * np.cos(2 * ph)
    root[:, 2] = speed * t
    return {"names": list(WALK_NAMES), "parents": list(WALK_PARENTS), "offsets": off, "root": root, "angles": ang}


def keypoint_index(name: str) -> int:
    return KP[name]
