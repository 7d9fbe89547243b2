"""Articulated dynamics, actuators and integrator of the Warp simulator, checked against MuJoCo C
(mass matrix, accelerations) and analytic cases (free fall, PD hold, torque-speed envelope)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import warp as wp
from conftest import warp_devices

from robotmdm.kernels.actuators import compute_actuator_torques
from robotmdm.kernels.dynamics import compute_body_kinematics, compute_mass_matrix
from robotmdm.kernels.integrator import step
from robotmdm.kernels.sim_model import build_model
from robotmdm.kernels.warp_util import wxyz_to_xyzw, xyzw_to_wxyz
from robotmdm.robot.errors import InputError
from robotmdm.robot.kinematics import forward_kinematics

DEVICES = warp_devices()


def _random_states(robot, W, rng):
    """MuJoCo qpos (W, 27) / qvel (W, 26): root high in the air, joints strictly inside range."""
    qpos = np.zeros((W, 27))
    qpos[:, :3] = rng.normal(size=(W, 3)) + [0.0, 0.0, 3.0]
    quat = rng.normal(size=(W, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    lo, hi = robot.joint_range.T
    qpos[:, 7:] = lo + (hi - lo) * rng.uniform(0.05, 0.95, size=(W, robot.joint_count))
    qvel = rng.normal(size=(W, 26)) * 2.0
    return qpos, qvel


def _load_state(state, qpos, qvel):
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    state.root_pos.assign(f32(qpos[:, :3]))
    state.root_quat.assign(f32(wxyz_to_xyzw(qpos[:, 3:7])))
    state.joint_q.assign(f32(qpos[:, 7:]))
    state.root_lin_vel.assign(f32(qvel[:, :3]))
    state.root_ang_vel.assign(f32(qvel[:, 3:6]))
    state.joint_qd.assign(f32(qvel[:, 6:]))


def _mujoco_no_contact(robot):
    mj = robot.mujoco_model()
    flags = mujoco.mjtDisableBit
    mj.opt.disableflags |= flags.mjDSBL_CONTACT | flags.mjDSBL_ACTUATION | flags.mjDSBL_LIMIT
    return mj, mujoco.MjData(mj)


@pytest.mark.parametrize("device", DEVICES)
def test_mass_matrix_qacc_and_kinematics_match_mujoco(robot, device):
    W = 16
    rng = np.random.default_rng(1)
    qpos, qvel = _random_states(robot, W, rng)
    qfrc = rng.normal(size=(W, 26)) * 5.0
    xfrc = rng.normal(size=(W, robot.body_count, 6)) * 3.0  # MuJoCo: force, torque about the CoM

    model = build_model(robot, W, device)
    model.actuator_kp.zero_()  # actuators off: the torques come from dof_f_applied
    model.actuator_kd.zero_()
    s_in, s_out, control = model.state(), model.state(), model.control()
    _load_state(s_in, qpos, qvel)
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
    body_q = s_in.body_q.numpy()

    mj, d = _mujoco_no_contact(robot)
    M_ref = np.zeros((26, 26))
    for w in range(W):
        d.qpos[:] = qpos[w]
        d.qvel[:] = qvel[w]
        d.qfrc_applied[:] = qfrc[w]
        d.xfrc_applied[1:] = xfrc[w]
        mujoco.mj_forward(mj, d)
        mujoco.mj_fullM(mj, d, M_ref)
        assert np.abs(M[w] - M_ref).max() <= 1e-4 * np.abs(M_ref).max()
        assert np.abs(qacc[w] - d.qacc).max() <= 1e-4 * np.abs(d.qacc).max()
        np.testing.assert_allclose(body_q[w, :, :3], d.xpos[1:], atol=1e-5)
        assert np.all(np.abs(np.abs((xyzw_to_wxyz(body_q[w, :, 3:]) * d.xquat[1:]).sum(-1)) - 1) < 1e-5)
        # Body velocities: MuJoCo's object velocity of the body frame, world orientation.
        vel = np.zeros(6)
        for b in range(robot.body_count):
            mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_XBODY, b + 1, vel, 0)  # (ang, lin)
            body_qd = s_in.body_qd.numpy()[w, b]
            np.testing.assert_allclose(body_qd[:3], vel[3:], atol=1e-4)
            np.testing.assert_allclose(body_qd[3:], vel[:3], atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_one_step_matches_mujoco_implicitfast(robot, device):
    # Actuators on (PD inside the torque limits, envelope off), joint damping: our step solves
    # (M + dt (Kd + D)) qdd = tau - bias exactly as MuJoCo's implicitfast Euler step.
    W = 8
    rng = np.random.default_rng(3)
    qpos, qvel = _random_states(robot, W, rng)
    qvel *= 0.25
    target = qpos[:, 7:] + rng.uniform(-0.05, 0.05, size=(W, robot.joint_count))
    dt = robot.timestep

    model = build_model(robot, W, device)
    model.actuator_max_speed.zero_()  # envelope off (MuJoCo has only the force range)
    s_in, s_out, control = model.state(), model.state(), model.control()
    _load_state(s_in, qpos, qvel)
    control.joint_target.assign(target.astype(np.float32))
    step(model, s_in, s_out, control, dt)
    tau = s_out.joint_tau.numpy()
    assert np.all(np.abs(tau) < robot.actuator_torque_limit)  # unclipped, as assumed above

    mj = robot.mujoco_model()
    mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT | mujoco.mjtDisableBit.mjDSBL_LIMIT
    d = mujoco.MjData(mj)
    for w in range(W):
        d.qpos[:] = qpos[w]
        d.qvel[:] = qvel[w]
        d.ctrl[:] = target[w]
        mujoco.mj_step(mj, d)
        np.testing.assert_allclose(tau[w], d.actuator_force, rtol=1e-4, atol=1e-4)
        qvel_out = np.concatenate(
            [s_out.root_lin_vel.numpy()[w], s_out.root_ang_vel.numpy()[w], s_out.joint_qd.numpy()[w]]
        )
        assert np.abs(qvel_out - d.qvel).max() <= 1e-4 * np.abs(d.qvel).max()
        np.testing.assert_allclose(s_out.joint_q.numpy()[w], d.qpos[7:], atol=1e-5)
        np.testing.assert_allclose(s_out.root_pos.numpy()[w], d.qpos[:3], atol=1e-5)
        quat = xyzw_to_wxyz(s_out.root_quat.numpy()[w])
        assert abs(abs(np.dot(quat, d.qpos[3:7])) - 1.0) < 1e-5


@pytest.mark.parametrize("device", DEVICES)
def test_free_fall_matches_semi_implicit_euler(robot, device):
    # Semi-implicit Euler: v_n = -g n dt, z_n = z0 - g dt^2 n (n + 1) / 2 = z0 - g t^2 / 2 - g dt t / 2,
    # so the error against the exact fall is exactly g dt t / 2 (9.81 mm at t = 0.5 s, dt = 4 ms).
    model = build_model(robot, 2, device)
    s0, s1, control = model.state(), model.state(), model.control()
    z0 = float(robot.default_root_pos[2]) + 5.0
    s0.root_pos.assign(np.array([[0.0, 0.0, z0], [1.0, 2.0, z0]], dtype=np.float32))
    dt, n = 0.004, 125
    for _ in range(n):
        step(model, s0, s1, control, dt)
        s0, s1 = s1, s0
    t, g = n * dt, 9.81
    z = s0.root_pos.numpy()[:, 2].astype(np.float64)
    err = (z0 - 0.5 * g * t * t) - z
    assert np.all(np.abs(err - g * dt * t / 2) < 2e-4), err
    assert np.all(np.abs(s0.root_lin_vel.numpy()[:, 2] + g * t) < 1e-4)
    np.testing.assert_allclose(s0.joint_q.numpy(), 0.0, atol=1e-5)  # uniform gravity: no internal motion
    np.testing.assert_allclose(s0.root_pos.numpy()[:, :2], [[0.0, 0.0], [1.0, 2.0]], atol=1e-6)


@pytest.mark.parametrize("device", DEVICES)
def test_pd_reaches_and_holds_target_in_zero_gravity(robot, device):
    model = build_model(robot, 1, device)
    model.gravity.zero_()
    s0, s1, control = model.state(), model.state(), model.control()
    lo, hi = robot.joint_range.T
    target = (lo + 0.5 * (hi - lo) * np.random.default_rng(2).uniform(0.3, 0.7, robot.joint_count))[None]
    control.joint_target.assign(target.astype(np.float32))
    for _ in range(500):  # 2 s
        step(model, s0, s1, control, 0.004)
        s0, s1 = s1, s0
    q, qd = s0.joint_q.numpy(), s0.joint_qd.numpy()
    assert np.abs(q - target).max() < 2e-3
    assert np.abs(qd).max() < 1e-2
    # The floating base is free: the PD torques are internal, so the robot drifts only as far as the
    # O(dt) momentum error of semi-implicit Euler in reduced coordinates allows (~0.03 m/s here).
    assert np.linalg.norm(s0.root_lin_vel.numpy()) < 0.1


@pytest.mark.parametrize("device", DEVICES)
def test_torque_speed_envelope(robot, device):
    model = build_model(robot, 1, device)
    s, control = model.state(), model.control()
    J = robot.joint_count
    KP_LEG, KD_LEG = float(robot.actuator_kp[4]), float(robot.actuator_kd[4])
    # Leg joint 0 (33.5 N m, 21 rad/s) and arm joint 10 (7 N m, 4.8 rad/s) in several regimes.
    cases = {  # joint: (target - q, qd, expected torque)
        0: (10.0, 10.5, 33.5 * 0.5),  # motoring at half the no-load speed: half the peak
        1: (10.0, -10.0, 33.5),  # braking: full peak torque
        2: (10.0, 25.0, 0.0),  # beyond the no-load speed, motoring: no torque
        3: (-10.0, 25.0, -33.5),  # beyond the no-load speed, braking: full peak
        4: (0.01, 0.2, KP_LEG * 0.01 - KD_LEG * 0.2),  # inside the envelope: plain PD
        10: (-5.0, -2.4, -7.0 * 0.5),
        11: (0.0, 3.0, -0.3 * 3.0),  # pure damping opposes motion: braking, unclipped
        12: (5.0, 0.0, 7.0),  # at rest: peak torque
    }
    err = np.zeros((1, J), dtype=np.float32)
    qd = np.zeros((1, J), dtype=np.float32)
    for j, (e, v, _) in cases.items():
        err[0, j], qd[0, j] = e, v
    control.joint_target.assign(err)  # q = 0
    s.joint_qd.assign(qd)
    compute_actuator_torques(model, s, control)
    tau = s.joint_tau.numpy()[0]
    for j, (_, _, expected) in cases.items():
        assert tau[j] == pytest.approx(expected, rel=1e-5, abs=1e-5), (j, tau[j], expected)
    kd_eff = model.scratch_dof_kd.numpy()[0]
    assert kd_eff[0] == 0.0 and kd_eff[4] == pytest.approx(KD_LEG)  # clipped: no implicit PD damping


@pytest.mark.parametrize("device", DEVICES)
def test_action_delay(robot, device):
    model = build_model(robot, 2, device, max_action_delay=3)
    model.action_delay_steps.assign(np.array([0, 2], dtype=np.int32))
    model.actuator_kd.zero_()
    model.actuator_kp.fill_(1.0)
    s, control = model.state(), model.control()
    seen = []
    for k in range(1, 5):
        control.joint_target.fill_(0.1 * k)
        compute_actuator_torques(model, s, control)
        seen.append(s.joint_tau.numpy()[:, 0].copy())
    seen = np.array(seen)
    np.testing.assert_allclose(seen[:, 0], [0.1, 0.2, 0.3, 0.4], atol=1e-6)
    np.testing.assert_allclose(seen[:, 1], [0.0, 0.0, 0.1, 0.2], atol=1e-6)  # 2 steps late


@pytest.mark.parametrize("device", DEVICES)
def test_joint_limit_holds(robot, device):
    model = build_model(robot, 1, device)
    model.gravity.zero_()
    s0, s1, control = model.state(), model.state(), model.control()
    target = np.zeros((1, robot.joint_count), dtype=np.float32)
    target[0, 3] = 5.0  # left knee far beyond its 2.3 rad upper limit
    control.joint_target.assign(target)
    for _ in range(500):
        step(model, s0, s1, control, 0.004)
        s0, s1 = s1, s0
    knee = s0.joint_q.numpy()[0, 3]
    # Static balance: peak torque 33.5 N m against the 1000 N m/rad limit spring -> 0.0335 rad.
    assert 2.3 < knee < 2.3 + 33.5 / model.joint_limit_ke + 1e-3
    assert np.all(np.isfinite(s0.joint_q.numpy()))


@pytest.mark.cuda
def test_step_is_graph_capturable(robot):
    model = build_model(robot, 4, "cuda:0")
    s0, s1, control = model.state(), model.state(), model.control()
    ref0, ref1 = model.state(), model.state()
    step(model, s0, s1, control, 0.004)  # compile outside the capture
    with wp.ScopedCapture(device="cuda:0") as capture:
        step(model, s0, s1, control, 0.004)
        step(model, s1, s0, control, 0.004)
    for _ in range(10):
        wp.capture_launch(capture.graph)
    for _ in range(10):
        step(model, ref0, ref1, control, 0.004)
        step(model, ref1, ref0, control, 0.004)
    np.testing.assert_allclose(s0.root_pos.numpy(), ref0.root_pos.numpy(), atol=1e-6)


def test_build_model_rejects_bad_arguments(robot):
    with pytest.raises(InputError, match="float32"):
        build_model(robot, 1, "cpu", dtype=wp.float64)
    with pytest.raises(InputError, match="world_count"):
        build_model(robot, 0, "cpu")
