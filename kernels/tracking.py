"""The motion-tracking task on top of :class:`robotmdm.kernels.rollout.Rollout` (paper stage 1).

Per world the task keeps a reference clip and a time in it. Every policy step (all device work,
no host round trips; steps 2-5 run as the rollout's post-step hook, so on CUDA they are one graph):

1. ``apply_action``: PD targets = reference joint positions at t + action_scale * a_t.
2. the rollout steps the physics (decimation substeps).
3. ``advance``: t += policy_dt; when the clip ends the world jumps to a new random clip at its
   first frame, keeping its physical state (as in the paper).
4. ``observe`` (one fused kernel): the reference window m_t (frames at t + k * stride / fps,
   k = 0..K-1, linearly interpolated, clamped at the clip's end), proprioception, the tracking
   reward (below), the termination flags and the tracking-error accumulators of Table 3.
5. ``reset_done``: worlds that terminated or timed out start again by reference-state
   initialisation (RSI): a random clip, a random frame, the robot placed in that frame's state
   with a random heading, and their first observation; their domain randomisation is resampled.

Everything is compared in the heading frame, so the reference needs no world anchoring.

Reward (weights sum to 1; errors e_x; each term is logged on its own):

    r = 0.35 exp(-sum_j (q_j - q_ref_j)^2 / 1.0 rad^2)
      + 0.10 exp(-sum_j (qd_j - qd_ref_j)^2 / 40 (rad/s)^2)
      + 0.10 exp(-(h - h_ref)^2 / 0.05^2 m^2)
      + 0.15 [(1 - w) exp(-theta^2 / 0.3^2 rad^2)   theta: angle between q_rel and q_rel_ref; w =
              + w exp(-theta^2 / 0.8^2 rad^2)]     ``rot_reward_wide`` (0 by default: the first kernel alone)
      + 0.15 exp(-|v_xy - v_xy_ref|^2 / 0.3^2 (m/s)^2)   heading-frame root velocity
      + 0.15 exp(-|w - w_ref|^2 / 0.7^2 (rad/s)^2)        heading-frame root angular velocity
      - 0.01 |a_t - a_{t-1}|^2 - 0.01 sum_j (tau_j / tau_max_j)^2

Termination: non-foot ground contact, |h - h_ref| > 0.25 m, theta > 1.0 rad, a NaN-guard reset;
time-out (truncation, bootstrapped by PPO) after ``max_episode_steps``. ``termination_cause`` holds
which of them fired this step, bit k for ``TERMINATION_CAUSES[k]`` (0: none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import launch
from robotmdm.robot.config_fields import added_later
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM

wp.set_module_options({"enable_backward": False})

PROPRIO_DIM = 3 + 3 + 3 * 20
"""Gravity in the root frame (3), root angular velocity in the root frame (3), q (20), qd (20),
previous action (20)."""

REWARD_TERMS = (
    "joint_pos",
    "joint_vel",
    "root_height",
    "root_rot",
    "root_lin_vel",
    "root_ang_vel",
    "action_rate",
    "torque",
)
ERROR_TERMS = ("root_lin_vel_mps", "root_ang_vel_radps", "root_rot_deg", "upper_dof_deg", "lower_dof_deg")
"""Table 3's tracking errors, accumulated per world and policy step."""

ROT_WIDE_RAD = wp.constant(0.8)
"""Width [rad] of the root-rotation reward's wide kernel (``TrackingConfig.rot_reward_wide``)."""

TERMINATION_CAUSES = ("nonfoot_contact", "nan_reset", "height_error", "rotation_error")
"""Bit k of ``termination_cause`` set: cause k ended the episode this step (several may fire)."""


