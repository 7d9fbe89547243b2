"""The simulator against its references: each function runs one check and returns what it measured.

tests/test_sim_dynamics.py and tests/test_sim_contact.py assert bounds on these numbers;
bench/sim_parity.py prints them (the figures of issue 3's closing note). The references:

- MuJoCo C on the same MJCF (float64): the joint-space mass matrix ``mj_fullM``, the forward
  accelerations ``qacc`` of ``mj_forward`` with contact, actuation and limits off, the body poses and
  velocities, and one ``mj_step`` with the implicitfast integrator and PD actuators on;
- the closed-form fall z(t) = z0 - g t^2 / 2, against which semi-implicit Euler is off by exactly
  g dt t / 2 (v_n = -g n dt, z_n = z0 - g dt^2 n (n + 1) / 2);
- physical expectations for standing under PD and a drop: no drift, bounded penetration, no NaN.

Errors are relative to the reference's largest entry (``rel``) or absolute in SI units (``_m``,
``_mps``, ``_radps``). Our kernels run in float32.
"""

from __future__ import annotations

import numpy as np

G = 9.81
"""Gravity [m/s^2] of the MJCF."""

BOUNDS: dict[str, dict[str, float]] = {
    "mass_matrix_and_qacc": {
        "mass_matrix_rel": 1e-4, "qacc_rel": 1e-4, "body_pos_m": 1e-5, "body_quat_dot_err": 1e-5,
        "body_ang_vel_radps": 1e-4, "body_lin_vel_mps": 1e-4,
    },
    "one_step_implicitfast": {
        "torque_nm": 1e-4, "qvel_rel": 1e-4, "joint_q_rad": 1e-5, "root_pos_m": 1e-5, "root_quat_dot_err": 1e-5,
        "max_torque_fraction_of_limit": 1.0,
    },
    "free_fall": {"z_vs_euler_m": 2e-4, "vz_mps": 1e-4, "joint_q_rad": 1e-5, "xy_m": 1e-6},
    "standing_and_drop": {
        "stand_drift_m": 0.01, "stand_drift_after_6s_m": 2e-3, "stand_penetration_m": 5e-3,
        "stand_joint_speed_after_2s_radps": 0.2, "drop_speed_after_5s_mps": 0.05,
        "drop_joint_speed_after_5s_radps": 0.5, "drop_movement_after_5s_m": 0.01, "drop_penetration_after_5s_m": 0.03,
    },
}  # fmt: skip
"""Strict upper bound of each figure of each check (the function of that name): float32 against
MuJoCo (relative 1e-4, the issue's float32 tolerance), Euler's offset, and standing / drop on flat
ground (< 1 cm drift, < 5 mm penetration over 10 s). Asserted by the tests, printed by the benchmark."""

STAND_MIN_HEIGHT_M = 0.45
"""Lower bound of ``stand_min_height_m``: the standing robot stays upright (and standing_and_drop
must also stay finite, with no NaN reset)."""


def violations(check: str, figures: dict[str, float]) -> list[str]:
    """The figures of ``check`` outside their bounds (empty when all hold), e.g. ``['qacc_rel 0.0002 >= 0.0001']``."""
    bad = [f"{k} {figures[k]:.3g} >= {b:g}" for k, b in BOUNDS[check].items() if not figures[k] < b]
    if check == "standing_and_drop":
        if not figures["stand_min_height_m"] > STAND_MIN_HEIGHT_M:
            bad.append(f"stand_min_height_m {figures['stand_min_height_m']:.3g} <= {STAND_MIN_HEIGHT_M:g}")
        if not figures["finite"] or figures["nan_resets"] != 0:
            bad.append(f"finite {figures['finite']}, nan_resets {figures['nan_resets']}")
    return bad


