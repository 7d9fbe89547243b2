"""Floating-base articulated dynamics in reduced coordinates (CRBA + RNEA + Cholesky or tree L^T D L).

Choice: the joint-space mass matrix M(q) is built explicitly with the composite-rigid-body
algorithm (CRBA) and the bias forces with the recursive Newton-Euler algorithm (RNEA, qdd = 0);
the system is then solved with a dense Cholesky factorisation, one thread per world (D = 26, so
a 26 x 26 factorisation is ~3k flops). We do not use the articulated-body algorithm (ABA) because
the integrator (MuJoCo implicitfast) solves (M + dt (Kd + D) + dt^2 K_lim) qdd = rhs: the implicit
velocity terms must be added to M itself, which ABA never forms; CRBA gives M directly and its
result is compared entry by entry with MuJoCo's ``mj_fullM``. Two solves of the same system:
:func:`cholesky_solve_world` (dense, the CUDA path: regular loops, coalesced) and
:func:`ldl_tree_solve_world` (Featherstone's L^T D L on the tree's sparsity, with
:func:`crba_tree_world` writing only the ancestor entries: the CPU path, ~1/4 of the work).

Free-joint convention (MuJoCo's): qpos = (root position, root quaternion), qd[0:3] = world-frame
linear velocity of the root origin, qd[3:6] = angular velocity in the root body frame. Armature
adds to the hinge diagonal of M, joint damping is a passive force -damping * qd (part of the bias).

Spatial algebra. All spatial quantities are expressed with world-aligned axes about the point
O = the current root origin (a fixed point of space at this instant; using it instead of the world
origin keeps float32 precise far from the origin). Motion vectors are (w, v_O), force vectors
(n_O, f); the pairing is w.n + v.f.

* Motion subspace (``cdof``) of each dof: root linear i: (0, e_i); root angular i: (R0 e_i, 0);
  hinge with world axis a through world point p: (a, (p - O) x a).
* Body spatial inertia about O from mass m, h = m (c - O) and rotational inertia I_O about O:
  I * (w, v) = (I_O w + h x v, m v - h x w), with I_O = I_c + m (|c|^2 1 - c c^T) (parallel axes).
  Sums of spatial inertias are sums of (m, h, I_O): the composite inertia of a subtree.
* Cross products: (w, v) xm (w', v') = (w x w', w x v' + v x w'); (w, v) xf (n, f) =
  (w x n + v x f, w x f).
* RNEA with qdd = 0: A_root = (0, -g) + (0, v_root x w_root) (the time derivative of the root's
  angular cdof; the linear cdofs (0, e_i) are constant); A_b = A_parent + V_b xm (S_b qd_b);
  F_b = I_b A_b + V_b xf (I_b V_b) - F_ext,b; F_parent += F_b; bias_i = S_i . F_body(i).
* CRBA: for dof i of body b, F = Ic_b S_i; M[i, k] = S_k . F for every dof k of b (k <= i) and of
  b's ancestors.

Everything here runs one thread per world. Memory layout: the per-world work arrays (cdofs,
spatial vectors, composite inertias, the 26 x 26 system) are indexed with the world LAST; on CUDA
the world is then the fastest-varying address, so the 32 threads of a warp (32 worlds) read and
write one 128-byte line per access instead of 32 lines (the factorisation's ~6k accesses per
world dominate the step); on the CPU they are views of world-major allocations, which keeps one
thread's data contiguous (``sim_model.world_minor``). Phases (public, see ``integrator.step``):
:func:`compute_body_kinematics` (body_q, body_qd, body_com_world of a state), then the contact
hook fills ``state.body_f_ext``, then ``integrator.compute_dynamics_and_integrate``.
"""

from __future__ import annotations

import warp as wp

from robotmdm.kernels.warp_util import launch

# Forward simulation only (PPO needs no gradients): skipping the adjoints halves the compile time.
wp.set_module_options({"enable_backward": False})