@dataclass
class TrackingConfig:
    """Tracking-task configuration."""

    window_frames: int = 6
    """Reference frames in the window m_t: the current one and the next 5 (the critic's K = 5)."""
    window_stride: int = 1
    """Spacing of the window frames, in motion frames (1 at 30 fps: the window spans 0.17 s), the
    consecutive frames the critic v(m_t) of learn/rl/critic.py sees."""
    action_scale: float = 0.25
    """PD target = q_ref + action_scale * a [rad]."""
    max_episode_steps: int = 500
    """Time-out (truncation) after this many policy steps (500 at 50 Hz = 10 s)."""
    max_height_error: float = 0.25
    """Terminate when |h - h_ref| exceeds this [m]."""
    max_rot_error: float = 1.0
    """Terminate when the root orientation error exceeds this [rad]."""
    rot_reward_wide: float = added_later(0.0)
    """Share w in [0, 1] of the root-rotation reward paid by a kernel of ROT_WIDE_RAD instead of 0.3 rad (module
    docstring). The narrow one is 0.007 of 0.15 at 30 deg of error: a robot bent 40 deg less than a deep bend gains
    next to nothing from the root's term by bending deeper (docs/TRACKING.md, session 33); the wide one still pays
    there (0.47 of its share at 40 deg). 0: the task as trained before session 33."""
    rsi_height_clearance: float = 0.005
    """Extra root height at reference-state initialisation [m], avoids starting in penetration."""
    seed: int = 0
    """Seed of the per-world clip and frame sampling."""
    rsi_random_frame: bool = True
    """RSI at a uniformly random frame of the new clip (training); False: at its first frame
    (evaluation: Table 3 tracks whole motions)."""
    rsi_random_heading: bool = True
    """RSI with a heading =U(-pi, pi); False: heading 0 (evaluation, rendering)."""
    auto_reset: bool = True
    """Reset terminated / timed-out worlds by RSI inside step(); False: they keep simulating and
    stay flagged (single-motion tracking)."""

    @property
    def obs_dim(self) -> int:
        return PROPRIO_DIM + self.window_frames * FEATURE_DIM

    @property
    def window_dim(self) -> int:
        return self.window_frames * FEATURE_DIM


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
@wp.func
def heading_yaw(q: wp.quat):
    """Heading [rad] of a root orientation: the angle of its x axis projected on the ground."""
    x = wp.quat_rotate(q, wp.vec3(1.0, 0.0, 0.0))
    return wp.atan2(x[1], x[0])


@wp.func
def quat_to_rotvec(q: wp.quat):
    """Rotation vector (axis * angle, angle in [0, pi]) of a unit quaternion (x, y, z, w)."""
    s = 1.0
    if q[3] < 0.0:
        s = -1.0
    v = wp.vec3(q[0], q[1], q[2]) * s
    n = wp.length(v)
    angle = 2.0 * wp.atan2(n, q[3] * s)
    k = 2.0
    if n > 1.0e-7:
        k = angle / n
    return v * k


@wp.func
def rotvec_to_quat(r: wp.vec3):
    angle = wp.length(r)
    if angle < 1.0e-7:
        return wp.normalize(wp.quat(0.5 * r[0], 0.5 * r[1], 0.5 * r[2], 1.0))
    return wp.quat_from_axis_angle(r / angle, angle)


@wp.func
def ref_value(ref: wp.array2d(dtype=wp.float32), start: int, length: int, fps: float, t: float, col: int):
    """Reference feature ``col`` of a clip at time t [s], linear interpolation, clamped at the end."""
    f = wp.max(t * fps, 0.0)
    i0 = wp.min(int(wp.floor(f)), length - 1)
    i1 = wp.min(i0 + 1, length - 1)
    a = wp.min(f - float(i0), 1.0)
    return (1.0 - a) * ref[start + i0, col] + a * ref[start + i1, col]


@wp.func
def ref_rotvec(ref: wp.array2d(dtype=wp.float32), start: int, length: int, fps: float, t: float):
    return wp.vec3(
        ref_value(ref, start, length, fps, t, 4),
        ref_value(ref, start, length, fps, t, 5),
        ref_value(ref, start, length, fps, t, 6),
    )