def random_states(robot, world_count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo qpos (W, 27) / qvel (W, 26): root 3 m up (no contact), random orientation, joints
    strictly inside their range, velocities ~ N(0, 2^2)."""
    qpos = np.zeros((world_count, 27))
    qpos[:, :3] = rng.normal(size=(world_count, 3)) + [0.0, 0.0, 3.0]
    quat = rng.normal(size=(world_count, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    lo, hi = robot.joint_range.T
    qpos[:, 7:] = lo + (hi - lo) * rng.uniform(0.05, 0.95, size=(world_count, robot.joint_count))
    qvel = rng.normal(size=(world_count, 26)) * 2.0
    return qpos, qvel


def load_state(state, qpos: np.ndarray, qvel: np.ndarray) -> None:
    """Write MuJoCo-ordered qpos (W, 27, quaternion wxyz) / qvel (W, 26) into our State."""
    from robotmdm.kernels.warp_util import wxyz_to_xyzw

    def f32(a):
        return np.ascontiguousarray(a, dtype=np.float32)

    state.root_pos.assign(f32(qpos[:, :3]))
    state.root_quat.assign(f32(wxyz_to_xyzw(qpos[:, 3:7])))
    state.joint_q.assign(f32(qpos[:, 7:]))
    state.root_lin_vel.assign(f32(qvel[:, :3]))
    state.root_ang_vel.assign(f32(qvel[:, 3:6]))
    state.joint_qd.assign(f32(qvel[:, 6:]))


def _rel(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(a - ref).max() / max(np.abs(ref).max(), 1e-12))


def mass_matrix_and_qacc(robot, device: str, world_count: int = 16, seed: int = 1) -> dict[str, float]:
    """Mass matrix (CRBA), forward accelerations and body kinematics of random states with random
    generalised forces and body wrenches, against MuJoCo; the worst world of each quantity."""
    import mujoco

    from robotmdm.kernels.dynamics import compute_body_kinematics, compute_mass_matrix
    from robotmdm.kernels.integrator import step
    from robotmdm.kernels.sim_model import build_model
    from robotmdm.kernels.warp_util import xyzw_to_wxyz
    from robotmdm.robot.kinematics import forward_kinematics

    W = world_count
    rng = np.random.default_rng(seed)
    qpos, qvel = random_states(robot, W, rng)
    qfrc = rng.normal(size=(W, 26)) * 5.0
    xfrc = rng.normal(size=(W, robot.body_count, 6)) * 3.0  # MuJoCo: force, torque about the CoM

    model = build_model(robot, W, device)
    model.actuator_kp.zero_()  # actuators off: the torques come from dof_f_applied
    model.actuator_kd.zero_()
    s_in, s_out, control = model.state(), model.state(), model.control()
    load_state(s_in, qpos, qvel)
    control.dof_f_applied.assign(qfrc.astype(np.float32))
    compute_body_kinematics(model, s_in)
    # Our wrench convention: torque about the body frame origin.
    fk_pos, _ = forward_kinematics(robot, qpos[:, :3], qpos[:, 3:7], qpos[:, 7:])
    com = s_in.body_com_world.numpy().astype(np.float64)
    torque_origin = xfrc[..., 3:] + np.cross(com - fk_pos, xfrc[..., :3])
    s_in.body_f_ext.assign(np.concatenate([xfrc[..., :3], torque_origin], axis=-1).astype(np.float32))
    M, _ = compute_mass_matrix(model, s_in)
    step(model, s_in, s_out, control, 0.0)  # dt = 0: explicit forward dynamics
    qacc = s_out.qacc.numpy()
    body_q, body_qd = s_in.body_q.numpy(), s_in.body_qd.numpy()

    mj = robot.mujoco_model()
    flags = mujoco.mjtDisableBit
    mj.opt.disableflags |= flags.mjDSBL_CONTACT | flags.mjDSBL_ACTUATION | flags.mjDSBL_LIMIT
    d = mujoco.MjData(mj)
    M_ref = np.zeros((26, 26))
    vel = np.zeros(6)
    out = dict.fromkeys(
        ("mass_matrix_rel", "qacc_rel", "body_pos_m", "body_quat_dot_err", "body_ang_vel_radps", "body_lin_vel_mps"),
        0.0,
    )
    for w in range(W):
        d.qpos[:], d.qvel[:], d.qfrc_applied[:], d.xfrc_applied[1:] = qpos[w], qvel[w], qfrc[w], xfrc[w]
        mujoco.mj_forward(mj, d)
        mujoco.mj_fullM(mj, d, M_ref)
        out["mass_matrix_rel"] = max(out["mass_matrix_rel"], _rel(M[w], M_ref))
        out["qacc_rel"] = max(out["qacc_rel"], _rel(qacc[w], d.qacc))
        out["body_pos_m"] = max(out["body_pos_m"], float(np.abs(body_q[w, :, :3] - d.xpos[1:]).max()))
        dots = np.abs((xyzw_to_wxyz(body_q[w, :, 3:]) * d.xquat[1:]).sum(-1))
        out["body_quat_dot_err"] = max(out["body_quat_dot_err"], float(np.abs(dots - 1.0).max()))
        for b in range(robot.body_count):  # MuJoCo's object velocity of the body frame, world axes
            mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_XBODY, b + 1, vel, 0)  # (ang, lin)
            # Our body_qd is (linear, angular).
            lin_err, ang_err = np.abs(body_qd[w, b, :3] - vel[3:]).max(), np.abs(body_qd[w, b, 3:] - vel[:3]).max()
            out["body_lin_vel_mps"] = max(out["body_lin_vel_mps"], float(lin_err))
            out["body_ang_vel_radps"] = max(out["body_ang_vel_radps"], float(ang_err))
    return out


def one_step_implicitfast(robot, device: str, world_count: int = 8, seed: int = 3) -> dict[str, float]:
    """One step with PD actuators (inside their torque limits, envelope off) and joint damping against
    ``mj_step`` with implicitfast: our step solves (M + dt (Kd + D)) qdd = tau - bias as MuJoCo does."""
    import mujoco

    from robotmdm.kernels.integrator import step
    from robotmdm.kernels.sim_model import build_model
    from robotmdm.kernels.warp_util import xyzw_to_wxyz

    W = world_count
    rng = np.random.default_rng(seed)
    qpos, qvel = random_states(robot, W, rng)
    qvel *= 0.25
    target = qpos[:, 7:] + rng.uniform(-0.05, 0.05, size=(W, robot.joint_count))
    dt = robot.timestep
    model = build_model(robot, W, device)
    model.actuator_max_speed.zero_()  # envelope off (MuJoCo has only the force range)
    s_in, s_out, control = model.state(), model.state(), model.control()
    load_state(s_in, qpos, qvel)
    control.joint_target.assign(target.astype(np.float32))
    step(model, s_in, s_out, control, dt)
    tau = s_out.joint_tau.numpy()
    qvel_out = np.concatenate([s_out.root_lin_vel.numpy(), s_out.root_ang_vel.numpy(), s_out.joint_qd.numpy()], 1)
    joint_q, root_pos = s_out.joint_q.numpy(), s_out.root_pos.numpy()
    root_quat = xyzw_to_wxyz(s_out.root_quat.numpy())

    mj = robot.mujoco_model()
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    d = mujoco.MjData(mj)
    out = dict.fromkeys(("torque_nm", "qvel_rel", "joint_q_rad", "root_pos_m", "root_quat_dot_err"), 0.0)
    out["max_torque_fraction_of_limit"] = float((np.abs(tau) / robot.actuator_torque_limit).max())
    for w in range(W):
        d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[w], qvel[w], target[w]
        mujoco.mj_step(mj, d)
        out["torque_nm"] = max(out["torque_nm"], float(np.abs(tau[w] - d.actuator_force).max()))
        out["qvel_rel"] = max(out["qvel_rel"], _rel(qvel_out[w], d.qvel))
        out["joint_q_rad"] = max(out["joint_q_rad"], float(np.abs(joint_q[w] - d.qpos[7:]).max()))
        out["root_pos_m"] = max(out["root_pos_m"], float(np.abs(root_pos[w] - d.qpos[:3]).max()))
        dot = abs(float(np.dot(root_quat[w], d.qpos[3:7])))
        out["root_quat_dot_err"] = max(out["root_quat_dot_err"], abs(dot - 1.0))
    return out


def free_fall(robot, device: str, dt: float = 0.004, steps: int = 125) -> dict[str, float]:
    """Two robots dropped from 5 m above the keyframe height (no contact within 0.5 s).

    ``z_vs_euler_m``: max | (z_exact - z) - g dt t / 2 |, the deviation from semi-implicit Euler's
    known offset; ``euler_offset_m`` = g dt t / 2 itself; ``vz_mps``: max | v_z + g t |.
    """
    from robotmdm.kernels.integrator import step
    from robotmdm.kernels.sim_model import build_model

    model = build_model(robot, 2, device)
    s0, s1, control = model.state(), model.state(), model.control()
    z0 = float(robot.default_root_pos[2]) + 5.0
    xy = np.array([[0.0, 0.0], [1.0, 2.0]])
    s0.root_pos.assign(np.concatenate([xy, [[z0], [z0]]], axis=1).astype(np.float32))
    for _ in range(steps):
        step(model, s0, s1, control, dt)
        s0, s1 = s1, s0
    t = steps * dt
    z = s0.root_pos.numpy()[:, 2].astype(np.float64)
    offset = G * dt * t / 2
    return {
        "t_s": t,
        "euler_offset_m": offset,
        "z_vs_euler_m": float(np.abs((z0 - 0.5 * G * t * t) - z - offset).max()),
        "vz_mps": float(np.abs(s0.root_lin_vel.numpy()[:, 2] + G * t).max()),
        "joint_q_rad": float(np.abs(s0.joint_q.numpy()).max()),  # uniform gravity: no internal motion
        "xy_m": float(np.abs(s0.root_pos.numpy()[:, :2] - xy).max()),
    }


def standing_and_drop(robot, device: str, seconds: float = 10.0) -> dict[str, float]:
    """World 0 stands under PD on flat ground for ``seconds``; world 1 is dropped from 0.3 m above
    the keyframe. 4-ms physics steps, decimation 5 (policy steps of 20 ms), no randomisation.

    Standing: horizontal drift over the run and after 6 s, worst penetration after the first 0.5 s,
    lowest root height, worst joint speed after 2 s. Drop (settled = after 5 s): worst root speed and
    joint speed, root movement from 5 s to the end, worst penetration. NaN resets of both.
    """
    from robotmdm.kernels.rollout import Rollout, RolloutConfig, WorldStates

    sim = Rollout(RolloutConfig(world_count=2, randomize=False, device=device, self_collision=False), robot)
    sim.reset([1], WorldStates(root_pos=robot.default_root_pos[None] + [0.0, 0.0, 0.3]))
    start = sim.state.root_pos.numpy().copy()
    policy_dt = sim.config.dt * sim.config.decimation
    n = int(round(seconds / policy_dt))
    pos, pen, qd, vel = [], [], [], []
    for _ in range(n):
        sim.step()
        pos.append(sim.state.root_pos.numpy().copy())
        pen.append(sim.contact.penetration.numpy().copy())
        qd.append(np.abs(sim.state.joint_qd.numpy()).max(axis=1))
        vel.append(np.linalg.norm(sim.state.root_lin_vel.numpy(), axis=1))
    pos, pen, qd, vel = map(np.array, (pos, pen, qd, vel))
    k = {s: int(round(s / policy_dt)) for s in (0.5, 2.0, 5.0, 6.0)}
    return {
        "seconds": n * policy_dt,
        "finite": bool(np.all(np.isfinite(pos))),
        "nan_resets": int(sim.nan_reset_total.numpy()[0]),
        "stand_drift_m": float(np.linalg.norm(pos[-1, 0, :2] - start[0, :2])),
        "stand_drift_after_6s_m": float(np.linalg.norm(pos[-1, 0, :2] - pos[k[6.0], 0, :2])),
        "stand_penetration_m": float(pen[k[0.5] :, 0].max()),
        "stand_min_height_m": float(pos[:, 0, 2].min()),
        "stand_joint_speed_after_2s_radps": float(qd[k[2.0] :, 0].max()),
        "drop_speed_after_5s_mps": float(vel[k[5.0] :, 1].max()),
        "drop_joint_speed_after_5s_radps": float(qd[k[5.0] :, 1].max()),
        "drop_movement_after_5s_m": float(np.linalg.norm(pos[-1, 1] - pos[k[5.0], 1])),
        "drop_penetration_after_5s_m": float(pen[k[5.0] :, 1].max()),
    }