# Slots of model.scratch_body_vec (W, B, 8) vec3.
V_ANG = 0  # body spatial velocity, angular [rad/s]
V_LIN = 1  # body spatial velocity, linear at O [m/s]
A_ANG = 2  # bias acceleration, angular [rad/s^2]
A_LIN = 3  # bias acceleration, linear at O [m/s^2]
F_ANG = 4  # RNEA force, moment about O [N m]
F_LIN = 5  # RNEA force, force [N]
H_VEC = 6  # composite first mass moment m (c - O) [kg m]


@wp.func
def body_dof_begin(bodyid: int):
    """First dof of a body: the root owns dofs 0..5, body b >= 1 owns dof b + 5."""
    if bodyid == 0:
        return 0
    return bodyid + 5


@wp.func
def body_dof_end(bodyid: int):
    if bodyid == 0:
        return 6
    return bodyid + 6


@wp.func
def inertia_mul(m: float, h: wp.vec3, inertia: wp.mat33, w: wp.vec3, v: wp.vec3):
    """Spatial inertia (m, h, I_O) times motion (w, v) -> force (moment about O, force)."""
    return inertia * w + wp.cross(h, v), m * v - wp.cross(h, w)


@wp.func
def hinge_transform(
    parent_tf: wp.transform, body_pos: wp.vec3, body_quat: wp.quat, axis: wp.vec3, anchor: wp.vec3, q: float
):
    """World transform of a body moved by a hinge (angle q [rad] about ``axis`` through ``anchor``,
    both in the body frame) from its parent's world transform (see robot/kinematics.py)."""
    pq = wp.transform_get_rotation(parent_tf)
    qf = pq * body_quat
    qj = wp.quat_from_axis_angle(axis, q)
    offset = anchor - wp.quat_rotate(qj, anchor)
    pos = wp.transform_get_translation(parent_tf) + wp.quat_rotate(pq, body_pos) + wp.quat_rotate(qf, offset)
    return wp.transform(pos, wp.normalize(qf * qj))


@wp.func
def body_kinematics_world(
    worldid: int,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    body_com: wp.array2d(dtype=wp.vec3),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    # State out:
    body_q_out: wp.array2d(dtype=wp.transform),
    body_qd_out: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_out: wp.array2d(dtype=wp.vec3),
):
    """Body world transforms, body-origin velocities (linear, angular) and CoMs of one world."""
    comw = worldid % body_com.shape[0]
    r0 = wp.normalize(root_quat_in[worldid])
    x0 = root_pos_in[worldid]
    tf0 = wp.transform(x0, r0)
    body_q_out[worldid, 0] = tf0
    body_qd_out[worldid, 0] = wp.spatial_vector(root_lin_vel_in[worldid], wp.quat_rotate(r0, root_ang_vel_in[worldid]))
    body_com_world_out[worldid, 0] = wp.transform_point(tf0, body_com[comw, 0])
    for bodyid in range(1, body_parent.shape[0]):
        parentid = body_parent[bodyid]
        jointid = bodyid - 1
        ptf = body_q_out[worldid, parentid]
        tf = hinge_transform(
            ptf,
            body_pos[bodyid],
            body_quat[bodyid],
            joint_axis[jointid],
            joint_anchor[jointid],
            joint_q_in[worldid, jointid],
        )
        body_q_out[worldid, bodyid] = tf
        x = wp.transform_get_translation(tf)
        rot = wp.transform_get_rotation(tf)
        pqd = body_qd_out[worldid, parentid]
        pv = wp.spatial_top(pqd)
        pw = wp.spatial_bottom(pqd)
        a = wp.quat_rotate(rot, joint_axis[jointid])
        p = x + wp.quat_rotate(rot, joint_anchor[jointid])
        wj = a * joint_qd_in[worldid, jointid]
        # v_origin = v_parent_origin + w_p x (x - x_p) + (a qd) x (x - p)
        v = pv + wp.cross(pw, x - wp.transform_get_translation(ptf)) + wp.cross(wj, x - p)
        body_qd_out[worldid, bodyid] = wp.spatial_vector(v, pw + wj)
        body_com_world_out[worldid, bodyid] = wp.transform_point(tf, body_com[comw, bodyid])