@wp.func
def write_observation(
    worldid: int,
    ref: wp.array2d(dtype=wp.float32),
    start: int,
    length: int,
    fps: float,
    t: float,
    window_frames: int,
    window_stride: int,
    q: wp.quat,
    w_body: wp.vec3,
    joint_q: wp.array2d(dtype=wp.float32),
    joint_qd: wp.array2d(dtype=wp.float32),
    action: wp.array2d(dtype=wp.float32),
    obs_out: wp.array2d(dtype=wp.float32),
):
    """Row ``worldid`` of the observation: gravity and angular velocity in the root frame, q, qd,
    the action, then the reference window m_t (frames t + k stride / fps, k < window_frames)."""
    J = joint_q.shape[1]
    F = 7 + 2 * J
    base = 6 + 3 * J
    for k in range(window_frames):
        tk = t + float(k * window_stride) / fps
        for col in range(F):
            obs_out[worldid, base + k * F + col] = ref_value(ref, start, length, fps, tk, col)
    g_body = wp.quat_rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))
    obs_out[worldid, 0] = g_body[0]
    obs_out[worldid, 1] = g_body[1]
    obs_out[worldid, 2] = g_body[2]
    obs_out[worldid, 3] = w_body[0]
    obs_out[worldid, 4] = w_body[1]
    obs_out[worldid, 5] = w_body[2]
    for j in range(J):
        obs_out[worldid, 6 + j] = joint_q[worldid, j]
        obs_out[worldid, 6 + J + j] = joint_qd[worldid, j]
        obs_out[worldid, 6 + 2 * J + j] = action[worldid, j]


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------
@wp.kernel
def apply_action_kernel(
    # Model:
    ref: wp.array2d(dtype=wp.float32),
    clip_start: wp.array(dtype=wp.int32),
    clip_len: wp.array(dtype=wp.int32),
    fps: float,
    action_scale: float,
    # Inputs:
    clip: wp.array(dtype=wp.int32),
    time: wp.array(dtype=wp.float32),
    action: wp.array2d(dtype=wp.float32),
    # Outputs:
    joint_target_out: wp.array2d(dtype=wp.float32),
):
    """PD target of each joint = q_ref(t) + action_scale * a."""
    worldid, jointid = wp.tid()
    c = clip[worldid]
    q_ref = ref_value(ref, clip_start[c], clip_len[c], fps, time[worldid], 7 + jointid)
    joint_target_out[worldid, jointid] = q_ref + action_scale * action[worldid, jointid]


@wp.kernel
def advance_kernel(
    # Model:
    clip_len: wp.array(dtype=wp.int32),
    clip_count: int,
    fps: float,
    policy_dt: float,
    seed: int,
    # State in/out:
    clip_io: wp.array(dtype=wp.int32),
    time_io: wp.array(dtype=wp.float32),
    episode_step_io: wp.array(dtype=wp.int32),
    rng_counter_io: wp.array(dtype=wp.int32),
):
    """t += policy_dt; at the end of a clip jump to a random clip's first frame (state kept)."""
    worldid = wp.tid()
    t = time_io[worldid] + policy_dt
    c = clip_io[worldid]
    if t * fps > float(clip_len[c] - 1):
        counter = rng_counter_io[worldid]
        rng = wp.rand_init(seed, worldid * 7919 + counter)
        clip_io[worldid] = wp.randi(rng, 0, clip_count)
        rng_counter_io[worldid] = counter + 1
        t = 0.0
    time_io[worldid] = t
    episode_step_io[worldid] = episode_step_io[worldid] + 1


