"""Torch FK against the numpy reference, and retargeting a robot-FK source back onto the robot."""

from __future__ import annotations

import numpy as np
import torch

from robotmdm.robot.kinematics import forward_kinematics
from robotmdm.robot.mocap.keypoints import KP
from robotmdm.robot.mocap.retarget import (
    RetargetConfig,
    TorchFK,
    detect_contacts,
    matrix_to_quat,
    retarget_clips,
    robot_keypoints_np,
    scale_to_robot,
)
from robotmdm.robot.mocap.synthetic import robot_source
from robotmdm.robot.motion import states_from_features
from robotmdm.robot.rotations import quat_to_matrix


def test_torch_fk_matches_numpy_fk(robot):
    rng = np.random.default_rng(1)
    q = rng.uniform(robot.joint_range[:, 0], robot.joint_range[:, 1], (6, robot.joint_count))
    rq = rng.normal(size=(6, 4))
    rq /= np.linalg.norm(rq, axis=1, keepdims=True)
    rp = rng.normal(size=(6, 3))
    bp, bq = forward_kinematics(robot, rp, rq, q)
    fk = TorchFK(robot, torch.float64)
    bx, br, _, _ = fk.forward(torch.tensor(rp), torch.tensor(quat_to_matrix(rq)), torch.tensor(q))
    np.testing.assert_allclose(bx.numpy(), bp, atol=1e-12)
    np.testing.assert_allclose(br.numpy(), quat_to_matrix(bq), atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(matrix_to_quat(br.numpy())), br.numpy(), atol=1e-9)


def test_geometric_jacobian_matches_autograd(robot):
    """dp/dq_j = a_j x (p - c_j), the column the IK uses, equals torch autograd's."""
    fk = TorchFK(robot, torch.float64)
    q = torch.tensor(np.random.default_rng(2).uniform(-0.3, 0.3, (1, robot.joint_count)), requires_grad=True)
    root_x, root_r = torch.zeros(1, 3, dtype=torch.float64), torch.eye(3, dtype=torch.float64)[None]
    k = KP["left_toe"]

    def toe(qq):
        bx, br, _, _ = fk.forward(root_x, root_r, qq)
        return fk.keypoints(bx, br)[0, k]

    auto = torch.autograd.functional.jacobian(toe, q)[:, 0, :]  # (3, J)
    bx, br, ax, an = fk.forward(root_x, root_r, q.detach())
    p = fk.keypoints(bx, br)[0, k]
    geo = torch.cross(ax[0], p[None] - an[0], dim=-1).T * fk.kp_mask[k][None]
    np.testing.assert_allclose(geo.numpy(), auto.numpy(), atol=1e-10)


def test_retargeting_a_robot_source_recovers_it(robot):
    """Robot FK from known angles, rescaled to human size (x 2.1): keypoints come back within 1.5 cm."""
    src = [robot_source(150, seed=s) for s in range(3)]
    results = retarget_clips([s["keypoints"] * 2.1 for s in src], robot)
    legs = robot.lower_body_dofs
    for s, r in zip(src, results):
        kp = robot_keypoints_np(robot, r.root_pos, r.root_quat, r.joint_pos)
        err = np.linalg.norm(kp - s["keypoints"], axis=-1).mean()
        assert err < 0.015, err
        assert r.metrics["keypoint_error_cm"] < 1.5
        assert np.degrees(np.abs(r.joint_pos[:, legs] - s["joint_pos"][:, legs]).mean()) < 3.0
        assert r.metrics["scale"] == np.float64(r.metrics["scale"]) and abs(r.metrics["scale"] - 1 / 2.1) < 0.01
        assert r.metrics["skate_robot_cm_s"] <= r.metrics["skate_source_cm_s"] + 0.5
        # features rebuild the same root height and joint angles
        st = states_from_features(r.features)
        np.testing.assert_allclose(st.root_pos[:, 2], r.root_pos[:, 2], atol=1e-5)
        assert (np.abs(r.joint_pos) <= np.abs(robot.joint_range).max(axis=1) + 1e-6).all()