@wp.kernel
def body_kinematics_kernel(
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    body_pos: wp.array(dtype=wp.vec3),
    body_quat: wp.array(dtype=wp.quat),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    body_com: wp.array2d(dtype=wp.vec3),
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=float),
    joint_qd_in: wp.array2d(dtype=float),
    # State out:
    body_q_out: wp.array2d(dtype=wp.transform),
    body_qd_out: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_out: wp.array2d(dtype=wp.vec3),
):
    worldid = wp.tid()
    body_kinematics_world(
        worldid,
        body_parent,
        body_pos,
        body_quat,
        joint_axis,
        joint_anchor,
        body_com,
        root_pos_in,
        root_quat_in,
        root_lin_vel_in,
        root_ang_vel_in,
        joint_q_in,
        joint_qd_in,
        body_q_out,
        body_qd_out,
        body_com_world_out,
    )


def compute_body_kinematics(model, state) -> None:
    """Fill ``state.body_q``, ``state.body_qd`` and ``state.body_com_world`` from the state's
    generalised coordinates and velocities (one thread per world). Graph capturable."""
    launch(
        body_kinematics_kernel,
        dim=model.world_count,
        inputs=[
            model.body_parent,
            model.body_pos,
            model.body_quat,
            model.joint_axis,
            model.joint_anchor,
            model.body_com,
            state.root_pos,
            state.root_quat,
            state.root_lin_vel,
            state.root_ang_vel,
            state.joint_q,
            state.joint_qd,
        ],
        outputs=[state.body_q, state.body_qd, state.body_com_world],
        device=model.device,
    )


