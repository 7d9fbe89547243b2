"""Semi-implicit Euler with implicit velocity terms (MuJoCo's ``implicitfast``), one Warp module.

One physics step of length dt, per world (one thread per world for the dynamics):

    tau    = actuators(q, qd, q_target)                     (kernels/actuators.py, eqs. 1-3)
    K_d    = diag(kd_eff + damping + kd_lim)                 velocity derivatives, hinges only
    K_l    = diag(ke_lim)  for hinges beyond a limit, else 0
    (M + dt K_d + dt^2 K_l) qdd = tau + f_applied + tau_lim - bias(q, qd) - dt K_l qd      (4)
    qd'    = qd + dt qdd                                                                (5)
    q'     = q + dt qd'  (hinges, root position);  quat' = quat * exp(dt w_body' / 2)     (6)

(4) is the linearisation of the forces at the end of the step in the velocity (damping, PD
velocity term: as implicitfast, whose D = d qfrc / d qd is diagonal here) and, for the joint-limit
springs, in the position q + dt qd' as well, which makes the stiff limit springs stable at any dt.
``bias`` (kernels/dynamics.py) holds Coriolis, centrifugal, gravity (from the MJCF, (0, 0, -9.81)
m/s^2, ``model.gravity``), the passive damping force damping * qd and minus the external body
wrenches; M holds the armature. With dt = 0, (4) is the explicit forward dynamics, MuJoCo's
``mj_forward`` ``qacc``.

Joint limits: one-sided penalty springs, active only beyond a limit:
    tau_lim = ke_lim (lower - q) - kd_lim qd   if q < lower
    tau_lim = ke_lim (upper - q) - kd_lim qd   if q > upper
with ke_lim = ``model.joint_limit_ke`` [N m/rad], kd_lim = ``model.joint_limit_kd`` [N m s/rad].

Phases (each graph capturable: no host syncs, no allocations):

1. :func:`robotmdm.kernels.dynamics.compute_body_kinematics` (state_in): body_q / body_qd /
   body_com_world, which contact and observations read.
2. Contact hook: ``contact_fn(model, state_in)`` adds contact wrenches into
   ``state_in.body_f_ext`` (the caller zeroes it, ``state_in.clear_forces()``, and may add
   disturbance wrenches before calling step).
3. :func:`compute_dynamics_and_integrate`: actuators, CRBA + RNEA, Cholesky solve of (4),
   integration (5)-(6) into state_out ('dense'; 'tree', the CPU default: one kernel with the
   actuators, M on the tree's sparsity, L^T D L, see :data:`SOLVERS`).

:func:`physics_step_fused_kernel` is the CPU rollout's physics step: phases 1-3 (with ground contact
and pushes) in one thread per world, one launch per step.

:func:`step` runs the three; then swap ``state_in, state_out``. Note that after step the body_*
fields of state_out are not updated yet (the next step's phase 1 does it); call
``compute_body_kinematics(model, state_out)`` if you need them at once.
"""

from __future__ import annotations

import warp as wp

from robotmdm.kernels.actuators import actuator_torque_world, compute_actuator_torques
from robotmdm.kernels.contact import ground_contact_shape
from robotmdm.kernels.dynamics import (
    body_kinematics_world,
    cholesky_solve_world,
    compute_body_kinematics,
    crba_tree_world,
    ldl_tree_solve_world,
    mass_matrix_and_bias_world,
    rnea_bias_world,
)
from robotmdm.kernels.randomization import push_world
from robotmdm.kernels.warp_util import launch

# Forward simulation only (PPO needs no gradients): skipping the adjoints halves the compile time.
wp.set_module_options({"enable_backward": False})


