"""Per-frame physical-plausibility checks of motions, batched over many clips in one launch set.

For every frame (features (n, 47), see ``robot/motion.py``) the kernels compute:

- joint-limit violation [rad], per joint: max(lower - q, q - upper, 0);
- joint-velocity excess [rad/s], per joint: max(|qd| - actuator_max_speed, 0), qd from the
  motion's joint-velocity columns;
- self-collision: number of shape pairs with signed distance < ``collision_margin`` (-1 mm) and
  the smallest pair distance (exact below the margin, else a lower bound);
- the lowest point of all collision shapes, z_min [m]: ground penetration = max(-z_min, 0),
  floating height = max(z_min, 0);
- the lowest point of the shapes that belong to no foot [m] (knees, hands, pelvis near or in the
  ground: a motion that a tracking controller can only follow with non-foot ground contact);
- per foot, the lowest point of its shapes and the horizontal position of its shapes' centre
  (the sole's position); the foot is in contact when its lowest point is below ``contact_height``
  (1 cm). Foot skating = horizontal speed of the sole between frames i and i+1 (forward difference
  times fps, the last frame of a clip repeating the one before) on frames where the foot is in
  contact in both frames.

All checks are invariant to a horizontal translation and a rotation about z of a whole clip, so
the clips of a batch are turned into world states in one ``states_from_features`` call over their
concatenation (each clip then simply starts where the previous one ended).

Kernels run over chunks of ``chunk_frames`` frames (three launches per chunk: forward kinematics,
pair contacts, frame checks) to bound device memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.fk import KinematicsModel, forward_kinematics_warp, kinematics_model, shape_transforms_warp
from robotmdm.kernels.self_collision import pair_contact_scratch, pair_contacts_warp
from robotmdm.kernels.warp_util import launch, np_float, wxyz_to_xyzw
from robotmdm.robot.description import RobotDescription
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import JOINT_VEL, MOTION_FPS, states_from_features, validate_features

wp.set_module_options({"enable_backward": False})


@dataclass
class MotionCheckConfig:
    """Thresholds of :func:`check_motions`."""

    collision_margin: float = -0.001
    """A shape pair self-collides when its signed distance is below this [m] (-1 mm)."""
    contact_height: float = 0.01
    """A foot is in contact when its lowest point is below this height [m]."""
    penetration_tol: float = 0.005
    """Frames count as penetrating the ground when the lowest point is below -tol [m]."""
    floating_tol: float = 0.02
    """Frames count as floating when the lowest point is above tol [m]."""
    skate_speed_tol: float = 0.1
    """Contact frames count as skating when the sole moves faster than this [m/s]."""
    limit_tol: float = 1e-5
    """Joint-limit and velocity excesses below this [rad, rad/s] are float rounding, not violations."""
    chunk_frames: int = 65536
    """Frames per kernel launch set (bounds device memory: about 2 kB per frame)."""


@wp.func
def shape_z_half_extent(shape_type: int, q: wp.quat, size: wp.vec3) -> float:
    """Half of a shape's vertical extent [m] (its support along z) for world orientation q."""
    if shape_type == 0:  # sphere
        return size[0]
    if shape_type == 1:  # capsule: the segment's z reach plus the radius
        return wp.abs(wp.quat_rotate(q, wp.vec3(0.0, 0.0, 1.0))[2]) * size[1] + size[0]
    # box: sum_i h_i |R[2, i]| (the farthest corner along z)
    r = wp.quat_to_matrix(q)
    return size[0] * wp.abs(r[2, 0]) + size[1] * wp.abs(r[2, 1]) + size[2] * wp.abs(r[2, 2])


