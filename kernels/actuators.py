"""PD position actuators with a torque-speed envelope and an optional action delay (one Warp module).

Per hinge j of world w (parameters per world, ``model.actuator_*[w % W_field, j]``):

    tau_pd = kp (q_target - q) - kd qd                                           (1)

Torque-speed envelope (a DC motor's linear torque-speed curve, mirrored for braking):

    tau_max = tau_peak                                  if tau_pd * qd <= 0       (2a)
              (braking / decelerating, or at rest: the full peak torque)
    tau_max = tau_peak * max(0, 1 - |qd| / max_speed)   if tau_pd * qd > 0        (2b)
              (motoring: torque and velocity of the same sign; zero at the no-load speed)
    tau     = clip(tau_pd, -tau_max, tau_max)                                    (3)

A non-positive ``max_speed`` switches the envelope off (tau_max = tau_peak always).

The integrator treats the PD velocity term implicitly (MuJoCo implicitfast): it needs
d tau / d qd = -kd where (3) does not clip, and 0 where it clips; the kernel writes that
effective gain to ``model.scratch_dof_kd``.

Action delay: ``control.target_history`` is a ring buffer of the last ``max_action_delay + 1``
targets per world. Each physics step writes ``control.joint_target`` into slot ``head`` and reads
the target written ``d = model.action_delay_steps[w]`` steps ago, slot ``(head - d) mod K``; then
``head`` advances. With d = 0 the current target is used. After a reset, refill the buffer with
:func:`reset_target_history` so the robot does not chase the previous episode's targets.
"""

from __future__ import annotations

import warp as wp

from robotmdm.kernels.warp_util import launch

# Forward simulation only (PPO needs no gradients): skipping the adjoints halves the compile time.
wp.set_module_options({"enable_backward": False})


@wp.func
def torque_speed_limit(tau: float, qd: float, tau_peak: float, max_speed: float):
    """Largest admissible |tau| [N m] for torque ``tau`` at speed ``qd``, eqs. (2a)-(2b)."""
    limit = tau_peak
    if max_speed > 0.0 and tau * qd > 0.0:
        limit = tau_peak * wp.max(0.0, 1.0 - wp.abs(qd) / max_speed)
    return limit


@wp.func
def actuator_torque_world(
    worldid: int,
    jointid: int,
    # Model:
    actuator_kp: wp.array2d(dtype=float),
    actuator_kd: wp.array2d(dtype=float),
    actuator_torque_limit: wp.array2d(dtype=float),
    actuator_max_speed: wp.array2d(dtype=float),
    action_delay_steps: wp.array(dtype=wp.int32),
    # State in:
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    # Inputs:
    joint_target_in: wp.array2d(dtype=float),
    history_head_in: wp.array(dtype=wp.int32),
    # Outputs:
    target_history_out: wp.array3d(dtype=float),
    joint_tau_out: wp.array2d(dtype=float),
    dof_kd_out: wp.array2d(dtype=float),
):
    """Eqs. (1)-(3) and the delay ring buffer for hinge ``jointid`` of world ``worldid``: writes the
    target into slot ``head``, reads the delayed one, writes tau and the effective implicit gain."""
    K = target_history_out.shape[1]
    head = history_head_in[worldid]
    target_history_out[worldid, head, jointid] = joint_target_in[worldid, jointid]
    delay = wp.clamp(action_delay_steps[worldid % action_delay_steps.shape[0]], 0, K - 1)
    target = target_history_out[worldid, (head - delay + K) % K, jointid]

    kp = actuator_kp[worldid % actuator_kp.shape[0], jointid]
    kd = actuator_kd[worldid % actuator_kd.shape[0], jointid]
    tau_peak = actuator_torque_limit[worldid % actuator_torque_limit.shape[0], jointid]
    max_speed = actuator_max_speed[worldid % actuator_max_speed.shape[0], jointid]
    q = joint_q_in[worldid, jointid]
    qd = joint_qd_in[worldid, jointid]

    tau_pd = kp * (target - q) - kd * qd  # (1)
    limit = torque_speed_limit(tau_pd, qd, tau_peak, max_speed)  # (2)
    tau = wp.clamp(tau_pd, -limit, limit)  # (3)
    kd_eff = kd
    if wp.abs(tau_pd) > limit:
        kd_eff = 0.0
    joint_tau_out[worldid, jointid] = tau
    dof_kd_out[worldid, jointid] = kd_eff


