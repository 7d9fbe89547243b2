"""Retargeting-like artifacts added on top of any clip, and numpy measures of every defect kind.

Defect names recorded in ``Clip.meta["defects"]`` (never given to models):

=================  ==============================================================================
joint_limit        joint angles past the MJCF ranges
too_fast           joint speeds past the actuators' no-load speed
too_fast_spin      the whole body pivots on its feet far faster than stepping allows
self_collision     arms passing through the torso, the head or each other
sit_midair         sitting on a chair that is not there: the pelvis behind the feet, unsupported
off_balance        centre of mass outside the feet
jump_too_high      jumps far beyond what the leg actuators can launch
jitter             retargeting noise on the joint angles (artifact)
foot_sliding       the root drifts while the stance foot should stay planted (artifact)
=================  ==============================================================================
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.description import RobotDescription
from robotmdm.robot.kinematics import forward_kinematics
from robotmdm.robot.motion import JOINT_POS, JOINT_VEL, MotionStates, features_from_states, joint_velocities
from robotmdm.robot.rotations import quat_rotate

DEFECT_KINDS = (
    "joint_limit",
    "too_fast",
    "too_fast_spin",
    "self_collision",
    "sit_midair",
    "off_balance",
    "jump_too_high",
)
ARTIFACT_KINDS = ("jitter", "foot_sliding")


def add_jitter(rng: np.random.Generator, joint_pos: np.ndarray, fps: float) -> tuple[np.ndarray, dict]:
    """Joint noise as left by noisy marker retargeting: white noise, lightly smoothed (3-tap box).

    sigma ~ U(0.01, 0.04) rad per joint sample.
    """
    sigma = float(rng.uniform(0.01, 0.04))
    noise = rng.normal(0.0, sigma, size=joint_pos.shape)
    noise = (np.roll(noise, 1, axis=0) + noise + np.roll(noise, -1, axis=0)) / 3.0
    return joint_pos + noise, {"jitter_sigma": sigma}


def add_foot_sliding(rng: np.random.Generator, states: MotionStates) -> tuple[np.ndarray, dict]:
    """Drift the root horizontally (so planted feet skate): v ~ U(0.05, 0.2) m/s in a random
    direction, eased in and out over the clip. Returns new features."""
    n = states.n_frames
    speed = float(rng.uniform(0.05, 0.2))
    angle = float(rng.uniform(-np.pi, np.pi))
    s = np.linspace(0.0, 1.0, n)
    dist = speed * (n / states.fps) * (s - np.sin(2 * np.pi * s) / (2 * np.pi))  # zero speed at the ends
    root = states.root_pos.copy()
    root[:, 0] += dist * np.cos(angle)
    root[:, 1] += dist * np.sin(angle)
    drifted = MotionStates(root, states.root_quat, states.joint_pos, states.joint_vel, states.fps)
    return features_from_states(drifted), {"slide_speed": speed}


# ----------------------------------------------------------------------------------------------
# Measures (numpy): used by tests and ``dataset stats`` where the Warp checks are not available.
# ----------------------------------------------------------------------------------------------
def joint_limit_excess(robot: RobotDescription, features: np.ndarray) -> np.ndarray:
    """Per frame, the largest angle past any joint range [rad] (0 inside), shape (n,)."""
    q = np.asarray(features)[:, JOINT_POS]
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    return np.maximum(np.maximum(lo - q, q - hi), 0.0).max(axis=1)


def speed_ratio(robot: RobotDescription, features: np.ndarray, fps: float) -> np.ndarray:
    """Per frame, max_j |qd_j| / max_speed_j (central differences of the angles), shape (n,)."""
    qd = joint_velocities(np.asarray(features, dtype=np.float64)[:, JOINT_POS], fps)
    return (np.abs(qd) / robot.actuator_max_speed).max(axis=1)


def stored_speed_ratio(robot: RobotDescription, features: np.ndarray) -> np.ndarray:
    """Like :func:`speed_ratio` but from the stored joint-velocity columns."""
    return (np.abs(np.asarray(features)[:, JOINT_VEL]) / robot.actuator_max_speed).max(axis=1)


def com_support_margin(robot: RobotDescription, states: MotionStates, stance: np.ndarray | None = None):
    """Per frame, how far the CoM's ground projection lies outside the support region [m] (0 inside).

    The support region is approximated by the axis-aligned box (in the heading of the feet) around
    the sole rectangles of the feet that are on the ground (lowest sole within 1 cm of the floor).
    """
    body_pos, body_quat = forward_kinematics(robot, states.root_pos, states.root_quat, states.joint_pos)
    com_local = quat_rotate(body_quat, np.broadcast_to(robot.body_com, body_quat.shape[:-1] + (3,)))
    com = ((body_pos + com_local) * robot.body_mass[:, None]).sum(axis=1) / robot.total_mass
    feet = robot.foot_bodies
    # Sole corners of each foot: box centre (0.02, 0, -0.025), half sizes (0.08, 0.035).
    cx = np.array([-0.06, 0.10, 0.10, -0.06])
    cy = np.array([-0.035, -0.035, 0.035, 0.035])
    corners = np.stack([cx, cy, np.full(4, -0.045)], axis=-1)  # (4, 3)
    pts = body_pos[:, feet, None, :] + quat_rotate(
        body_quat[:, feet, None, :], np.broadcast_to(corners, (states.n_frames, 2, 4, 3))
    )  # (n, 2, 4, 3)
    on_ground = pts[..., 2].min(axis=-1) < 0.01  # (n, 2)
    on_ground[~on_ground.any(axis=1)] = True  # airborne: measure against both feet
    big = 1e3
    xy = np.where(on_ground[..., None, None], pts[..., :2], np.nan)
    lo = np.nanmin(xy.reshape(states.n_frames, 8, 2), axis=1)
    hi = np.nanmax(xy.reshape(states.n_frames, 8, 2), axis=1)
    out = np.maximum(np.maximum(lo - com[:, :2], com[:, :2] - hi), 0.0)
    return np.minimum(np.linalg.norm(out, axis=1), big)
