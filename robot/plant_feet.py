"""Planting the feet of a generated motion: the root's path re-derived from the feet on the ground.

A denoiser predicts the root's velocity and yaw rate beside the joint angles, and nothing ties the
two together: a generated "standing, nodding" motion can drift at 0.1 m/s with both feet still,
so its planted feet slide. The tracking policy cannot follow that
(the robot has to step or lean to move its root, and falls; on generated 30-s timelines the
reference's planted-foot speed separates the motions that fell from those that stood with an AUC of
0.66-0.87 over four seeds, docs/RESULTS.md). The library's own clips have the root solved from the stance foot
(robot/library/base.py ``finalize``); :func:`plant_feet` does the same for any motion, frame by frame:

With r_k(t) the horizontal position of foot k relative to the root in the heading frame (forward
kinematics of the joints and the root tilt, heading 0), psi(t) the heading and xy(t) the root's
horizontal position, a foot is on the ground where its lowest point is below ``contact_height``
(root height, tilt and joints as generated), except that of two low feet that move against each other
faster than ``step_speed`` only the slower one (in the world, as generated) is (a shuffling step:
the other foot is stepping, however low; a drift of the whole body moves both feet alike), and
planted over t -> t + 1 where it is on the ground in both frames. Then

* position: with planted feet P, each keeps its world position (their mean where two disagree),
      xy(t+1) = xy(t) + mean_{k in P} [R(psi(t)) r_k(t) - R(psi(t+1)) r_k(t+1)];
  with none (in the air), the generated velocity.

The heading keeps its generated yaw rate: the library's turns pivot on planted feet (``finalize``'s
extra yaw), and the policy tracks such pivots. Joints, root height, tilt and heading are kept, so
only the root's horizontal path changes (and the velocity columns with it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotmdm.robot.description import RobotDescription, load_robot


@dataclass
class PlantConfig:
    """Settings of :func:`plant_feet`."""

    contact_height: float = 0.025
    """A foot whose lowest point is below this height can be on the ground [m]."""
    step_speed: float = 0.2
    """Two low feet moving against each other faster than this are one stance and one step (a
    shuffle): only the slower one in the world is on the ground [m/s]."""


def _feet_and_low(robot, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray, cfg: PlantConfig):
    """World xy of the foot bodies (n, 2, 2) [m] and low-foot flags (n, 2) of n frames (any frames: frame by frame)."""
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.mocap.feasibility import sole_heights

    bp, bq = forward_kinematics(robot, root_pos, root_quat, joint_pos)
    soles = sole_heights(robot, root_pos, root_quat, joint_pos, body_frames=(bp, bq))
    return bp[:, robot.foot_bodies, :2], soles < cfg.contact_height


def _on_ground(robot, st, fps: float, cfg: PlantConfig, feet_low=None) -> tuple[np.ndarray, np.ndarray]:
    """World xy of the foot bodies (n, 2, 2) [m] and on-ground flags (n, 2) of motion states ``st``:
    low feet; where both are low but move against each other faster than ``cfg.step_speed`` (one of
    them is stepping, however low), only the slower of the two in the world. ``feet_low``: the
    :func:`_feet_and_low` of ``st`` where the caller computed it already (over many motions at once)."""
    feet, on = feet_low or _feet_and_low(robot, st.root_pos, st.root_quat, st.joint_pos, cfg)
    if len(feet) < 2:
        return feet, on
    v = np.linalg.norm(np.gradient(feet, axis=0), axis=-1) * fps  # (n, 2) world speeds
    v_rel = np.linalg.norm(np.gradient(feet[:, 0] - feet[:, 1], axis=0), axis=-1) * fps  # (n,)
    stepping = on.all(axis=1) & (v_rel > cfg.step_speed)
    slower = np.stack([v[:, 0] <= v[:, 1], v[:, 1] < v[:, 0]], axis=1)
    on = np.where(stepping[:, None], slower, on)
    return feet, on


def _slide(feet: np.ndarray, on: np.ndarray, fps: float) -> dict:
    """Planted-foot speed [m/s] and planted fraction from :func:`_on_ground`'s feet and flags."""
    planted = on[1:] & on[:-1]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps  # (n - 1, 2)
    return {
        "planted_speed_mps": float(speed[planted].mean()) if planted.any() else 0.0,
        "planted_frac": float(planted.mean()) if planted.size else 0.0,
    }


def foot_slide(
    features: np.ndarray, fps: float, robot: RobotDescription | None = None, cfg: PlantConfig | None = None
) -> dict:
    """How fast the feet on the ground slide in a (n, 47) motion: mean horizontal speed of planted
    feet [m/s] (foot-frames on the ground, as :func:`plant_feet` finds them, in two consecutive
    frames) and the fraction of foot-frames planted."""
    from robotmdm.robot.motion import states_from_features

    robot = robot or load_robot()
    st = states_from_features(np.asarray(features, dtype=np.float64), fps)
    return _slide(*_on_ground(robot, st, fps, cfg or PlantConfig()), fps)


FRAMES_PER_PASS = 50_000
"""Frames of forward kinematics per pass in :func:`foot_slide_many` (their body and shape poses: 126 MB in float64)."""