@wp.func
def rnea_bias_world(
    worldid: int,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    # State in:
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Scratch (world index last, see sim_model.world_minor):
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    # Outputs:
    bias_out: wp.array2d(dtype=float),
):
    """bias(q, qd) (RNEA, damping included) of one world, the motion subspaces (cdof) and the
    composite inertias (m, h, I_O) of every subtree, which the CRBA reads."""
    B = body_parent.shape[0]
    mw = worldid % body_mass.shape[0]
    iw = worldid % body_inertia.shape[0]
    qw = worldid % body_iquat.shape[0]
    tf0 = body_q_in[worldid, 0]
    origin = wp.transform_get_translation(tf0)
    r0 = wp.transform_get_rotation(tf0)

    # Motion subspaces of the root (0, e_i) and (R0 e_i, 0).
    zero = wp.vec3(0.0, 0.0, 0.0)
    for i in range(3):
        e = wp.vec3(0.0, 0.0, 0.0)
        e[i] = 1.0
        dof_ang[i, worldid] = zero
        dof_lin[i, worldid] = e
        dof_ang[3 + i, worldid] = wp.quat_rotate(r0, e)
        dof_lin[3 + i, worldid] = zero

    # Forward pass: cdof, spatial velocities about O, single-body inertias, bias accelerations.
    gvec = gravity[worldid % gravity.shape[0]]
    for bodyid in range(B):
        tf = body_q_in[worldid, bodyid]
        x = wp.transform_get_translation(tf)
        rot = wp.transform_get_rotation(tf)
        bqd = body_qd_in[worldid, bodyid]
        w = wp.spatial_bottom(bqd)
        vO = wp.spatial_top(bqd) + wp.cross(w, origin - x)  # velocity of the body point at O
        body_vec[bodyid, V_ANG, worldid] = w
        body_vec[bodyid, V_LIN, worldid] = vO

        m = body_mass[mw, bodyid]
        c = body_com_world_in[worldid, bodyid] - origin
        Rr = wp.quat_to_matrix(rot * body_iquat[qw, bodyid])
        Ic = Rr * wp.diag(body_inertia[iw, bodyid]) * wp.transpose(Rr)
        I_O = Ic + m * (wp.dot(c, c) * wp.identity(n=3, dtype=float) - wp.outer(c, c))
        h = m * c
        body_cmass[bodyid, worldid] = m
        body_vec[bodyid, H_VEC, worldid] = h
        body_cinertia[bodyid, worldid] = I_O

        if bodyid == 0:
            a_ang = zero
            a_lin = -gvec + wp.cross(root_lin_vel_in[worldid], w)
        else:
            parentid = body_parent[bodyid]
            jointid = bodyid - 1
            a = wp.quat_rotate(rot, joint_axis[jointid])
            p = x + wp.quat_rotate(rot, joint_anchor[jointid])
            s_lin = wp.cross(p - origin, a)
            dofid = bodyid + 5
            dof_ang[dofid, worldid] = a
            dof_lin[dofid, worldid] = s_lin
            qd = joint_qd_in[worldid, jointid]
            # A_b = A_p + V_b xm (S qd)
            a_ang = body_vec[parentid, A_ANG, worldid] + wp.cross(w, a) * qd
            a_lin = body_vec[parentid, A_LIN, worldid] + (wp.cross(w, s_lin) + wp.cross(vO, a)) * qd
        body_vec[bodyid, A_ANG, worldid] = a_ang
        body_vec[bodyid, A_LIN, worldid] = a_lin

        # F_b = I A + V xf (I V) - F_ext (F_ext: force f, torque about the body origin -> about O).
        fa_n, fa_f = inertia_mul(m, h, I_O, a_ang, a_lin)
        fv_n, fv_f = inertia_mul(m, h, I_O, w, vO)
        fext = body_f_ext_in[worldid, bodyid]
        f_ext = wp.spatial_top(fext)
        n_ext = wp.spatial_bottom(fext) + wp.cross(x - origin, f_ext)
        body_vec[bodyid, F_ANG, worldid] = fa_n + wp.cross(w, fv_n) + wp.cross(vO, fv_f) - n_ext
        body_vec[bodyid, F_LIN, worldid] = fa_f + wp.cross(w, fv_f) - f_ext

    # Backward pass: accumulate RNEA forces and composite inertias into the parents.
    for k in range(B - 1):
        bodyid = B - 1 - k
        parentid = body_parent[bodyid]
        body_vec[parentid, F_ANG, worldid] = body_vec[parentid, F_ANG, worldid] + body_vec[bodyid, F_ANG, worldid]
        body_vec[parentid, F_LIN, worldid] = body_vec[parentid, F_LIN, worldid] + body_vec[bodyid, F_LIN, worldid]
        body_vec[parentid, H_VEC, worldid] = body_vec[parentid, H_VEC, worldid] + body_vec[bodyid, H_VEC, worldid]
        body_cmass[parentid, worldid] = body_cmass[parentid, worldid] + body_cmass[bodyid, worldid]
        body_cinertia[parentid, worldid] = body_cinertia[parentid, worldid] + body_cinertia[bodyid, worldid]

    # Bias: bias_i = S_i . F_body(i) (+ joint damping).
    dw = worldid % joint_damping.shape[0]
    for bodyid in range(B):
        n = body_vec[bodyid, F_ANG, worldid]
        f = body_vec[bodyid, F_LIN, worldid]
        for dofid in range(body_dof_begin(bodyid), body_dof_end(bodyid)):
            bias = wp.dot(dof_ang[dofid, worldid], n) + wp.dot(dof_lin[dofid, worldid], f)
            if dofid >= 6:
                bias += joint_damping[dw, dofid - 6] * joint_qd_in[worldid, dofid - 6]
            bias_out[worldid, dofid] = bias