@wp.func
def implicit_system_world(
    worldid: int,
    dt: float,
    limit_ke: float,
    limit_kd: float,
    # Model:
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    joint_damping: wp.array2d(dtype=float),
    dof_kd: wp.array2d(dtype=float),
    # State in:
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    joint_tau_in: wp.array2d(dtype=float),
    dof_f_applied_in: wp.array2d(dtype=float),
    bias_in: wp.array2d(dtype=float),
    # Scratch (world index last):
    system: wp.array3d(dtype=float),
    solution: wp.array2d(dtype=float),
):
    """Right-hand side of (4) into ``solution`` and the implicit terms dt K_d + dt^2 K_l onto the
    diagonal of ``system`` (which holds M on entry)."""
    D = system.shape[0]
    for i in range(D):
        solution[i, worldid] = dof_f_applied_in[worldid, i] - bias_in[worldid, i]
    dw = worldid % joint_damping.shape[0]
    for jointid in range(D - 6):
        dofid = jointid + 6
        q = joint_q_in[worldid, jointid]
        qd = joint_qd_in[worldid, jointid]
        kd = dof_kd[worldid, jointid] + joint_damping[dw, jointid]
        rhs = joint_tau_in[worldid, jointid]
        lower = joint_lower[jointid]
        upper = joint_upper[jointid]
        ke = 0.0
        if q < lower:
            ke = limit_ke
            kd += limit_kd
            rhs += limit_ke * (lower - q) - limit_kd * qd
        elif q > upper:
            ke = limit_ke
            kd += limit_kd
            rhs += limit_ke * (upper - q) - limit_kd * qd
        rhs -= dt * ke * qd
        system[dofid, dofid, worldid] = system[dofid, dofid, worldid] + dt * kd + dt * dt * ke
        solution[dofid, worldid] = solution[dofid, worldid] + rhs


@wp.func
def integrate_world(
    worldid: int,
    dt: float,
    # Scratch (world index last): the solution qdd of (4).
    solution: wp.array2d(dtype=float),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    # State out:
    qacc_out: wp.array2d(dtype=float),
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=float),
    joint_qd_out: wp.array2d(dtype=float),
):
    """qacc = qdd, then the integration (5)-(6) of one world."""
    D = solution.shape[0]
    for i in range(D):
        qacc_out[worldid, i] = solution[i, worldid]

    # Integration (5)-(6).
    v = root_lin_vel_in[worldid] + dt * wp.vec3(qacc_out[worldid, 0], qacc_out[worldid, 1], qacc_out[worldid, 2])
    w = root_ang_vel_in[worldid] + dt * wp.vec3(qacc_out[worldid, 3], qacc_out[worldid, 4], qacc_out[worldid, 5])
    root_lin_vel_out[worldid] = v
    root_ang_vel_out[worldid] = w
    root_pos_out[worldid] = root_pos_in[worldid] + dt * v
    rot = root_quat_in[worldid]
    speed = wp.length(w)
    if speed > 1.0e-9:
        rot = rot * wp.quat_from_axis_angle(w / speed, speed * dt)
    root_quat_out[worldid] = wp.normalize(rot)
    for jointid in range(D - 6):
        qd_new = joint_qd_in[worldid, jointid] + dt * qacc_out[worldid, jointid + 6]
        joint_qd_out[worldid, jointid] = qd_new
        joint_q_out[worldid, jointid] = joint_q_in[worldid, jointid] + dt * qd_new


@wp.kernel
def dynamics_integrate_kernel(
    dt: float,
    limit_ke: float,
    limit_kd: float,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    dof_kd: wp.array2d(dtype=float),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    joint_tau_in: wp.array2d(dtype=float),
    dof_f_applied_in: wp.array2d(dtype=float),
    # Scratch (world index last, see sim_model.world_minor):
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    system: wp.array3d(dtype=float),
    solution: wp.array2d(dtype=float),
    # State out:
    bias_out: wp.array2d(dtype=float),
    qacc_out: wp.array2d(dtype=float),
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=float),
    joint_qd_out: wp.array2d(dtype=float),
):
    """The dense path (CUDA): M (full, CRBA) straight into the system matrix of (4), the implicit
    terms on its diagonal, dense Cholesky solve, integration."""
    worldid = wp.tid()
    mass_matrix_and_bias_world(
        worldid, body_parent, joint_axis, joint_anchor, gravity, body_mass, body_inertia, body_iquat,
        joint_damping, joint_armature, root_lin_vel_in, root_ang_vel_in, joint_qd_in, body_q_in, body_qd_in,
        body_com_world_in, body_f_ext_in, dof_ang, dof_lin, body_vec, body_cmass, body_cinertia, system, bias_out,
    )  # fmt: skip
    implicit_system_world(
        worldid, dt, limit_ke, limit_kd, joint_lower, joint_upper, joint_damping, dof_kd, joint_q_in, joint_qd_in,
        joint_tau_in, dof_f_applied_in, bias_out, system, solution,
    )  # fmt: skip
    cholesky_solve_world(worldid, system, solution)
    integrate_world(
        worldid, dt, solution, root_pos_in, root_quat_in, root_lin_vel_in, root_ang_vel_in, joint_q_in, joint_qd_in,
        qacc_out, root_pos_out, root_quat_out, root_lin_vel_out, root_ang_vel_out, joint_q_out, joint_qd_out,
    )  # fmt: skip