def _foot_slide_batch(motions: list[np.ndarray], arg: tuple[float, PlantConfig]) -> list[dict]:
    """:func:`foot_slide` of every motion, the forward kinematics of many motions' frames in one pass
    (FRAMES_PER_PASS at a time); only the per-motion differences stay per motion."""
    from robotmdm.robot.motion import states_from_features

    fps, cfg = arg
    robot = load_robot()
    out: list[dict] = []
    i = 0
    while i < len(motions):
        group, frames = [], 0
        while i < len(motions) and (not group or frames + len(motions[i]) <= FRAMES_PER_PASS):
            group.append(states_from_features(np.asarray(motions[i], dtype=np.float64), fps))
            frames += group[-1].n_frames
            i += 1
        cat = [np.concatenate([getattr(st, k) for st in group]) for k in ("root_pos", "root_quat", "joint_pos")]
        feet, low = _feet_and_low(robot, *cat, cfg)
        ends = np.cumsum([st.n_frames for st in group])
        for st, a, b in zip(group, ends - [st.n_frames for st in group], ends):
            out.append(_slide(*_on_ground(robot, st, fps, cfg, (feet[a:b], low[a:b])), fps))
    return out


def foot_slide_many(
    motions: list[np.ndarray], fps: float, workers: int | None = None, cfg: PlantConfig | None = None
) -> list[dict]:
    """:func:`foot_slide` of every (n_i, 47) motion, in order, with the same numbers, over ``workers`` processes
    (default: the usable cores, at most 16; 1: in this process; robot/parallel.py), each batching the forward
    kinematics of its motions (sole_heights measures the feet's shapes only). On one core of the development CPU, a
    301-frame 10-s motion: 13-15 ms one at a time, 5 ms batched. Session 27's H100 Table 3 of 10,000 motions left
    320 s outside its JSON's timed stages, by this estimate (20,000 motions at ~14 ms) mostly measuring planted-foot
    speeds one motion at a time."""
    from robotmdm.robot.parallel import map_in_chunks

    return map_in_chunks(_foot_slide_batch, motions, (float(fps), cfg or PlantConfig()), workers)


def plant_feet(
    features: np.ndarray, fps: float, robot: RobotDescription | None = None, cfg: PlantConfig | None = None
) -> tuple[np.ndarray, dict]:
    """The (n, 47) motion with its root path re-derived from the planted feet (module docstring).
    Returns the new features (float32) and a report: planted-foot speed before and after [m/s],
    planted fraction, frames with both feet planted, largest change of the root position [m]."""
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.motion import (
        JOINT_POS,
        MotionStates,
        features_from_states,
        heading_decompose,
        states_from_features,
    )
    from robotmdm.robot.rotations import rotate_z

    robot = robot or load_robot()
    cfg = cfg or PlantConfig()
    f = np.asarray(features, dtype=np.float64)
    st = states_from_features(f, fps)
    n = st.n_frames
    feet, on = _on_ground(robot, st, fps, cfg)  # (n, 2, 2) world xy, (n, 2) on-ground flags
    before = _slide(feet, on, fps)
    psi_gen, q_rel = heading_decompose(st.root_quat)
    bp, _ = forward_kinematics(robot, np.zeros((n, 3)), q_rel, st.joint_pos)
    r = bp[:, robot.foot_bodies, :2]  # (n, 2, 2) feet relative to the root, heading frame [m]
    planted = on[1:] & on[:-1]  # (n - 1, 2)
    rw = rotate_z(r, psi_gen[:, None])  # (n, 2, 2) in the world's axes
    # Root step of each planted foot, R(psi_t) r_k(t) - R(psi_t+1) r_k(t+1); their mean; else as generated.
    steps = rw[:-1] - rw[1:]  # (n - 1, 2, 2)
    count = planted.sum(axis=1, keepdims=True)
    planted_step = (steps * planted[..., None]).sum(axis=1) / np.maximum(count, 1)
    step = np.where(count > 0, planted_step, np.diff(st.root_pos[:, :2], axis=0))
    xy = st.root_pos[0, :2] + np.concatenate([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    pos = np.concatenate([xy, st.root_pos[:, 2:3]], axis=1)
    new = MotionStates(pos, st.root_quat, st.joint_pos, st.joint_vel, fps)
    if n > 1:
        out = features_from_states(new)
        out[:, JOINT_POS.start :] = f[:, JOINT_POS.start :]  # joints and their velocity columns exactly as generated
    else:
        out = f.copy()  # one frame: no path to re-derive (and no velocity to recompute)
    after = foot_slide(out, fps, robot, cfg)
    report = {
        "slide_before_mps": before["planted_speed_mps"],
        "slide_after_mps": after["planted_speed_mps"],
        "planted_frac": before["planted_frac"],
        "double_frac": float(planted.all(axis=1).mean()) if n > 1 else 0.0,
        "max_root_shift_m": float(np.linalg.norm(pos[:, :2] - st.root_pos[:, :2], axis=1).max()),
    }
    return out.astype(np.float32), report


def _plant_chunk(features: list[np.ndarray], fps: float) -> list[tuple[np.ndarray, dict]]:
    robot = load_robot()
    return [plant_feet(f, fps, robot) for f in features]


def plant_feet_many(motions: list[np.ndarray], fps: float, workers: int | None = None) -> list[tuple[np.ndarray, dict]]:
    """:func:`plant_feet` of every (n_i, 47) motion, in order, over ``workers`` processes (default: the
    usable cores, at most 16; 1: in this process; robot/parallel.py). Planting is host-side numpy, ~26 ms per 9-s
    motion on one core; session 16's H100 Table 3 call spent minutes on it for 8,432 motions one at a time."""
    from robotmdm.robot.parallel import map_in_chunks

    return map_in_chunks(_plant_chunk, motions, fps, workers)
