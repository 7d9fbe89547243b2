"""Batched rollouts: NaN guard, partial resets, deterministic randomisation, torch views, profiling."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import warp_devices


def _sim(robot, device, world_count=4, randomize=True, seed=0, **kw):
    from robotmdm.kernels.rollout import Rollout, RolloutConfig

    return Rollout(RolloutConfig(world_count=world_count, randomize=randomize, device=device, seed=seed, **kw), robot)


@pytest.mark.parametrize("device", warp_devices())
def test_nan_in_one_world_resets_only_that_world(robot, device):
    sim = _sim(robot, device, world_count=3, randomize=False)
    for _ in range(3):
        sim.step()
    qd = sim.state.joint_qd.numpy()
    qd[1, 4] = np.nan
    sim.state.joint_qd.assign(qd)
    sim.step()
    after = sim.numpy_states()
    assert list(sim.nan_reset.numpy()) == [0, 1, 0]
    assert list(sim.nan_reset_count.numpy()) == [0, 1, 0]
    assert int(sim.nan_reset_total.numpy()[0]) == 1
    assert all(np.all(np.isfinite(v)) for v in after.values())
    # World 1 is back in the keyframe, at rest; the others stepped on as usual.
    np.testing.assert_allclose(after["joint_q"][1], robot.default_joint_pos, atol=1e-6)
    np.testing.assert_allclose(after["root_pos"][1, 2], robot.default_root_pos[2], atol=1e-6)
    assert np.abs(after["joint_qd"][1]).max() == 0.0
    ref = _sim(robot, device, world_count=3, randomize=False)
    for _ in range(4):
        ref.step()
    expected = ref.numpy_states()
    for w in (0, 2):
        np.testing.assert_allclose(after["joint_q"][w], expected["joint_q"][w], atol=1e-6)
        np.testing.assert_allclose(after["root_pos"][w], expected["root_pos"][w], atol=1e-6)
    sim.step()
    assert list(sim.nan_reset.numpy()) == [0, 0, 0]
    assert int(sim.nan_reset_total.numpy()[0]) == 1


@pytest.mark.parametrize("device", warp_devices())
def test_reset_subset_leaves_other_worlds_untouched(robot, device):
    from robotmdm.kernels.rollout import WorldStates

    sim = _sim(robot, device, world_count=4)
    for _ in range(5):
        sim.step()
    before = sim.numpy_states()
    params_before = sim.randomization.numpy()
    n = 2
    pose = WorldStates(
        root_pos=np.tile(robot.default_root_pos + [1.0, 2.0, 0.05], (n, 1)),
        root_quat=np.tile([np.cos(0.2), 0.0, 0.0, np.sin(0.2)], (n, 1)),
        root_lin_vel=np.tile([0.3, 0.0, 0.0], (n, 1)),
        root_ang_vel=np.tile([0.0, 0.0, 0.5], (n, 1)),
        joint_q=np.tile(robot.default_joint_pos + 0.05, (n, 1)),
        joint_qd=np.full((n, robot.joint_count), 0.1),
    )
    sim.reset([1, 3], pose)
    after = sim.numpy_states()
    params_after = sim.randomization.numpy()
    for key in before:
        np.testing.assert_array_equal(after[key][[0, 2]], before[key][[0, 2]])
    for key in ("body_mass", "actuator_kp", "shape_friction"):
        np.testing.assert_array_equal(params_after[key][[0, 2]], params_before[key][[0, 2]])
        assert not np.allclose(params_after[key][[1, 3]], params_before[key][[1, 3]])
    np.testing.assert_allclose(after["root_pos"][[1, 3]], pose.root_pos, atol=1e-6)
    np.testing.assert_allclose(after["joint_q"][[1, 3]], pose.joint_q, atol=1e-6)
    # World-frame yaw rate 0.5 about z stays 0.5 about the (yawed) body z.
    np.testing.assert_allclose(after["root_ang_vel"][[1, 3]], [[0.0, 0.0, 0.5]] * 2, atol=1e-6)
    np.testing.assert_allclose(sim.control.joint_target.numpy()[[1, 3]], pose.joint_q, atol=1e-6)


@pytest.mark.parametrize("device", warp_devices())
def test_randomisation_deterministic_for_a_seed(robot, device):
    a, b, c = (_sim(robot, device, world_count=3, seed=s) for s in (7, 7, 8))
    pa, pb, pc = a.randomization.numpy(), b.randomization.numpy(), c.randomization.numpy()
    for key in pa:
        np.testing.assert_array_equal(pa[key], pb[key])
    assert not np.allclose(pa["body_mass"], pc["body_mass"])
    # Within the documented ranges.
    ratio = pa["body_mass"] / robot.body_mass
    assert ratio.min() >= 0.9 and ratio.max() <= 1.1
    assert pa["shape_friction"].min() >= 0.4 and pa["shape_friction"].max() <= 1.0
    assert np.all(pa["shape_friction"] == pa["shape_friction"][:, :1])  # one floor per world
    # Worlds differ from each other, and stepping (with pushes) stays deterministic.
    assert not np.allclose(pa["actuator_kp"][0], pa["actuator_kp"][1])
    for _ in range(3):
        a.step()
        b.step()
    np.testing.assert_array_equal(a.state.joint_q.numpy(), b.state.joint_q.numpy())


def test_pushes_follow_their_schedule(robot):
    import warp as wp

    from robotmdm.kernels.randomization import RandomizationConfig

    cfg = RandomizationConfig(push_interval=0.5, push_force=(20.0, 30.0), push_duration=(0.1, 0.1))
    sim = _sim(robot, "cpu", world_count=64, randomization=cfg, self_collision=False)
    f = wp.zeros((64, robot.body_count), dtype=wp.spatial_vector, device="cpu")
    steps = 1000  # 4 s at 4 ms: ~8 pushes per world (Poisson, mean interval 0.5 s)
    active = 0
    for _ in range(steps):
        f.zero_()
        sim.randomization.apply_pushes(f, 0.004)
        force = f.numpy()[:, 0, :3]
        active += (np.linalg.norm(force, axis=1) > 0).sum()
        mags = np.linalg.norm(force, axis=1)
        assert np.all((mags == 0) | ((mags >= 20.0 - 1e-3) & (mags <= 30.0 + 1e-3)))
        assert np.all(force[:, 2] == 0.0)
    counts = sim.randomization.push_count.numpy()
    assert 5.0 < counts.mean() < 11.0
    # Each push lasts 0.1 s: active a fraction ~ rate x duration = 2 / s x 0.1 s = 0.2 of the time
    # (a bit less: a push that starts during another one restarts it).
    assert 0.12 < active / (64 * steps) < 0.25


@pytest.mark.parametrize("device", warp_devices())
def test_torch_views_alias_state_and_targets(robot, device):
    import torch

    sim = _sim(robot, device, world_count=2, randomize=False)
    v = sim.views
    assert v["joint_q"].shape == (2, robot.joint_count)
    assert v["root_pos"].shape == (2, 3)
    assert v["shape_contact"].shape == (2, robot.shape_count)
    targets = torch.tensor(np.tile(robot.default_joint_pos, (2, 1)), dtype=torch.float32, device=v["joint_q"].device)
    targets[:, 0] = 0.1
    sim.step(targets)
    np.testing.assert_allclose(v["joint_target"].cpu().numpy()[:, 0], 0.1)
    np.testing.assert_array_equal(v["joint_q"].cpu().numpy(), sim.state.joint_q.numpy())
    assert v["shape_contact"].cpu().numpy().sum() > 0  # the feet touch
    assert int(v["nan_reset_total"].cpu().numpy()[0]) == 0


def test_profiling_times_every_stage(robot):
    sim = _sim(robot, "cpu", world_count=2, solver="dense", fused_step=False)
    with sim.profiling() as times:
        sim.step()
    for stage in ("body_kinematics", "contact", "actuators_dynamics_integrate", "nan_guard", "self_collision"):
        assert stage in times and len(times[stage]) >= 1
    assert len(times["actuators_dynamics_integrate"]) == 5
    # The CPU default: one fused kernel per physics step; replayed stages count their graph ops.
    sim = _sim(robot, "cpu", world_count=2)
    with sim.profiling(replay=True) as times:
        sim.step()
    assert len(times["physics_step_fused"]) == 5
    stages = [name for name, _, _ in sim.profile_graphs]
    ops = {name: n for name, _, n in sim.profile_graphs}
    assert stages[:5] == ["physics_step_fused"] * 5 and ops["physics_step_fused"] == 1
    for stage in ("observe_kinematics", "contact_flags", "nan_guard", "self_collision"):
        assert stage in times and ops[stage] >= 1


def test_bad_inputs_give_clear_errors(robot):
    from robotmdm.robot.errors import InputError

    sim = _sim(robot, "cpu", world_count=2, randomize=False, self_collision=False)
    with pytest.raises(InputError, match="world ids"):
        sim.reset([5])
    with pytest.raises(InputError, match="targets"):
        sim.step(np.zeros((3, robot.joint_count)))


@pytest.mark.cuda
def test_cuda_graph_matches_uncaptured(robot):
    a = _sim(robot, "cuda:0", world_count=8, seed=1)
    b = _sim(robot, "cuda:0", world_count=8, seed=1, cuda_graph=False)
    for _ in range(4):
        a.step()
        b.step()
    assert a._graph is not None
    np.testing.assert_allclose(a.state.joint_q.numpy(), b.state.joint_q.numpy(), atol=1e-5)


@pytest.mark.parametrize("device", warp_devices())
def test_self_collision_outputs_match_the_exact_test(robot, device):
    """The rollout's per-policy-step self-collision outputs equal self_collision_contacts on its body
    poses (the pair test reads the shapes' world frames, not the bodies')."""
    from robotmdm.kernels.self_collision import self_collision_contacts
    from robotmdm.kernels.warp_util import transforms_to_numpy

    sim = _sim(robot, device, world_count=4, randomize=False)
    rng = np.random.default_rng(0)
    lo, hi = robot.joint_range.T
    for _ in range(20):
        sim.step(rng.uniform(lo, hi, (4, robot.joint_count)).astype(np.float32))
    pos, quat = transforms_to_numpy(sim.state.body_q.numpy())
    flags, counts, min_dist = self_collision_contacts(robot, pos, quat, 0.0)
    np.testing.assert_array_equal(sim.self_collision_count.numpy(), counts)
    np.testing.assert_array_equal(sim.self_collision_body.numpy() != 0, flags)
    np.testing.assert_allclose(sim.self_collision_min_dist.numpy(), min_dist, atol=1e-5)


@pytest.mark.cuda
def test_block_size_does_not_change_the_rollout(robot):
    """The CUDA block size of every launch (kernels.warp_util.block_dim_for, or Warp's 256 before it) changes how
    threads are grouped, not what they compute: the same randomised rollout at 32 and at 256 threads per block."""
    from robotmdm.kernels.warp_util import set_block_dim

    states = []
    for block in (32, 256):
        set_block_dim(block)
        try:
            sim = _sim(robot, "cuda:0", world_count=64, seed=3)
            for _ in range(10):
                sim.step()
            states.append(sim.state.joint_q.numpy())
        finally:
            set_block_dim(None)
    np.testing.assert_allclose(states[0], states[1], atol=1e-5)


def test_graph_capture_leaves_module_loading_to_warp(robot, monkeypatch):
    """The first step captures the policy step as a graph. Forced (force_module_load=True), that capture first loads
    every imported module with Warp code, e.g. all of Newton's solvers after `import newton`
    (bench/capture_module_load.py: minutes on a cold kernel cache); left to Warp's own rule (None), CPU graphs and CUDA
    drivers >= 12.3 load only what the step launches."""
    import warp as wp

    seen = []
    real = wp.ScopedCapture

    def spy(*args, **kwargs):
        seen.append(kwargs.get("force_module_load"))
        return real(*args, **kwargs)

    monkeypatch.setattr(wp, "ScopedCapture", spy)
    sim = _sim(robot, "cpu")
    sim.step()
    sim.step()
    assert seen == [None]  # one capture, at the first step, and Warp decides what it loads
    assert np.isfinite(sim.numpy_states()["joint_q"]).all()