@wp.func
def actuate_dynamics_integrate_tree_world(
    worldid: int,
    dt: float,
    limit_ke: float,
    limit_kd: float,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    actuator_kp: wp.array2d(dtype=float),
    actuator_kd: wp.array2d(dtype=float),
    actuator_torque_limit: wp.array2d(dtype=float),
    actuator_max_speed: wp.array2d(dtype=float),
    action_delay_steps: wp.array(dtype=wp.int32),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Control:
    joint_target_in: wp.array2d(dtype=float),
    dof_f_applied_in: wp.array2d(dtype=float),
    history_head_io: wp.array(dtype=wp.int32),
    target_history_io: wp.array3d(dtype=float),
    # Scratch (world index last, see sim_model.world_minor):
    dof_kd: wp.array2d(dtype=float),
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    system: wp.array3d(dtype=float),
    solution: wp.array2d(dtype=float),
    # State out:
    joint_tau_out: wp.array2d(dtype=float),
    bias_out: wp.array2d(dtype=float),
    qacc_out: wp.array2d(dtype=float),
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=float),
    joint_qd_out: wp.array2d(dtype=float),
):
    """The tree path (CPU), one thread per world: the actuators of every hinge (eqs. 1-3 of
    actuators.py, the delay buffer advanced), RNEA, M on the tree's sparsity only (CRBA), the
    implicit terms, the tree-sparse L^T D L solve of (4), integration. Same equations as the
    actuator kernel followed by :func:`dynamics_integrate_kernel`; the factorisation differs only in
    float rounding (it skips the structural zeros)."""
    J = joint_q_in.shape[1]
    for jointid in range(J):
        actuator_torque_world(
            worldid, jointid, actuator_kp, actuator_kd, actuator_torque_limit, actuator_max_speed,
            action_delay_steps, joint_q_in, joint_qd_in, joint_target_in, history_head_io, target_history_io,
            joint_tau_out, dof_kd,
        )  # fmt: skip
    history_head_io[worldid] = (history_head_io[worldid] + 1) % target_history_io.shape[1]
    rnea_bias_world(
        worldid, body_parent, joint_axis, joint_anchor, gravity, body_mass, body_inertia, body_iquat,
        joint_damping, root_lin_vel_in, joint_qd_in, body_q_in, body_qd_in, body_com_world_in, body_f_ext_in,
        dof_ang, dof_lin, body_vec, body_cmass, body_cinertia, bias_out,
    )  # fmt: skip
    crba_tree_world(worldid, body_parent, joint_armature, dof_ang, dof_lin, body_vec, body_cmass, body_cinertia, system)
    implicit_system_world(
        worldid, dt, limit_ke, limit_kd, joint_lower, joint_upper, joint_damping, dof_kd, joint_q_in, joint_qd_in,
        joint_tau_out, dof_f_applied_in, bias_out, system, solution,
    )  # fmt: skip
    ldl_tree_solve_world(worldid, body_parent, system, solution)
    integrate_world(
        worldid, dt, solution, root_pos_in, root_quat_in, root_lin_vel_in, root_ang_vel_in, joint_q_in, joint_qd_in,
        qacc_out, root_pos_out, root_quat_out, root_lin_vel_out, root_ang_vel_out, joint_q_out, joint_qd_out,
    )  # fmt: skip