@wp.kernel
def actuator_torque_kernel(
    # Model:
    actuator_kp: wp.array2d(dtype=float),
    actuator_kd: wp.array2d(dtype=float),
    actuator_torque_limit: wp.array2d(dtype=float),
    actuator_max_speed: wp.array2d(dtype=float),
    action_delay_steps: wp.array(dtype=wp.int32),
    # State in:
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    # Inputs:
    joint_target_in: wp.array2d(dtype=float),
    history_head_in: wp.array(dtype=wp.int32),
    # Outputs:
    target_history_out: wp.array3d(dtype=float),
    joint_tau_out: wp.array2d(dtype=float),
    dof_kd_out: wp.array2d(dtype=float),
):
    worldid, jointid = wp.tid()
    actuator_torque_world(
        worldid, jointid, actuator_kp, actuator_kd, actuator_torque_limit, actuator_max_speed, action_delay_steps,
        joint_q_in, joint_qd_in, joint_target_in, history_head_in, target_history_out, joint_tau_out, dof_kd_out,
    )  # fmt: skip


@wp.kernel
def advance_history_kernel(history_len: int, history_head: wp.array(dtype=wp.int32)):
    worldid = wp.tid()
    history_head[worldid] = (history_head[worldid] + 1) % history_len


@wp.kernel
def reset_history_kernel(
    # Inputs:
    world_mask: wp.array(dtype=wp.int32),
    use_mask: int,
    joint_target_in: wp.array2d(dtype=float),
    # Outputs:
    target_history_out: wp.array3d(dtype=float),
):
    worldid, slot, jointid = wp.tid()
    if use_mask != 0:
        if world_mask[worldid] == 0:
            return
    target_history_out[worldid, slot, jointid] = joint_target_in[worldid, jointid]


def compute_actuator_torques(model, state, control, tau_out=None) -> None:
    """Actuator torques [N m] for ``state`` and ``control`` into ``tau_out`` (default
    ``state.joint_tau``), shape (W, J); advances the delay ring buffer by one physics step."""
    tau_out = state.joint_tau if tau_out is None else tau_out
    W, J = model.world_count, model.joint_count
    launch(
        actuator_torque_kernel,
        dim=(W, J),
        inputs=[
            model.actuator_kp,
            model.actuator_kd,
            model.actuator_torque_limit,
            model.actuator_max_speed,
            model.action_delay_steps,
            state.joint_q,
            state.joint_qd,
            control.joint_target,
            control.history_head,
        ],
        outputs=[control.target_history, tau_out, model.scratch_dof_kd],
        device=model.device,
    )
    launch(
        advance_history_kernel,
        dim=W,
        inputs=[control.target_history.shape[1], control.history_head],
        device=model.device,
    )


def reset_target_history(control, world_mask=None) -> None:
    """Fill the delay buffer of the worlds with ``world_mask[w] != 0`` (int32 array (W,); None: all
    worlds) with their current ``control.joint_target``."""
    W, K, J = control.target_history.shape
    device = control.target_history.device
    mask = world_mask if world_mask is not None else wp.zeros(1, dtype=wp.int32, device=device)
    launch(
        reset_history_kernel,
        dim=(W, K, J),
        inputs=[mask, 1 if world_mask is not None else 0, control.joint_target],
        outputs=[control.target_history],
        device=device,
    )