@wp.func
def crba_world(
    worldid: int,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_armature: wp.array2d(dtype=float),
    # Scratch (from rnea_bias_world):
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    # Outputs:
    mass_matrix_out: wp.array3d(dtype=float),
):
    """The full symmetric M(q) (CRBA, armature included), zeros outside the tree's sparsity."""
    B = body_parent.shape[0]
    D = mass_matrix_out.shape[0]
    aw = worldid % joint_armature.shape[0]
    for i in range(D):
        for j in range(D):
            mass_matrix_out[i, j, worldid] = 0.0
    for bodyid in range(B):
        m = body_cmass[bodyid, worldid]
        h = body_vec[bodyid, H_VEC, worldid]
        I_O = body_cinertia[bodyid, worldid]
        for i in range(body_dof_begin(bodyid), body_dof_end(bodyid)):
            fn, ff = inertia_mul(m, h, I_O, dof_ang[i, worldid], dof_lin[i, worldid])
            # Dofs of the same body, k <= i.
            for k in range(body_dof_begin(bodyid), i + 1):
                mik = wp.dot(dof_ang[k, worldid], fn) + wp.dot(dof_lin[k, worldid], ff)
                mass_matrix_out[i, k, worldid] = mik
                mass_matrix_out[k, i, worldid] = mik
            ancestor = body_parent[bodyid]
            while ancestor >= 0:
                for k in range(body_dof_begin(ancestor), body_dof_end(ancestor)):
                    mik = wp.dot(dof_ang[k, worldid], fn) + wp.dot(dof_lin[k, worldid], ff)
                    mass_matrix_out[i, k, worldid] = mik
                    mass_matrix_out[k, i, worldid] = mik
                ancestor = body_parent[ancestor]
    for dofid in range(6, D):
        mass_matrix_out[dofid, dofid, worldid] = mass_matrix_out[dofid, dofid, worldid] + joint_armature[aw, dofid - 6]


@wp.func
def crba_tree_world(
    worldid: int,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_armature: wp.array2d(dtype=float),
    # Scratch (from rnea_bias_world):
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    # Outputs:
    mass_matrix_out: wp.array3d(dtype=float),
):
    """The lower triangle of M(q) on the tree's sparsity only: M[i, k] for k = i and every dof k
    of an ancestor of i's body (k < i), armature included; nothing else is written (the entries
    M[i, k] of dofs on different branches are structurally zero, and :func:`ldl_tree_solve_world`
    reads none of them). Same values as :func:`crba_world` on those entries."""
    B = body_parent.shape[0]
    D = mass_matrix_out.shape[0]
    aw = worldid % joint_armature.shape[0]
    for bodyid in range(B):
        m = body_cmass[bodyid, worldid]
        h = body_vec[bodyid, H_VEC, worldid]
        I_O = body_cinertia[bodyid, worldid]
        for i in range(body_dof_begin(bodyid), body_dof_end(bodyid)):
            fn, ff = inertia_mul(m, h, I_O, dof_ang[i, worldid], dof_lin[i, worldid])
            for k in range(body_dof_begin(bodyid), i + 1):
                mass_matrix_out[i, k, worldid] = wp.dot(dof_ang[k, worldid], fn) + wp.dot(dof_lin[k, worldid], ff)
            ancestor = body_parent[bodyid]
            while ancestor >= 0:
                for k in range(body_dof_begin(ancestor), body_dof_end(ancestor)):
                    mass_matrix_out[i, k, worldid] = wp.dot(dof_ang[k, worldid], fn) + wp.dot(dof_lin[k, worldid], ff)
                ancestor = body_parent[ancestor]
    for dofid in range(6, D):
        mass_matrix_out[dofid, dofid, worldid] = mass_matrix_out[dofid, dofid, worldid] + joint_armature[aw, dofid - 6]


@wp.func
def mass_matrix_and_bias_world(
    worldid: int,
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    # State in:
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Scratch (world index last, see sim_model.world_minor):
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    # Outputs:
    mass_matrix_out: wp.array3d(dtype=float),
    bias_out: wp.array2d(dtype=float),
):
    """M(q) (CRBA, armature included) and bias(q, qd) (RNEA, damping included) of one world.

    Scratch and ``mass_matrix_out`` are indexed with the world last: dof_ang / dof_lin (D, W),
    body_vec (B, 8, W), body_cmass / body_cinertia (B, W), mass_matrix_out (D, D, W); ``bias_out``
    is (W, D)."""
    rnea_bias_world(
        worldid, body_parent, joint_axis, joint_anchor, gravity, body_mass, body_inertia, body_iquat,
        joint_damping, root_lin_vel_in, joint_qd_in, body_q_in, body_qd_in, body_com_world_in, body_f_ext_in,
        dof_ang, dof_lin, body_vec, body_cmass, body_cinertia, bias_out,
    )  # fmt: skip
    crba_world(
        worldid, body_parent, joint_armature, dof_ang, dof_lin, body_vec, body_cmass, body_cinertia, mass_matrix_out
    )