@wp.kernel(module="unique", enable_backward=False)
def actuate_dynamics_integrate_tree_kernel(
    dt: float,
    limit_ke: float,
    limit_kd: float,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    actuator_kp: wp.array2d(dtype=float),
    actuator_kd: wp.array2d(dtype=float),
    actuator_torque_limit: wp.array2d(dtype=float),
    actuator_max_speed: wp.array2d(dtype=float),
    action_delay_steps: wp.array(dtype=wp.int32),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Control:
    joint_target_in: wp.array2d(dtype=float),
    dof_f_applied_in: wp.array2d(dtype=float),
    history_head_io: wp.array(dtype=wp.int32),
    target_history_io: wp.array3d(dtype=float),
    # Scratch (world index last, see sim_model.world_minor):
    dof_kd: wp.array2d(dtype=float),
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    system: wp.array3d(dtype=float),
    solution: wp.array2d(dtype=float),
    # State out:
    joint_tau_out: wp.array2d(dtype=float),
    bias_out: wp.array2d(dtype=float),
    qacc_out: wp.array2d(dtype=float),
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=float),
    joint_qd_out: wp.array2d(dtype=float),
):
    """One thread per world: :func:`actuate_dynamics_integrate_tree_world` (a Warp module of its own,
    so that CUDA never compiles it)."""
    worldid = wp.tid()
    actuate_dynamics_integrate_tree_world(
        worldid, dt, limit_ke, limit_kd, body_parent, joint_axis, joint_anchor, joint_lower, joint_upper, gravity,
        body_mass, body_inertia, body_iquat, joint_damping, joint_armature, actuator_kp, actuator_kd,
        actuator_torque_limit, actuator_max_speed, action_delay_steps, root_pos_in, root_quat_in, root_lin_vel_in,
        root_ang_vel_in, joint_q_in, joint_qd_in, body_q_in, body_qd_in, body_com_world_in, body_f_ext_in,
        joint_target_in, dof_f_applied_in, history_head_io, target_history_io, dof_kd, dof_ang, dof_lin, body_vec,
        body_cmass, body_cinertia, system, solution, joint_tau_out, bias_out, qacc_out, root_pos_out, root_quat_out,
        root_lin_vel_out, root_ang_vel_out, joint_q_out, joint_qd_out,
    )  # fmt: skip


