"""The CPU path of the simulator (issue 22): one fused kernel per physics step and world, the
tree-sparse L^T D L solve and the policy step replayed from a Warp CPU graph, against the per-kernel
path that CUDA runs (dense Cholesky, one kernel per stage, uncaptured)."""

from __future__ import annotations

import numpy as np
import pytest

from robotmdm.kernels.randomization import RandomizationConfig

WORLDS = 6
FIELDS = ("root_pos", "root_quat", "root_lin_vel", "root_ang_vel", "joint_q", "joint_qd")


def _sim(robot, **kw):
    from robotmdm.kernels.rollout import Rollout, RolloutConfig

    # Full randomisation (masses, CoMs, friction, gains, action delay) and frequent pushes.
    rand = RandomizationConfig(push=True, push_interval=0.2)
    return Rollout(RolloutConfig(world_count=WORLDS, device="cpu", seed=7, randomization=rand, **kw), robot)


def _run(robot, policy_steps: int, **kw) -> dict[str, np.ndarray]:
    """Random PD targets around the stance (30 % of the joint range, new every policy step), a reset
    of two worlds half-way; the final state, torques, body poses, contact flags and push counts."""
    sim = _sim(robot, **kw)
    rng = np.random.default_rng(3)
    lo, hi = robot.joint_range.T
    stance = robot.default_joint_pos
    contact_seen = 0
    for i in range(policy_steps):
        sim.step((stance + 0.3 * rng.uniform(lo - stance, hi - stance, (WORLDS, robot.joint_count))).astype(np.float32))
        contact_seen += int(sim.contact.shape_contact.numpy().sum())
        if i == policy_steps // 2:
            sim.reset(np.array([1, 4]))
    out = sim.numpy_states()
    out["joint_tau"] = sim.state.joint_tau.numpy()
    out["body_q"] = sim.state.body_q.numpy()
    out["shape_contact"] = sim.contact.shape_contact.numpy()
    out["push_count"] = sim.randomization.push_count.numpy()
    out["nan_reset_total"] = sim.nan_reset_total.numpy()
    out["contact_seen"] = np.array(contact_seen)
    out["fused"] = np.array(sim.fused_step_active)
    return out


def test_fused_cpu_step_equals_the_tree_kernels_exactly(robot):
    """Fusion and the CPU graph change no float: the fused kernel (graph) against the separate
    kernels of the tree path (uncaptured), 60 policy steps = 300 physics steps."""
    fused = _run(robot, 60)
    split = _run(robot, 60, fused_step=False, cpu_graph=False, solver="tree")
    assert bool(fused["fused"]) and not bool(split["fused"])
    assert fused["push_count"].sum() > 0 and fused["contact_seen"] > 0
    for k in (*FIELDS, "joint_tau", "body_q", "shape_contact", "push_count"):
        np.testing.assert_array_equal(fused[k], split[k], err_msg=k)


def test_fused_cpu_step_matches_the_per_kernel_cuda_path(robot):
    """Against the per-kernel dense path (the CUDA one, run uncaptured on the CPU) over 40 policy steps
    = 200 physics steps with randomisation, pushes, contact and a reset: the two factorisations
    round differently (about 1e-7 relative per step), and the difference grows through contact
    switching (measured: 1.0e-6 m, 4.1e-6 quaternion, 5.4e-6 rad, 2.4e-4 rad/s, 3.1e-5 m/s); the bounds
    leave a factor of about 30 above that, far below any physical difference."""
    fused = _run(robot, 40)
    dense = _run(robot, 40, fused_step=False, cpu_graph=False, solver="dense")
    assert fused["push_count"].sum() > 0 and fused["contact_seen"] > 0
    np.testing.assert_array_equal(fused["push_count"], dense["push_count"])
    assert int(fused["nan_reset_total"][0]) == int(dense["nan_reset_total"][0]) == 0
    np.testing.assert_allclose(fused["root_pos"], dense["root_pos"], atol=3e-5)
    np.testing.assert_allclose(fused["root_quat"], dense["root_quat"], atol=1e-4)
    np.testing.assert_allclose(fused["joint_q"], dense["joint_q"], atol=1e-4)
    np.testing.assert_allclose(fused["joint_qd"], dense["joint_qd"], atol=1e-2)
    np.testing.assert_allclose(fused["root_lin_vel"], dense["root_lin_vel"], atol=1e-3)


def test_tree_solve_matches_dense_cholesky_in_one_step(robot):
    """From the same random states, one implicit step of each solver: qacc agrees to float32 rounding."""
    from robotmdm.kernels.integrator import step
    from robotmdm.kernels.sim_model import build_model

    W, J = 16, robot.joint_count
    qacc = {}
    for solver in ("dense", "tree"):
        model = build_model(robot, W, "cpu")
        s0, s1, control = model.state(), model.state(), model.control()
        lo, hi = robot.joint_range.T
        r = np.random.default_rng(5)
        s0.joint_q.assign(r.uniform(lo, hi, (W, J)).astype(np.float32))
        s0.joint_qd.assign(r.normal(0.0, 2.0, (W, J)).astype(np.float32))
        s0.root_ang_vel.assign(r.normal(0.0, 1.0, (W, 3)).astype(np.float32))
        s0.root_lin_vel.assign(r.normal(0.0, 1.0, (W, 3)).astype(np.float32))
        control.joint_target.assign(r.uniform(lo, hi, (W, J)).astype(np.float32))
        step(model, s0, s1, control, 0.004, solver=solver)
        qacc[solver] = s1.qacc.numpy()
    scale = np.abs(qacc["dense"]).max(axis=1, keepdims=True)
    assert np.abs(qacc["tree"] - qacc["dense"]).max() > 0.0  # two different factorisations
    assert (np.abs(qacc["tree"] - qacc["dense"]) / scale).max() < 1e-5


def test_profile_shows_the_fused_split_and_graph_ops(robot):
    from robotmdm.kernels.rollout import profile_text

    text = profile_text("cpu", world_count=2, steps=2)
    assert "physics_step_fused" in text and "per physics step 1)" in text and "Rollout.step (one CPU graph" in text
    old = profile_text("cpu", world_count=2, steps=2, per_kernel_path=True)
    assert "actuators_dynamics_integrate" in old and "per physics step 9)" in old


def test_bad_solver_is_one_clear_error(robot):
    from robotmdm.robot.errors import InputError

    with pytest.raises(InputError, match="solver"):
        _sim(robot, solver="cholesky")