@wp.kernel
def observe_kernel(
    # Model:
    ref: wp.array2d(dtype=wp.float32),
    clip_start: wp.array(dtype=wp.int32),
    clip_len: wp.array(dtype=wp.int32),
    fps: float,
    window_frames: int,
    window_stride: int,
    torque_limit: wp.array2d(dtype=wp.float32),
    is_upper: wp.array(dtype=wp.int32),
    max_episode_steps: int,
    max_height_error: float,
    max_rot_error: float,
    rot_reward_wide: float,
    # State in:
    clip: wp.array(dtype=wp.int32),
    time: wp.array(dtype=wp.float32),
    episode_step: wp.array(dtype=wp.int32),
    root_pos: wp.array(dtype=wp.vec3),
    root_quat: wp.array(dtype=wp.quat),
    root_lin_vel: wp.array(dtype=wp.vec3),
    root_ang_vel_body: wp.array(dtype=wp.vec3),
    joint_q: wp.array2d(dtype=wp.float32),
    joint_qd: wp.array2d(dtype=wp.float32),
    joint_tau: wp.array2d(dtype=wp.float32),
    action: wp.array2d(dtype=wp.float32),
    nonfoot_contact: wp.array(dtype=wp.int32),
    nan_reset: wp.array(dtype=wp.int32),
    compute_reward: int,
    # State in/out:
    prev_action_io: wp.array2d(dtype=wp.float32),
    # Outputs:
    obs_out: wp.array2d(dtype=wp.float32),
    reward_out: wp.array(dtype=wp.float32),
    reward_terms_out: wp.array2d(dtype=wp.float32),
    terminated_out: wp.array(dtype=wp.int32),
    termination_cause_out: wp.array(dtype=wp.int32),
    time_out_out: wp.array(dtype=wp.int32),
    error_sum_out: wp.array2d(dtype=wp.float32),
    error_count_out: wp.array(dtype=wp.int32),
):
    """One thread per world: observation, reward, termination, error accumulators; with
    ``compute_reward`` also a_{t-1} <- a_t for the next step's action-rate term."""
    worldid = wp.tid()
    c = clip[worldid]
    start = clip_start[c]
    length = clip_len[c]
    t = time[worldid]
    J = joint_q.shape[1]

    # Observation: proprioception and the reference window m_t.
    q = root_quat[worldid]
    w_body = root_ang_vel_body[worldid]
    write_observation(
        worldid, ref, start, length, fps, t, window_frames, window_stride, q, w_body, joint_q, joint_qd, action, obs_out
    )

    if compute_reward == 0:
        return

    # Simulated features in the heading frame.
    psi = heading_yaw(q)
    q_yaw_inv = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), -psi)
    q_rel = q_yaw_inv * q
    v_h = wp.quat_rotate(q_yaw_inv, root_lin_vel[worldid])
    w_h = wp.quat_rotate(q_yaw_inv, wp.quat_rotate(q, w_body))

    h_ref = ref_value(ref, start, length, fps, t, 0)
    v_ref = wp.vec3(ref_value(ref, start, length, fps, t, 1), ref_value(ref, start, length, fps, t, 2), 0.0)
    yaw_rate_ref = ref_value(ref, start, length, fps, t, 3)
    r0 = ref_rotvec(ref, start, length, fps, t)
    dt_fd = 1.0 / fps
    r1 = ref_rotvec(ref, start, length, fps, t + dt_fd)
    # Reference angular velocity in the heading frame: yaw rate about z plus the rate of the
    # relative rotation (small-angle approximation of d rotvec / dt).
    w_ref = (r1 - r0) / dt_fd + wp.vec3(0.0, 0.0, yaw_rate_ref)
    if t * fps >= float(length - 1):
        w_ref = wp.vec3(0.0, 0.0, yaw_rate_ref)
    q_rel_ref = rotvec_to_quat(r0)
    dq = wp.quat_inverse(q_rel_ref) * q_rel
    theta = wp.length(quat_to_rotvec(dq))

    e_q = float(0.0)
    e_qd = float(0.0)
    e_upper = float(0.0)
    e_lower = float(0.0)
    n_upper = float(0.0)
    e_tau = float(0.0)
    e_rate = float(0.0)
    for j in range(J):
        dqj = joint_q[worldid, j] - ref_value(ref, start, length, fps, t, 7 + j)
        dqdj = joint_qd[worldid, j] - ref_value(ref, start, length, fps, t, 7 + J + j)
        e_q += dqj * dqj
        e_qd += dqdj * dqdj
        if is_upper[j] != 0:
            e_upper += wp.abs(dqj)
            n_upper += 1.0
        else:
            e_lower += wp.abs(dqj)
        tau_n = joint_tau[worldid, j] / torque_limit[worldid % torque_limit.shape[0], j]
        e_tau += tau_n * tau_n
        da = action[worldid, j] - prev_action_io[worldid, j]
        e_rate += da * da
        prev_action_io[worldid, j] = action[worldid, j]  # a_{t-1} of the next step's rate term
    dh = root_pos[worldid][2] - h_ref
    dv = wp.vec3(v_h[0] - v_ref[0], v_h[1] - v_ref[1], 0.0)
    dw = w_h - w_ref

    r_q = 0.35 * wp.exp(-e_q / 1.0)
    r_qd = 0.10 * wp.exp(-e_qd / 40.0)
    r_h = 0.10 * wp.exp(-dh * dh / (0.05 * 0.05))
    r_rot = 0.15 * (
        (1.0 - rot_reward_wide) * wp.exp(-theta * theta / (0.3 * 0.3))
        + rot_reward_wide * wp.exp(-theta * theta / (ROT_WIDE_RAD * ROT_WIDE_RAD))
    )
    r_v = 0.15 * wp.exp(-wp.dot(dv, dv) / (0.3 * 0.3))
    r_w = 0.15 * wp.exp(-wp.dot(dw, dw) / (0.7 * 0.7))
    p_rate = -0.01 * e_rate
    p_tau = -0.01 * e_tau
    reward_terms_out[worldid, 0] = r_q
    reward_terms_out[worldid, 1] = r_qd
    reward_terms_out[worldid, 2] = r_h
    reward_terms_out[worldid, 3] = r_rot
    reward_terms_out[worldid, 4] = r_v
    reward_terms_out[worldid, 5] = r_w
    reward_terms_out[worldid, 6] = p_rate
    reward_terms_out[worldid, 7] = p_tau

    cause = 0  # bits in TERMINATION_CAUSES order
    if nonfoot_contact[worldid] != 0:
        cause = cause + 1
    if nan_reset[worldid] != 0:
        cause = cause + 2
    if wp.abs(dh) > max_height_error:
        cause = cause + 4
    if theta > max_rot_error:
        cause = cause + 8
    terminated = 0
    if cause != 0:
        terminated = 1
    termination_cause_out[worldid] = cause
    reward = r_q + r_qd + r_h + r_rot + r_v + r_w + p_rate + p_tau
    if nan_reset[worldid] != 0:
        reward = 0.0
    reward_out[worldid] = reward
    terminated_out[worldid] = terminated
    time_out = 0
    if terminated == 0 and episode_step[worldid] >= max_episode_steps:
        time_out = 1
    time_out_out[worldid] = time_out

    n_lower = float(J) - n_upper
    error_sum_out[worldid, 0] = error_sum_out[worldid, 0] + wp.length(dv)
    error_sum_out[worldid, 1] = error_sum_out[worldid, 1] + wp.length(dw)
    error_sum_out[worldid, 2] = error_sum_out[worldid, 2] + wp.degrees(theta)
    error_sum_out[worldid, 3] = error_sum_out[worldid, 3] + wp.degrees(e_upper / wp.max(n_upper, 1.0))
    error_sum_out[worldid, 4] = error_sum_out[worldid, 4] + wp.degrees(e_lower / wp.max(n_lower, 1.0))
    error_count_out[worldid] = error_count_out[worldid] + 1