@wp.kernel(module="unique", enable_backward=False)
def physics_step_fused_kernel(
    # Contact model (contact.GroundContact):
    shape_start: wp.array(dtype=wp.int32),
    point_body: wp.array(dtype=wp.int32),
    point_local: wp.array(dtype=wp.vec3),
    point_radius: wp.array(dtype=wp.float32),
    shape_is_foot: wp.array(dtype=wp.int32),
    shape_friction: wp.array2d(dtype=wp.float32),
    contact_stiffness: float,
    contact_damping: float,
    friction_stiffness: float,
    friction_damping: float,
    contact_margin: float,
    # Pushes (randomization.DomainRandomization; push_enabled 0 switches them off):
    push_enabled: int,
    push_interval: float,
    push_force_lo: float,
    push_force_hi: float,
    push_duration_lo: float,
    push_duration_hi: float,
    # Contact and push state in/out:
    anchor_io: wp.array2d(dtype=wp.vec3),
    anchor_active_io: wp.array2d(dtype=wp.int32),
    push_rng_io: wp.array(dtype=wp.uint32),
    push_timer_io: wp.array(dtype=wp.float32),
    push_left_io: wp.array(dtype=wp.float32),
    push_force_io: wp.array(dtype=wp.vec3),
    push_count_io: wp.array(dtype=wp.int32),
    # Contact outputs:
    shape_contact_out: wp.array2d(dtype=wp.int32),
    nonfoot_contact_out: wp.array(dtype=wp.int32),
    penetration_out: wp.array(dtype=wp.float32),
    # Model (kinematics):
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    body_com: wp.array2d(dtype=wp.vec3),
    dt: float,
    limit_ke: float,
    limit_kd: float,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    actuator_kp: wp.array2d(dtype=float),
    actuator_kd: wp.array2d(dtype=float),
    actuator_torque_limit: wp.array2d(dtype=float),
    actuator_max_speed: wp.array2d(dtype=float),
    action_delay_steps: wp.array(dtype=wp.int32),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Control:
    joint_target_in: wp.array2d(dtype=float),
    dof_f_applied_in: wp.array2d(dtype=float),
    history_head_io: wp.array(dtype=wp.int32),
    target_history_io: wp.array3d(dtype=float),
    # Scratch (world index last, see sim_model.world_minor):
    dof_kd: wp.array2d(dtype=float),
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    system: wp.array3d(dtype=float),
    solution: wp.array2d(dtype=float),
    # State out:
    joint_tau_out: wp.array2d(dtype=float),
    bias_out: wp.array2d(dtype=float),
    qacc_out: wp.array2d(dtype=float),
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=float),
    joint_qd_out: wp.array2d(dtype=float),
):
    """One physics step of one world in one thread (the CPU path): the phases 1-3 of :func:`step`,
    i.e. the body kinematics of state_in (dynamics.body_kinematics_world, into state_in's body_q,
    body_qd, body_com_world), its external wrenches (zeroed, then ground contact shape by shape as
    contact.ground_contact_kernel and the random push as randomization.push_kernel, in that order),
    then actuators, dynamics and integration (:func:`actuate_dynamics_integrate_tree_world`). Warp
    runs the threads of a CPU launch one after the other, so this gives the floats of the separate
    kernels of the tree path."""
    worldid = wp.tid()
    body_kinematics_world(
        worldid, body_parent, body_pos, body_quat, joint_axis, joint_anchor, body_com, root_pos_in, root_quat_in,
        root_lin_vel_in, root_ang_vel_in, joint_q_in, joint_qd_in, body_q_in, body_qd_in, body_com_world_in,
    )  # fmt: skip
    for bodyid in range(body_f_ext_in.shape[1]):
        body_f_ext_in[worldid, bodyid] = wp.spatial_vector()
    nonfoot_contact_out[worldid] = 0
    penetration_out[worldid] = 0.0
    for shapeid in range(shape_contact_out.shape[1]):
        ground_contact_shape(
            worldid, shapeid, shape_start, point_body, point_local, point_radius, shape_is_foot, shape_friction,
            contact_stiffness, contact_damping, friction_stiffness, friction_damping, contact_margin, body_q_in,
            body_qd_in, anchor_io, anchor_active_io, body_f_ext_in, shape_contact_out, nonfoot_contact_out,
            penetration_out,
        )  # fmt: skip
    if push_enabled != 0:
        push_world(
            worldid, dt, push_interval, push_force_lo, push_force_hi, push_duration_lo, push_duration_hi, 0,
            push_rng_io, push_timer_io, push_left_io, push_force_io, push_count_io, body_f_ext_in,
        )  # fmt: skip
    actuate_dynamics_integrate_tree_world(
        worldid, dt, limit_ke, limit_kd, body_parent, joint_axis, joint_anchor, joint_lower, joint_upper, gravity,
        body_mass, body_inertia, body_iquat, joint_damping, joint_armature, actuator_kp, actuator_kd,
        actuator_torque_limit, actuator_max_speed, action_delay_steps, root_pos_in, root_quat_in, root_lin_vel_in,
        root_ang_vel_in, joint_q_in, joint_qd_in, body_q_in, body_qd_in, body_com_world_in, body_f_ext_in,
        joint_target_in, dof_f_applied_in, history_head_io, target_history_io, dof_kd, dof_ang, dof_lin, body_vec,
        body_cmass, body_cinertia, system, solution, joint_tau_out, bias_out, qacc_out, root_pos_out, root_quat_out,
        root_lin_vel_out, root_ang_vel_out, joint_q_out, joint_qd_out,
    )  # fmt: skip


SOLVERS = ("auto", "dense", "tree")
"""Dynamics paths of :func:`compute_dynamics_and_integrate`: 'dense' (actuator kernel, full M, dense
Cholesky: the CUDA path), 'tree' (one kernel: actuators, M on the tree's sparsity, L^T D L: the CPU
path), 'auto' (tree on the CPU, dense on CUDA)."""


