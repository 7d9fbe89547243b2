"""Articulated dynamics, actuators and integrator of the Warp simulator, checked against MuJoCo C
(mass matrix, accelerations) and analytic cases (free fall, PD hold, torque-speed envelope)."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import warp_devices

from robotmdm.kernels import parity
from robotmdm.kernels.actuators import compute_actuator_torques
from robotmdm.kernels.integrator import step
from robotmdm.kernels.sim_model import build_model
from robotmdm.robot.errors import InputError

DEVICES = warp_devices()


@pytest.mark.parametrize("device", DEVICES)
def test_mass_matrix_qacc_and_kinematics_match_mujoco(robot, device):
    """16 random states with random generalised forces and body wrenches (kernels/parity.py), float32
    against MuJoCo's float64: relative 1e-4 on M and qacc, 1e-5 m on body positions (parity.BOUNDS)."""
    check = "mass_matrix_and_qacc"
    assert parity.violations(check, parity.mass_matrix_and_qacc(robot, device)) == []


@pytest.mark.parametrize("device", DEVICES)
def test_one_step_matches_mujoco_implicitfast(robot, device):
    # Actuators on (PD inside the torque limits: the torque fraction of the limit stays below 1),
    # joint damping: our step solves (M + dt (Kd + D)) qdd = tau - bias exactly as MuJoCo's implicitfast.
    check = "one_step_implicitfast"
    assert parity.violations(check, parity.one_step_implicitfast(robot, device)) == []


@pytest.mark.parametrize("device", DEVICES)
def test_free_fall_matches_semi_implicit_euler(robot, device):
    # Semi-implicit Euler is off the exact fall by exactly g dt t / 2 (9.81 mm at t = 0.5 s, dt = 4 ms);
    # uniform gravity moves no joint.
    assert parity.violations("free_fall", parity.free_fall(robot, device)) == []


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


def test_parity_violations_name_each_figure_out_of_bounds():
    """The checks above fail when a figure leaves its bound (also NaN, and the standing height's floor)."""
    ok = {k: 0.0 for k in parity.BOUNDS["free_fall"]}
    assert parity.violations("free_fall", ok) == []
    bad = parity.violations("free_fall", {**ok, "vz_mps": 1e-3, "xy_m": float("nan")})
    assert len(bad) == 2 and bad[0].startswith("vz_mps") and bad[1].startswith("xy_m")
    stand = {**{k: 0.0 for k in parity.BOUNDS["standing_and_drop"]}, "finite": True, "nan_resets": 0}
    assert parity.violations("standing_and_drop", {**stand, "stand_min_height_m": 0.5}) == []
    low = parity.violations("standing_and_drop", {**stand, "stand_min_height_m": 0.3, "nan_resets": 1})
    assert len(low) == 2