@wp.kernel
def frame_checks_kernel(
    # Model:
    shape_type: wp.array(dtype=wp.int32),
    shape_size: wp.array(dtype=wp.vec3),
    shape_foot: wp.array(dtype=wp.int32),
    joint_lower: wp.array(dtype=wp.float32),
    joint_upper: wp.array(dtype=wp.float32),
    joint_max_speed: wp.array(dtype=wp.float32),
    # Inputs:
    shape_tf_in: wp.array2d(dtype=wp.transform),
    joint_q_in: wp.array2d(dtype=wp.float32),
    joint_qd_in: wp.array2d(dtype=wp.float32),
    # Outputs:
    limit_out: wp.array2d(dtype=wp.float32),
    speed_out: wp.array2d(dtype=wp.float32),
    lowest_out: wp.array(dtype=wp.float32),
    nonfoot_lowest_out: wp.array(dtype=wp.float32),
    foot_lowest_out: wp.array2d(dtype=wp.float32),
    foot_pos_out: wp.array2d(dtype=wp.vec3),
):
    frameid = wp.tid()
    for jointid in range(joint_lower.shape[0]):
        q = joint_q_in[frameid, jointid]
        limit_out[frameid, jointid] = wp.max(wp.max(joint_lower[jointid] - q, q - joint_upper[jointid]), 0.0)
        speed_out[frameid, jointid] = wp.max(wp.abs(joint_qd_in[frameid, jointid]) - joint_max_speed[jointid], 0.0)
    lowest = float(1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    nonfoot_low = float(1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    foot_low0 = float(1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    foot_low1 = float(1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    foot_sum0 = wp.vec3(0.0)
    foot_sum1 = wp.vec3(0.0)
    foot_n0 = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    foot_n1 = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    for shapeid in range(shape_type.shape[0]):
        tf = shape_tf_in[frameid, shapeid]
        c = wp.transform_get_translation(tf)
        z = c[2] - shape_z_half_extent(shape_type[shapeid], wp.transform_get_rotation(tf), shape_size[shapeid])
        lowest = wp.min(lowest, z)
        foot = shape_foot[shapeid]
        if foot == 0:
            foot_low0 = wp.min(foot_low0, z)
            foot_sum0 = foot_sum0 + c
            foot_n0 = foot_n0 + 1.0
        elif foot == 1:
            foot_low1 = wp.min(foot_low1, z)
            foot_sum1 = foot_sum1 + c
            foot_n1 = foot_n1 + 1.0
        else:
            nonfoot_low = wp.min(nonfoot_low, z)
    lowest_out[frameid] = lowest
    nonfoot_lowest_out[frameid] = nonfoot_low
    foot_lowest_out[frameid, 0] = foot_low0
    foot_lowest_out[frameid, 1] = foot_low1
    foot_pos_out[frameid, 0] = foot_sum0 / wp.max(foot_n0, 1.0)
    foot_pos_out[frameid, 1] = foot_sum1 / wp.max(foot_n1, 1.0)


_FOOT_SHAPES: dict[int, tuple[KinematicsModel, wp.array]] = {}


def _shape_foot(model: KinematicsModel) -> wp.array:
    hit = _FOOT_SHAPES.get(id(model))
    if hit is None or hit[0] is not model:
        robot = model.robot
        foot = np.full(robot.shape_count, -1, dtype=np.int32)
        for k, body in enumerate(robot.foot_bodies):
            foot[robot.shape_body == body] = k
        hit = (model, wp.array(foot, dtype=wp.int32, device=model.device))
        _FOOT_SHAPES[id(model)] = hit
    return hit[1]


def _world_states(clips: list[np.ndarray], fps: np.ndarray):
    """(root_pos, root_quat, joint_pos, joint_vel) of the concatenated clips, float64."""
    if np.all(fps == fps[0]):
        s = states_from_features(np.concatenate(clips, axis=0), float(fps[0]))
        return s.root_pos, s.root_quat, s.joint_pos, s.joint_vel
    states = [states_from_features(c, float(f)) for c, f in zip(clips, fps)]
    cat = lambda name: np.concatenate([getattr(s, name) for s in states], axis=0)
    return cat("root_pos"), cat("root_quat"), cat("joint_pos"), cat("joint_vel")


def check_motions(
    robot: RobotDescription | KinematicsModel | None,
    clips: list[np.ndarray],
    fps: float | list[float] | np.ndarray = MOTION_FPS,
    device: str | None = "cpu",
    config: MotionCheckConfig | None = None,
) -> dict:
    """Check many clips at once (all frames concatenated into one launch set per chunk).

    Args:
        clips: motions, each (n_i, 47) features; fps: one rate [Hz] or one per clip.

    Returns:
        a dict with per-frame arrays over the concatenated frames (``clip_start`` (C,) gives each
        clip's first row), ``summary`` (floats over all frames) and ``per_clip`` (arrays (C,)).
        Per-frame keys: joint_limit_violation (F, J) [rad], joint_speed_excess (F, J) [rad/s],
        self_collision_pairs (F,) int, min_pair_distance (F,) [m], lowest_point (F,) [m],
        nonfoot_lowest_point (F,) [m],
        penetration (F,) [m], floating (F,) [m], foot_contact (F, 2) bool, foot_speed (F, 2) [m/s].
    """
    cfg = config or MotionCheckConfig()
    model = kinematics_model(robot, device)
    if len(clips) == 0:
        raise InputError("check_motions: no clips given")
    clips = [np.asarray(c, dtype=np.float64) for c in clips]
    for i, c in enumerate(clips):
        validate_features(c, f"clip {i}")
    fps_arr = np.broadcast_to(np.asarray(fps, dtype=np.float64), (len(clips),)).copy()
    if not np.all(np.isfinite(fps_arr) & (fps_arr > 0)):
        raise InputError(f"check_motions: fps must be positive, got {fps}")
    lengths = np.array([c.shape[0] for c in clips])
    clip_start = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    total = int(lengths.sum())
    root_pos, root_quat, joint_pos, _ = _world_states(clips, fps_arr)
    # Start every clip at x = y = 0, so that float32 kernels never see far-travelled positions.
    root_pos[:, :2] -= np.repeat(root_pos[clip_start, :2], lengths, axis=0)
    joint_vel = np.concatenate([c[:, JOINT_VEL] for c in clips], axis=0)

    j, b, dev = model.joint_count, model.body_count, model.device
    out = {
        "joint_limit_violation": np.zeros((total, j), dtype=np_float),
        "joint_speed_excess": np.zeros((total, j), dtype=np_float),
        "self_collision_pairs": np.zeros(total, dtype=np.int32),
        "min_pair_distance": np.zeros(total, dtype=np_float),
        "colliding_bodies": np.zeros((total, b), dtype=bool),
        "lowest_point": np.zeros(total, dtype=np_float),
        "nonfoot_lowest_point": np.zeros(total, dtype=np_float),
        "foot_lowest_point": np.zeros((total, 2), dtype=np_float),
        "foot_pos": np.zeros((total, 2, 3), dtype=np_float),
    }
    shape_foot = _shape_foot(model)
    step = max(int(cfg.chunk_frames), 1)
    pair_scratch = pair_contact_scratch(model, min(step, total)) if wp.get_device(dev).is_cuda else None
    for lo in range(0, total, step):
        hi = min(lo + step, total)
        n = hi - lo
        rp = wp.array(root_pos[lo:hi].astype(np_float), dtype=wp.vec3, device=dev)
        rq = wp.array(wxyz_to_xyzw(root_quat[lo:hi]).astype(np_float), dtype=wp.quat, device=dev)
        jq = wp.array(np.ascontiguousarray(joint_pos[lo:hi], dtype=np_float), dtype=wp.float32, device=dev)
        jqd = wp.array(np.ascontiguousarray(joint_vel[lo:hi], dtype=np_float), dtype=wp.float32, device=dev)
        body_tf = wp.empty((n, b), dtype=wp.transform, device=dev)
        shape_tf = wp.empty((n, model.shape_count), dtype=wp.transform, device=dev)
        count = wp.empty(n, dtype=wp.int32, device=dev)
        min_dist = wp.empty(n, dtype=wp.float32, device=dev)
        flags = wp.empty((n, b), dtype=wp.int32, device=dev)
        limit = wp.empty((n, j), dtype=wp.float32, device=dev)
        speed = wp.empty((n, j), dtype=wp.float32, device=dev)
        lowest = wp.empty(n, dtype=wp.float32, device=dev)
        nonfoot_low = wp.empty(n, dtype=wp.float32, device=dev)
        foot_low = wp.empty((n, 2), dtype=wp.float32, device=dev)
        foot_pos = wp.empty((n, 2), dtype=wp.vec3, device=dev)

        forward_kinematics_warp(model, rp, rq, jq, body_tf)
        shape_transforms_warp(model, body_tf, shape_tf)
        pair_contacts_warp(model, shape_tf, cfg.collision_margin, count, min_dist, flags, pair_scratch)
        launch(
            frame_checks_kernel,
            dim=n,
            inputs=[
                model.shape_type,
                model.shape_size,
                shape_foot,
                model.joint_lower,
                model.joint_upper,
                model.joint_max_speed,
                shape_tf,
                jq,
                jqd,
            ],
            outputs=[limit, speed, lowest, nonfoot_low, foot_low, foot_pos],
            device=dev,
        )
        out["joint_limit_violation"][lo:hi] = limit.numpy()
        out["joint_speed_excess"][lo:hi] = speed.numpy()
        out["self_collision_pairs"][lo:hi] = count.numpy()
        out["min_pair_distance"][lo:hi] = min_dist.numpy()
        out["colliding_bodies"][lo:hi] = flags.numpy().astype(bool)
        out["lowest_point"][lo:hi] = lowest.numpy()
        out["nonfoot_lowest_point"][lo:hi] = nonfoot_low.numpy()
        out["foot_lowest_point"][lo:hi] = foot_low.numpy()
        out["foot_pos"][lo:hi] = foot_pos.numpy()

    # Foot skating: forward differences of the sole's horizontal position inside each clip.
    fps_frame = np.repeat(fps_arr, lengths)
    contact = out["foot_lowest_point"] < cfg.contact_height
    xy = out["foot_pos"][..., :2].astype(np.float64)
    speed = np.zeros((total, 2))
    contact_pair = np.zeros((total, 2), dtype=bool)
    if total > 1:
        speed[:-1] = np.linalg.norm(xy[1:] - xy[:-1], axis=-1) * fps_frame[:-1, None]
        contact_pair[:-1] = contact[1:] & contact[:-1]
    # The last frame of a clip repeats the one before (a one-frame clip has speed 0).
    ends = clip_start + lengths - 1
    multi = lengths > 1
    speed[ends[multi]] = speed[ends[multi] - 1]
    contact_pair[ends[multi]] = contact_pair[ends[multi] - 1]
    speed[ends[~multi]] = 0.0
    contact_pair[ends[~multi]] = False
    out["foot_contact"] = contact
    out["foot_speed"] = np.where(contact_pair, speed, 0.0)
    out["foot_skate_mask"] = contact_pair
    out["penetration"] = np.maximum(-out["lowest_point"], 0.0)
    out["floating"] = np.maximum(out["lowest_point"], 0.0)
    out["clip_start"] = clip_start
    out["clip_length"] = lengths
    out["summary"], out["per_clip"] = _summaries(out, cfg, clip_start)
    return out


def _summaries(out: dict, cfg: MotionCheckConfig, clip_start: np.ndarray) -> tuple[dict, dict]:
    """Overall (float) and per-clip ((C,) array) summaries of the per-frame checks."""
    limit = out["joint_limit_violation"].max(axis=1)
    speed = out["joint_speed_excess"].max(axis=1)
    flags = {
        "frac_joint_limit": limit > cfg.limit_tol,
        "frac_joint_speed": speed > cfg.limit_tol,
        "frac_self_collision": out["self_collision_pairs"] > 0,
        "frac_penetrating": out["penetration"] > cfg.penetration_tol,
        "frac_floating": out["floating"] > cfg.floating_tol,
    }
    skate_mask = out["foot_skate_mask"]
    skating = (out["foot_speed"] > cfg.skate_speed_tol) & skate_mask
    lengths = out["clip_length"]

    def clip_mean(x):
        return np.add.reduceat(x.astype(np.float64), clip_start) / lengths

    summary: dict = {"n_frames": int(limit.shape[0]), "n_clips": int(len(clip_start))}
    per_clip: dict = {}
    for k, v in flags.items():
        summary[k] = float(v.mean())
        per_clip[k] = clip_mean(v)
    maxes = {
        "max_joint_limit_violation": limit,
        "max_joint_speed_excess": speed,
        "max_penetration": out["penetration"],
        "max_floating": out["floating"],
        "max_foot_skate_speed": out["foot_speed"].max(axis=1),
    }
    for k, v in maxes.items():
        summary[k] = float(v.max())
        per_clip[k] = np.maximum.reduceat(v.astype(np.float64), clip_start)
    summary["mean_penetration"] = float(out["penetration"].mean())
    summary["mean_floating"] = float(out["floating"].mean())
    n_contact = skate_mask.sum()
    summary["mean_foot_skate_speed"] = float(out["foot_speed"].sum() / max(int(n_contact), 1))
    summary["frac_contact_skating"] = float(skating.sum() / max(int(n_contact), 1))
    clip_contacts = np.add.reduceat(skate_mask.sum(axis=1).astype(np.float64), clip_start)
    clip_speed = np.add.reduceat(out["foot_speed"].sum(axis=1), clip_start)
    per_clip["mean_foot_skate_speed"] = clip_speed / np.maximum(clip_contacts, 1.0)
    return summary, per_clip


def check_motion(
    robot: RobotDescription | KinematicsModel | None,
    features: np.ndarray,
    fps: float = MOTION_FPS,
    device: str | None = "cpu",
    config: MotionCheckConfig | None = None,
) -> dict:
    """Check one motion (n, 47): the per-frame arrays and ``summary`` of :func:`check_motions`."""
    out = check_motions(robot, [features], fps, device, config)
    out.pop("per_clip")
    return out


def dataset_check_stats(path, device: str = "cpu") -> dict:
    """``robot.dataset.dataset_stats`` of the dataset folder ``path`` plus ``rates``: per group (clean,
    defective) the fractions of frames (and of clips) that violate a joint limit or joint speed,
    self-collide or skate a foot in contact, from :func:`check_motions` (None for an empty group)."""
    from robotmdm.robot.dataset import dataset_stats, load_dataset
    from robotmdm.robot.description import load_robot

    stats = dataset_stats(path)
    clips = load_dataset(path).clips
    robot = load_robot()
    groups = {
        "clean": [c for c in clips if not c.meta.get("defects")],
        "defective": [c for c in clips if c.meta.get("defects")],
    }
    rates: dict = {}
    for name, group in groups.items():
        if not group:
            rates[name] = None
            continue
        out = check_motions(robot, [c.features for c in group], [c.fps for c in group], device=device)
        s, pc = out["summary"], out["per_clip"]
        rates[name] = {
            "joint_limit": s["frac_joint_limit"],
            "joint_speed": s["frac_joint_speed"],
            "self_collision": s["frac_self_collision"],
            "clips_joint_limit": float(np.mean(pc["frac_joint_limit"] > 0)),
            "clips_joint_speed": float(np.mean(pc["frac_joint_speed"] > 0)),
            "clips_self_collision": float(np.mean(pc["frac_self_collision"] > 0)),
            "foot_skating": s["frac_contact_skating"],
        }
    stats["rates"] = rates
    return stats
