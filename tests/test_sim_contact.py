"""Ground contact: analytic friction and normal-force checks on a single box, then the full robot
(standing under PD, dropped from 0.3 m) through the batched rollout."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import warp_devices

BOX_XML = """
<mujoco model="box">
  <size nuser_actuator="2"/>
  <worldbody>
    <body name="box" pos="0 0 0.05">
      <freejoint name="root"/>
      <geom name="box" type="box" size="0.1 0.1 0.05" mass="1.0" friction="0.5 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""

G = 9.81


@pytest.fixture(scope="module")
def box_robot(tmp_path_factory):
    from robotmdm.robot.description import load_robot

    path = tmp_path_factory.mktemp("box") / "box.xml"
    path.write_text(BOX_XML)
    return load_robot(path)


def _translating_box(box_robot, device, v0, mu, steps, dt=0.004, push=0.0):
    """A 1 kg box, rotation locked, integrated with semi-implicit Euler under gravity and contact.

    Returns the (steps, 3) positions and velocities and the max penetration per step.
    """
    import warp as wp

    from robotmdm.kernels.contact import GroundContact

    contact = GroundContact(box_robot, world_count=1, device=device)
    friction = wp.array([[mu]], dtype=wp.float32, device=device)
    x = np.array([0.0, 0.0, 0.05 - 0.0005])  # resting depth ~ m g / (4 k) = 0.25 mm
    v = np.array([v0, 0.0, 0.0])
    q = np.array([0.0, 0.0, 0.0, 1.0])
    xs, vs, pen = [], [], []
    for _ in range(steps):
        body_q = wp.array(np.concatenate([x, q])[None, None].astype(np.float32), dtype=wp.transform, device=device)
        body_qd = wp.array(
            np.concatenate([v, np.zeros(3)])[None, None].astype(np.float32), dtype=wp.spatial_vector, device=device
        )
        f_ext = wp.zeros((1, 1), dtype=wp.spatial_vector, device=device)
        contact.apply(body_q, body_qd, f_ext, friction)
        f = f_ext.numpy()[0, 0, :3].astype(np.float64)
        v = v + dt * (f / 1.0 + np.array([push, 0.0, -G]))
        x = x + dt * v
        xs.append(x.copy())
        vs.append(v.copy())
        pen.append(float(contact.penetration.numpy()[0]))
    return np.array(xs), np.array(vs), np.array(pen)


@pytest.mark.parametrize("device", warp_devices())
def test_sliding_box_decelerates_at_mu_g(box_robot, device):
    mu, v0, dt = 0.5, 2.0, 0.004
    xs, vs, _ = _translating_box(box_robot, device, v0, mu, steps=200, dt=dt)
    t_stop = v0 / (mu * G)  # 0.408 s
    sliding = slice(10, int(0.8 * t_stop / dt))
    decel = -np.diff(vs[sliding, 0]) / dt
    np.testing.assert_allclose(decel.mean(), mu * G, rtol=0.02)
    # Stopping distance v0^2 / (2 mu g) = 0.408 m, within the anchor spring's stretch and one step.
    np.testing.assert_allclose(xs[-1, 0], v0**2 / (2 * mu * G), atol=0.01)
    # Then it stays put: no creep, no jitter.
    assert abs(vs[-1, 0]) < 1e-3
    assert abs(xs[-1, 0] - xs[-40, 0]) < 1e-4


@pytest.mark.parametrize("device", warp_devices())
def test_static_friction_holds_without_creep(box_robot, device):
    # A horizontal push of 0.8 mu m g: inside the cone, so the box must not creep.
    mu = 0.5
    xs, vs, pen = _translating_box(box_robot, device, 0.0, mu, steps=500, push=0.8 * mu * G)
    assert abs(xs[-1, 0] - xs[100, 0]) < 1e-5
    assert abs(xs[-1, 0]) < 2e-3  # only the anchor spring's stretch, 4 mu g / (4 k_t) ~ 0.4 mm
    assert abs(vs[-1, 0]) < 1e-4
    # Normal force balances gravity at depth m g / (4 k) ~ 0.25 mm.
    assert 0.0 < pen[-1] < 1e-3


@pytest.mark.parametrize("device", warp_devices())
def test_contact_points_and_flags(robot, device):
    import warp as wp

    from robotmdm.kernels.contact import GroundContact, contact_points
    from robotmdm.kernels.warp_util import transforms_from_numpy
    from robotmdm.robot.kinematics import forward_kinematics

    pts = contact_points(robot)
    counts = np.diff(pts.shape_start)
    expected = {0: 1, 1: 2, 2: 8}
    assert all(counts[s] == expected[int(robot.shape_type[s])] for s in range(robot.shape_count))

    # Default stance with the soles 1 mm into the ground: only the feet touch, forces push up.
    pos, quat = forward_kinematics(
        robot, robot.default_root_pos - [0, 0, 0.001], robot.default_root_quat, robot.default_joint_pos
    )
    body_q = wp.array(transforms_from_numpy(pos, quat)[None], dtype=wp.transform, device=device)
    body_qd = wp.zeros((1, robot.body_count), dtype=wp.spatial_vector, device=device)
    f_ext = wp.zeros((1, robot.body_count), dtype=wp.spatial_vector, device=device)
    contact = GroundContact(robot, world_count=1, device=device)
    contact.apply(body_q, body_qd, f_ext)
    flags = contact.shape_contact.numpy()[0]
    feet = set(int(b) for b in robot.foot_bodies)
    foot_shapes = [s for s in range(robot.shape_count) if int(robot.shape_body[s]) in feet]
    assert set(np.flatnonzero(flags)) == set(foot_shapes)
    assert contact.nonfoot_contact.numpy()[0] == 0
    f = f_ext.numpy()[0]
    fz = f[robot.foot_bodies, 2]
    np.testing.assert_allclose(fz, 4 * contact.params.stiffness * 0.001, rtol=0.02)
    assert np.abs(np.delete(f, robot.foot_bodies, axis=0)).max() == 0.0


@pytest.mark.parametrize("device", warp_devices())
def test_standing_and_drop(robot, device):
    """World 0 stands under PD for 10 s (2500 steps of 4 ms); world 1 is dropped from 0.3 m.

    The straight keyframe is an inverted pendulum (m g h = 16.2 * 9.81 * 0.46 = 73 N m/rad); the
    MJCF's leg gains (kp = 100 N m/rad) hold it, which the 40 N m/rad first draft did not.
    """
    from robotmdm.kernels import parity

    # Standing: < 1 cm horizontal drift over 10 s, none after settling (6 s), < 5 mm penetration,
    # upright throughout. Dropped: lands at 0.25 s, topples and comes to rest (upright or lying) within
    # 5 s, then stays still: no jitter, no creep. Never NaN. The bounds: parity.BOUNDS.
    r = parity.standing_and_drop(robot, device, seconds=10.0)
    assert parity.violations("standing_and_drop", r) == []