@wp.kernel
def reset_done_kernel(
    # Model:
    ref: wp.array2d(dtype=wp.float32),
    clip_start: wp.array(dtype=wp.int32),
    clip_len: wp.array(dtype=wp.int32),
    clip_count: int,
    fps: float,
    seed: int,
    height_clearance: float,
    random_frame: int,
    random_heading: int,
    window_frames: int,
    window_stride: int,
    # Inputs:
    fixed_clip: wp.array(dtype=wp.int32),
    use_fixed_clip: int,
    terminated: wp.array(dtype=wp.int32),
    time_out: wp.array(dtype=wp.int32),
    force_all: int,
    # State in/out:
    clip_io: wp.array(dtype=wp.int32),
    time_io: wp.array(dtype=wp.float32),
    episode_step_io: wp.array(dtype=wp.int32),
    rng_counter_io: wp.array(dtype=wp.int32),
    action_io: wp.array2d(dtype=wp.float32),
    prev_action_io: wp.array2d(dtype=wp.float32),
    root_pos_io: wp.array(dtype=wp.vec3),
    root_quat_io: wp.array(dtype=wp.quat),
    root_lin_vel_io: wp.array(dtype=wp.vec3),
    root_ang_vel_io: wp.array(dtype=wp.vec3),
    joint_q_io: wp.array2d(dtype=wp.float32),
    joint_qd_io: wp.array2d(dtype=wp.float32),
    joint_target_io: wp.array2d(dtype=wp.float32),
    # Outputs:
    reset_mask_out: wp.array(dtype=wp.int32),
    obs_out: wp.array2d(dtype=wp.float32),
):
    """Reference-state initialisation of the worlds that terminated or timed out, and their first
    observation (the other worlds keep the one ``observe_kernel`` wrote this step)."""
    worldid = wp.tid()
    if force_all == 0 and terminated[worldid] == 0 and time_out[worldid] == 0:
        reset_mask_out[worldid] = 0
        return
    reset_mask_out[worldid] = 1
    counter = rng_counter_io[worldid]
    rng = wp.rand_init(seed, worldid * 7919 + counter)
    rng_counter_io[worldid] = counter + 1
    c = wp.randi(rng, 0, clip_count)
    if use_fixed_clip != 0:
        c = fixed_clip[worldid]
    length = clip_len[c]
    start = clip_start[c]
    frame = wp.randi(rng, 0, wp.max(length - 1, 1))
    psi = wp.randf(rng, -3.14159265, 3.14159265)
    if random_frame == 0:
        frame = 0
    if random_heading == 0:
        psi = 0.0
    t = float(frame) / fps
    clip_io[worldid] = c
    time_io[worldid] = t
    episode_step_io[worldid] = 0

    q_yaw = wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), psi)
    q = q_yaw * rotvec_to_quat(ref_rotvec(ref, start, length, fps, t))
    p = root_pos_io[worldid]
    x = p[0]
    y = p[1]
    if not (wp.isfinite(x) and wp.isfinite(y)):
        x = 0.0
        y = 0.0
    h = ref_value(ref, start, length, fps, t, 0)
    h_next = ref_value(ref, start, length, fps, t + 1.0 / fps, 0)
    root_pos_io[worldid] = wp.vec3(x, y, h + height_clearance)
    root_quat_io[worldid] = q
    v_h = wp.vec3(
        ref_value(ref, start, length, fps, t, 1), ref_value(ref, start, length, fps, t, 2), (h_next - h) * fps
    )
    root_lin_vel_io[worldid] = wp.quat_rotate(q_yaw, v_h)
    w_world = wp.vec3(0.0, 0.0, ref_value(ref, start, length, fps, t, 3))
    w_body = wp.quat_rotate_inv(q, w_world)
    root_ang_vel_io[worldid] = w_body
    J = joint_q_io.shape[1]
    for j in range(J):
        qj = ref_value(ref, start, length, fps, t, 7 + j)
        joint_q_io[worldid, j] = qj
        joint_qd_io[worldid, j] = ref_value(ref, start, length, fps, t, 7 + J + j)
        joint_target_io[worldid, j] = qj
        action_io[worldid, j] = 0.0
        prev_action_io[worldid, j] = 0.0
    write_observation(
        worldid, ref, start, length, fps, t, window_frames, window_stride, q, w_body, joint_q_io, joint_qd_io,
        action_io, obs_out,
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------
# task
# ----------------------------------------------------------------------------------------------
class ReferenceMotions:
    """All reference clips on the device: features concatenated, with per-clip start and length."""

    def __init__(self, clips: list[np.ndarray], fps: float, device):
        if not clips:
            raise InputError("tracking: no reference clips given")
        for i, c in enumerate(clips):
            if c.ndim != 2 or c.shape[1] != FEATURE_DIM or c.shape[0] < 2:
                raise InputError(f"tracking: clip {i} must have shape (n >= 2, {FEATURE_DIM}), got {c.shape}")
        lengths = np.array([c.shape[0] for c in clips], dtype=np.int32)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
        self.count = len(clips)
        self.fps = float(fps)
        self.features = wp.array(np.concatenate(clips).astype(np.float32), dtype=wp.float32, device=device)
        """Concatenated reference features, shape (total_frames, 47)."""
        self.start = wp.array(starts, dtype=wp.int32, device=device)
        """First frame of each clip in ``features``, shape (clip_count,)."""
        self.length = wp.array(lengths, dtype=wp.int32, device=device)
        """Frames of each clip, shape (clip_count,)."""


class TrackingTask:
    """Observation, reward, termination and RSI for a :class:`Rollout`. See the module docstring.

    Device arrays (torch views in ``views``): obs (W, obs_dim), reward (W,), reward_terms
    (W, 8), terminated (W,), termination_cause (W,) (bits of ``TERMINATION_CAUSES``), time_out
    (W,), action (W, J) (written by the caller before
    :meth:`step`), error_sum (W, 5), error_count (W,), clip (W,), time (W,) [s].
    """

    def __init__(self, rollout, clips: list[np.ndarray], fps: float, config: TrackingConfig | None = None):
        self.rollout = rollout
        self.config = cfg = config or TrackingConfig()
        if not 0.0 <= cfg.rot_reward_wide <= 1.0:
            raise InputError(f"tracking: rot_reward_wide {cfg.rot_reward_wide}: give a share in [0, 1]")
        d = rollout.device
        W, J = rollout.world_count, rollout.robot.joint_count
        self.refs = ReferenceMotions(clips, fps, d)
        self.world_count = W
        self.obs = wp.zeros((W, cfg.obs_dim), dtype=wp.float32, device=d)
        self.reward = wp.zeros(W, dtype=wp.float32, device=d)
        self.reward_terms = wp.zeros((W, len(REWARD_TERMS)), dtype=wp.float32, device=d)
        self.terminated = wp.zeros(W, dtype=wp.int32, device=d)
        self.termination_cause = wp.zeros(W, dtype=wp.int32, device=d)
        self.time_out = wp.zeros(W, dtype=wp.int32, device=d)
        self.reset_mask = wp.zeros(W, dtype=wp.int32, device=d)
        self.action = wp.zeros((W, J), dtype=wp.float32, device=d)
        self.prev_action = wp.zeros((W, J), dtype=wp.float32, device=d)
        self.error_sum = wp.zeros((W, len(ERROR_TERMS)), dtype=wp.float32, device=d)
        self.error_count = wp.zeros(W, dtype=wp.int32, device=d)
        self.clip = wp.zeros(W, dtype=wp.int32, device=d)
        self.time = wp.zeros(W, dtype=wp.float32, device=d)
        self.episode_step = wp.zeros(W, dtype=wp.int32, device=d)
        self.rng_counter = wp.zeros(W, dtype=wp.int32, device=d)
        self._fixed_clip = wp.zeros(W, dtype=wp.int32, device=d)
        upper = np.zeros(J, dtype=np.int32)
        upper[rollout.robot.upper_body_dofs] = 1
        self.is_upper = wp.array(upper, dtype=wp.int32, device=d)
        rollout.add_post_step_hook(self._after_physics)  # in the rollout's CUDA graph on GPU
        self.views = {}
        try:
            for name in (
                "obs",
                "reward",
                "reward_terms",
                "terminated",
                "termination_cause",
                "time_out",
                "action",
                "error_sum",
                "error_count",
                "clip",
                "time",
                "reset_mask",
            ):
                self.views[name] = wp.to_torch(getattr(self, name))
        except ImportError:  # pragma: no cover - torch is a dependency
            pass

    def reset(self) -> None:
        """RSI for every world, then a fresh observation (no reward)."""
        self._reset(force_all=1)
        self._observe(compute_reward=0)

    def step(self) -> None:
        """One policy step with the actions in ``self.action`` (see the module docstring).

        Two launches: the PD targets, then the rollout's policy step, whose post-step hook
        (:meth:`_after_physics`) advances the reference, observes, rewards and resets, so that on
        CUDA all of it after the targets is one graph (kernels/rollout.py captures its hooks).
        """
        cfg, ro, refs = self.config, self.rollout, self.refs
        W, J = self.world_count, ro.robot.joint_count
        launch(
            apply_action_kernel,
            dim=(W, J),
            inputs=[
                refs.features,
                refs.start,
                refs.length,
                refs.fps,
                cfg.action_scale,
                self.clip,
                self.time,
                self.action,
            ],
            outputs=[ro.control.joint_target],
            device=ro.device,
        )
        ro.step()

    def _after_physics(self, ro) -> None:
        """The rollout's post-step hook (device launches only; captured in its CUDA graph): advance
        the reference time, observe + reward + terminations (+ a_{t-1} <- a_t), RSI of the worlds
        that ended (the reset kernel writes their first observation)."""
        cfg, refs = self.config, self.refs
        launch(
            advance_kernel,
            dim=self.world_count,
            inputs=[refs.length, refs.count, refs.fps, ro.policy_dt, cfg.seed],
            outputs=[self.clip, self.time, self.episode_step, self.rng_counter],
            device=ro.device,
        )
        self._observe(compute_reward=1)
        if cfg.auto_reset:
            self._reset(force_all=0)

    def start_clips(self, clip_ids) -> None:
        """Put world i at the first frame of clip ``clip_ids[i]`` (heading 0, at the origin), then
        observe. For evaluation and rendering: the RSI sampling is bypassed."""
        ids = np.asarray(clip_ids, dtype=np.int32).reshape(-1)
        if ids.shape[0] != self.world_count or ids.min() < 0 or ids.max() >= self.refs.count:
            raise InputError(f"start_clips: need {self.world_count} clip ids in [0, {self.refs.count})")
        self._fixed_clip.assign(ids)
        self.rollout.state.root_pos.zero_()
        self._reset(force_all=1, fixed=True)
        self._observe(compute_reward=0)

    def clear_errors(self) -> None:
        self.error_sum.zero_()
        self.error_count.zero_()

    # -- internals -------------------------------------------------------------------------------
    def _observe(self, compute_reward: int) -> None:
        cfg, ro, refs, st = self.config, self.rollout, self.refs, self.rollout.state
        launch(
            observe_kernel,
            dim=self.world_count,
            inputs=[
                refs.features,
                refs.start,
                refs.length,
                refs.fps,
                cfg.window_frames,
                cfg.window_stride,
                ro.model.actuator_torque_limit,
                self.is_upper,
                cfg.max_episode_steps,
                cfg.max_height_error,
                cfg.max_rot_error,
                cfg.rot_reward_wide,
                self.clip,
                self.time,
                self.episode_step,
                st.root_pos,
                st.root_quat,
                st.root_lin_vel,
                st.root_ang_vel,
                st.joint_q,
                st.joint_qd,
                st.joint_tau,
                self.action,
                ro.contact.nonfoot_contact,
                ro.nan_reset,
                compute_reward,
                self.prev_action,
            ],
            outputs=[
                self.obs,
                self.reward,
                self.reward_terms,
                self.terminated,
                self.termination_cause,
                self.time_out,
                self.error_sum,
                self.error_count,
            ],
            device=ro.device,
        )

    def _reset(self, force_all: int, fixed: bool = False) -> None:
        cfg, ro, refs, st = self.config, self.rollout, self.refs, self.rollout.state
        launch(
            reset_done_kernel,
            dim=self.world_count,
            inputs=[
                refs.features,
                refs.start,
                refs.length,
                refs.count,
                refs.fps,
                cfg.seed,
                cfg.rsi_height_clearance,
                int(cfg.rsi_random_frame and not fixed),
                int(cfg.rsi_random_heading and not fixed),
                cfg.window_frames,
                cfg.window_stride,
                self._fixed_clip,
                int(fixed),
                self.terminated,
                self.time_out,
                force_all,
                self.clip,
                self.time,
                self.episode_step,
                self.rng_counter,
                self.action,
                self.prev_action,
                st.root_pos,
                st.root_quat,
                st.root_lin_vel,
                st.root_ang_vel,
                st.joint_q,
                st.joint_qd,
                ro.control.joint_target,
            ],
            outputs=[self.reset_mask, self.obs],
            device=ro.device,
        )
        ro.randomization.resample(self.reset_mask)
        ro.forget_worlds(self.reset_mask)
        ro.refresh_observables()