@wp.func
def cholesky_solve_world(worldid: int, A: wp.array3d(dtype=float), x: wp.array2d(dtype=float)):
    """Solve A x = b in place for one world: A (D, D, W) SPD is overwritten by its lower Cholesky
    factor L (A = L L^T), x (D, W) holds b on entry and the solution on exit."""
    D = A.shape[0]
    for j in range(D):
        s = A[j, j, worldid]
        for k in range(j):
            s -= A[j, k, worldid] * A[j, k, worldid]
        ljj = wp.sqrt(wp.max(s, 1.0e-12))
        A[j, j, worldid] = ljj
        inv = 1.0 / ljj
        for i in range(j + 1, D):
            t = A[i, j, worldid]
            for k in range(j):
                t -= A[i, k, worldid] * A[j, k, worldid]
            A[i, j, worldid] = t * inv
    # L y = b
    for i in range(D):
        t = x[i, worldid]
        for k in range(i):
            t -= A[i, k, worldid] * x[k, worldid]
        x[i, worldid] = t / A[i, i, worldid]
    # L^T x = y
    for r in range(D):
        i = D - 1 - r
        t = x[i, worldid]
        for k in range(i + 1, D):
            t -= A[k, i, worldid] * x[k, worldid]
        x[i, worldid] = t / A[i, i, worldid]


@wp.func
def dof_parent(body_parent: wp.array(dtype=wp.int32), dofid: int):
    """Parent dof lambda(i) of dof i in the tree (-1 for dof 0): the root's six dofs form a chain
    0 -> 1 -> ... -> 5; a hinge's parent is the last dof of its parent body. lambda(i) < i."""
    if dofid < 6:
        return dofid - 1
    return body_dof_end(body_parent[dofid - 5]) - 1


@wp.func
def ldl_tree_solve_world(
    worldid: int, body_parent: wp.array(dtype=wp.int32), A: wp.array3d(dtype=float), x: wp.array2d(dtype=float)
):
    """Solve A x = b in place for one world with the tree-sparse L^T D L factorisation (Featherstone,
    Rigid Body Dynamics Algorithms, sec. 6.5, the LTDL algorithm; MuJoCo's mj_factorM does the same).

    A (D, D, W) is SPD with nonzeros only at A[i, k], k = i or k an ancestor dof of i (lower triangle,
    as :func:`crba_tree_world` writes it); it is overwritten by L (unit lower, on the same pattern)
    and D (on the diagonal), A = L^T D L. Because dof parents precede their children, the
    factorisation creates no fill-in outside the ancestor pattern:

        for k = D-1 .. 0:  for each ancestor i of k (nearest first):
            a = A[k, i] / A[k, k];  A[i, j] -= a A[k, j] for j = i and every ancestor j of i;  A[k, i] = a

    Cost: sum over dofs of depth^2 / 2 multiply-adds (about 800 for the 26-dof biped) instead of the
    dense Cholesky's D^3 / 6 (about 2,900). x (D, W) holds b on entry, the solution on exit:
    x <- L^-T b (descendants first), x <- D^-1 x, x <- L^-1 x (ancestors first)."""
    D = A.shape[0]
    for r in range(D):
        k = D - 1 - r
        inv_kk = 1.0 / wp.max(A[k, k, worldid], 1.0e-12)
        i = dof_parent(body_parent, k)
        while i >= 0:
            a = A[k, i, worldid] * inv_kk
            j = i
            while j >= 0:
                A[i, j, worldid] = A[i, j, worldid] - a * A[k, j, worldid]
                j = dof_parent(body_parent, j)
            A[k, i, worldid] = a
            i = dof_parent(body_parent, i)
    # x <- L^-T x: (L^T y)_j = y_j + sum over descendants i of j of L[i, j] y_i.
    for r in range(D):
        i = D - 1 - r
        xi = x[i, worldid]
        j = dof_parent(body_parent, i)
        while j >= 0:
            x[j, worldid] = x[j, worldid] - A[i, j, worldid] * xi
            j = dof_parent(body_parent, j)
    # x <- D^-1 x, then x <- L^-1 x: (L x)_i = x_i + sum over ancestors j of i of L[i, j] x_j.
    for i in range(D):
        t = x[i, worldid] / wp.max(A[i, i, worldid], 1.0e-12)
        j = dof_parent(body_parent, i)
        while j >= 0:
            t -= A[i, j, worldid] * x[j, worldid]
            j = dof_parent(body_parent, j)
        x[i, worldid] = t