def test_contacts_are_pinned_and_grounded(robot):
    """A sliding source: contact feet are held in place and their soles rest on the floor."""
    s = robot_source(120, seed=4, amplitude=0.1)
    scaled, _ = scale_to_robot(s["keypoints"] * 1.8, robot)
    cfg = RetargetConfig()
    contacts = detect_contacts(scaled, cfg.fps, cfg)
    assert contacts.any()
    r = retarget_clips([s["keypoints"] * 1.8], robot, cfg)[0]
    assert r.metrics["skate_robot_cm_s"] < 0.5 * r.metrics["skate_source_cm_s"]
    from robotmdm.robot.kinematics import shape_frames, shape_z_extent

    bp, bq = forward_kinematics(robot, r.root_pos, r.root_quat, r.joint_pos)
    lo = shape_z_extent(robot, *shape_frames(robot, bp, bq))[0]
    feet = [np.flatnonzero(robot.shape_body == b)[0] for b in robot.foot_bodies]
    sole = lo[:, feet]
    assert sole.min() > -1e-3
    # on contact frames the robot stands on the floor: the contact sole, or a lower swinging one
    low = sole[r.contacts.any(axis=1)].min(axis=1)
    assert np.abs(low).max() < 2e-3


def test_block_lm_step_matches_dense_normal_equations(robot):
    """The block-eliminated LM step of solve_ik equals the dense damped solve with autograd's Jacobian."""
    from robotmdm.robot.mocap.retarget import _lm_step, _Problem

    rng = np.random.default_rng(3)
    fk = TorchFK(robot, torch.float64)
    n, nk, nj = 3, len(fk.kp_body), robot.joint_count
    cfg = RetargetConfig()
    q = torch.tensor(rng.uniform(-0.4, 0.4, (n, nj)))
    rq = rng.normal(size=(n, 4))
    root_r = torch.tensor(quat_to_matrix(rq / np.linalg.norm(rq, axis=1, keepdims=True)))
    root_x = torch.tensor(rng.normal(size=(n, 3)))
    tg = torch.tensor(rng.normal(scale=0.3, size=(n, nk, 3)))
    wk = torch.tensor(rng.uniform(0.5, 20.0, (n, nk, 3)))
    wf = torch.tensor(rng.uniform(0.0, 0.05, (n, 2)))
    prior = torch.tensor(rng.normal(scale=1e-3, size=(n, nj)))
    lam, w_q = 0.05, cfg.w_smooth + cfg.w_rest
    prob = _Problem(fk, tg, wk, wf, cfg)
    step = _lm_step(
        fk, prob.cols(slice(None)), root_x.T, root_r.permute(1, 2, 0), q.T, prior.T, lam, w_q
    ).T  # (n, 6 + J)
    x_t, z_t = prob.x_t, prob.z_t
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    for i in range(n):

        def model(p, i=i):
            w = p[3:6]
            k = torch.zeros(3, 3, dtype=p.dtype)
            k[0, 1], k[0, 2], k[1, 2] = -w[2], w[1], -w[0]
            k = k - k.T
            r = torch.linalg.matrix_exp(k) @ root_r[i]
            bx, br, _, _ = fk.forward((root_x[i] + p[:3])[None], r[None], (q[i] + p[6:])[None])
            kp = fk.keypoints(bx, br)[0].reshape(-1)
            soles = [br[0, b, :, 2] for b in fk.feet]
            return torch.cat([kp, r[:, 0], r[:, 2]] + soles)

        p0 = torch.zeros(6 + nj, dtype=torch.float64)
        jac = torch.autograd.functional.jacobian(model, p0)
        res = torch.cat([tg[i].reshape(-1), x_t[i], z_t[i], up, up]) - model(p0)
        w = torch.cat(
            [wk[i].reshape(-1), torch.full((6,), cfg.w_torso, dtype=torch.float64), wf[i].repeat_interleave(3)]
        )
        h = jac.T @ (w[:, None] * jac)
        g = jac.T @ (w * res)
        g[6:] += prior[i]
        reg = torch.cat([torch.zeros(6, dtype=torch.float64), torch.full((nj,), w_q, dtype=torch.float64)])
        h = h + torch.diag(lam * torch.diagonal(h) + reg + 1e-6)
        np.testing.assert_allclose(step[i].numpy(), torch.linalg.solve(h, g).numpy(), rtol=1e-7, atol=1e-10)