def resolve_solver(solver: str, device) -> str:
    """'dense' or 'tree' for ``solver`` (one of :data:`SOLVERS`) on ``device``."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if solver == "auto":
        return "tree" if wp.get_device(device).is_cpu else "dense"
    return solver


def compute_dynamics_and_integrate(model, state_in, state_out, control, dt: float, solver: str = "auto") -> None:
    """Phase 3 of :func:`step`: actuator torques (into ``state_out.joint_tau``), M (into the scratch
    system matrix) and bias (``state_out.bias``), solve (4) (``state_out.qacc``) and integrate into
    ``state_out``. Needs ``compute_body_kinematics(model, state_in)`` first. ``state_in`` and
    ``state_out`` must be different objects. ``solver``: see :data:`SOLVERS` (the two paths agree to
    float rounding). Graph capturable."""
    if state_in is state_out:
        raise ValueError("compute_dynamics_and_integrate: state_in and state_out must differ")
    if resolve_solver(solver, model.device) == "tree":
        _launch_tree(model, state_in, state_out, control, dt)
        return
    compute_actuator_torques(model, state_in, control, tau_out=state_out.joint_tau)
    launch(
        dynamics_integrate_kernel,
        dim=model.world_count,
        inputs=[
            float(dt),
            model.joint_limit_ke,
            model.joint_limit_kd,
            model.body_parent,
            model.joint_axis,
            model.joint_anchor,
            model.joint_lower,
            model.joint_upper,
            model.gravity,
            model.body_mass,
            model.body_inertia,
            model.body_iquat,
            model.joint_damping,
            model.joint_armature,
            model.scratch_dof_kd,
            state_in.root_pos,
            state_in.root_quat,
            state_in.root_lin_vel,
            state_in.root_ang_vel,
            state_in.joint_q,
            state_in.joint_qd,
            state_in.body_q,
            state_in.body_qd,
            state_in.body_com_world,
            state_in.body_f_ext,
            state_out.joint_tau,
            control.dof_f_applied,
            model.scratch_dof_ang,
            model.scratch_dof_lin,
            model.scratch_body_vec,
            model.scratch_body_mass,
            model.scratch_body_inertia,
            model.scratch_mass,
            model.scratch_solution,
        ],
        outputs=[
            state_out.bias,
            state_out.qacc,
            state_out.root_pos,
            state_out.root_quat,
            state_out.root_lin_vel,
            state_out.root_ang_vel,
            state_out.joint_q,
            state_out.joint_qd,
        ],
        device=model.device,
    )


def _launch_tree(model, state_in, state_out, control, dt: float) -> None:
    launch(
        actuate_dynamics_integrate_tree_kernel,
        dim=model.world_count,
        inputs=[
            float(dt), model.joint_limit_ke, model.joint_limit_kd, model.body_parent, model.joint_axis,
            model.joint_anchor, model.joint_lower, model.joint_upper, model.gravity, model.body_mass,
            model.body_inertia, model.body_iquat, model.joint_damping, model.joint_armature, model.actuator_kp,
            model.actuator_kd, model.actuator_torque_limit, model.actuator_max_speed, model.action_delay_steps,
            state_in.root_pos, state_in.root_quat, state_in.root_lin_vel, state_in.root_ang_vel, state_in.joint_q,
            state_in.joint_qd, state_in.body_q, state_in.body_qd, state_in.body_com_world, state_in.body_f_ext,
            control.joint_target, control.dof_f_applied, control.history_head, control.target_history,
            model.scratch_dof_kd, model.scratch_dof_ang, model.scratch_dof_lin, model.scratch_body_vec,
            model.scratch_body_mass, model.scratch_body_inertia, model.scratch_mass, model.scratch_solution,
        ],
        outputs=[
            state_out.joint_tau, state_out.bias, state_out.qacc, state_out.root_pos, state_out.root_quat,
            state_out.root_lin_vel, state_out.root_ang_vel, state_out.joint_q, state_out.joint_qd,
        ],
        device=model.device,
    )  # fmt: skip


def step(model, state_in, state_out, control, dt: float, contact_fn=None, solver: str = "auto") -> None:
    """Advance every world by one physics step of ``dt`` [s] from ``state_in`` into ``state_out``.

    Args:
        model: :class:`robotmdm.kernels.sim_model.Model`.
        state_in: current state; its body_* fields are recomputed and its ``body_f_ext`` is used
            as given (zero it and add disturbances before calling).
        state_out: receives the next state (a different State of the same model).
        control: joint targets (and optional generalised forces); its delay buffer advances.
        dt: step length [s] (the MJCF's is ``model.timestep`` = 0.004).
        contact_fn: optional ``contact_fn(model, state_in)`` run between the body kinematics and
            the dynamics; it must ADD its wrenches into ``state_in.body_f_ext`` (force [N],
            torque about the body frame origin [N m], world frame). None: no contact.
        solver: 'auto', 'dense' or 'tree' (:data:`SOLVERS`).

    Graph capturable (if contact_fn is). Swap the states afterwards.
    """
    compute_body_kinematics(model, state_in)
    if contact_fn is not None:
        contact_fn(model, state_in)
    compute_dynamics_and_integrate(model, state_in, state_out, control, dt, solver)