@wp.kernel
def mass_matrix_kernel(
    # Model:
    body_parent: wp.array(dtype=wp.int32),
    joint_axis: wp.array(dtype=wp.vec3),
    joint_anchor: wp.array(dtype=wp.vec3),
    gravity: wp.array(dtype=wp.vec3),
    body_mass: wp.array2d(dtype=float),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    joint_damping: wp.array2d(dtype=float),
    joint_armature: wp.array2d(dtype=float),
    # State in:
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_qd_in: wp.array2d(dtype=float),
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    body_com_world_in: wp.array2d(dtype=wp.vec3),
    body_f_ext_in: wp.array2d(dtype=wp.spatial_vector),
    # Scratch:
    dof_ang: wp.array2d(dtype=wp.vec3),
    dof_lin: wp.array2d(dtype=wp.vec3),
    body_vec: wp.array3d(dtype=wp.vec3),
    body_cmass: wp.array2d(dtype=float),
    body_cinertia: wp.array2d(dtype=wp.mat33),
    # Outputs:
    mass_matrix_out: wp.array3d(dtype=float),
    bias_out: wp.array2d(dtype=float),
):
    worldid = wp.tid()
    mass_matrix_and_bias_world(
        worldid, body_parent, joint_axis, joint_anchor, gravity, body_mass, body_inertia, body_iquat,
        joint_damping, joint_armature, root_lin_vel_in, root_ang_vel_in, joint_qd_in, body_q_in, body_qd_in,
        body_com_world_in, body_f_ext_in, dof_ang, dof_lin, body_vec, body_cmass, body_cinertia,
        mass_matrix_out, bias_out,
    )  # fmt: skip


def compute_mass_matrix(model, state):
    """M(q) (armature included, = MuJoCo's ``mj_fullM``) and bias(q, qd) (damping and minus the
    external wrenches of ``state.body_f_ext`` included) of every world of ``state``, as numpy
    arrays (W, D, D) [kg, kg m, kg m^2] and (W, D) [N, N m]. Recomputes the state's body
    kinematics first. A diagnostic (tests, users checking a model): the step never forms M alone.
    """
    import numpy as np

    from robotmdm.kernels.sim_model import world_minor

    compute_body_kinematics(model, state)
    W, D = model.world_count, model.scratch_solution.shape[0]
    mass = world_minor((D, D), W, wp.float32, model.device)
    bias = wp.zeros((W, D), dtype=wp.float32, device=model.device)
    launch(
        mass_matrix_kernel,
        dim=W,
        inputs=[
            model.body_parent, model.joint_axis, model.joint_anchor, model.gravity, model.body_mass,
            model.body_inertia, model.body_iquat, model.joint_damping, model.joint_armature, state.root_lin_vel,
            state.root_ang_vel, state.joint_qd, state.body_q, state.body_qd, state.body_com_world, state.body_f_ext,
            model.scratch_dof_ang, model.scratch_dof_lin, model.scratch_body_vec, model.scratch_body_mass,
            model.scratch_body_inertia,
        ],
        outputs=[mass, bias],
        device=model.device,
    )  # fmt: skip
    return np.moveaxis(mass.numpy(), -1, 0).copy(), bias.numpy()
