"""Self-collision distances: hand-built poses and brute-force numpy references."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import warp_devices

from robotmdm.kernels.fk import forward_kinematics_batch
from robotmdm.kernels.self_collision import (
    bounding_sphere_gaps,
    colliding_bodies,
    self_collision_contacts,
    self_collision_distances,
    shape_distances,
)
from robotmdm.robot.description import GEOM_BOX, GEOM_CAPSULE, GEOM_SPHERE
from robotmdm.robot.kinematics import forward_kinematics, shape_frames
from robotmdm.robot.rotations import quat_normalize, quat_rotate, quat_to_matrix

# ---------------------------------------------------------------- numpy brute-force references


def np_segment(pos, quat, half):
    axis = quat_rotate(quat, np.array([0.0, 0.0, 1.0]))
    return pos - half * axis, pos + half * axis


def np_point_segment(p, a, b):
    """Exact distance of points p (K, 3) to the segment [a, b]."""
    ab = b - a
    t = np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def np_box_sdf(p_local, half):
    q = np.abs(p_local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    return outside + np.minimum(q.max(axis=-1), 0.0)


def to_local(p, pos, quat):
    return (p - pos) @ quat_to_matrix(quat)


def samples(a, b, k):
    t = np.linspace(0.0, 1.0, k)[:, None]
    return a + t * (b - a)


def ref_capsule_capsule(pa, qa, sa, pb, qb, sb, k=20001):
    a0, a1 = np_segment(pa, qa, sa[1])
    b0, b1 = np_segment(pb, qb, sb[1])
    return np_point_segment(samples(a0, a1, k), b0, b1).min() - sa[0] - sb[0]


def ref_capsule_box(pa, qa, sa, pb, qb, sb, k=20001):
    a0, a1 = np_segment(pa, qa, sa[1])
    return np_box_sdf(to_local(samples(a0, a1, k), pb, qb), sb).min() - sa[0]


def box_edges(pos, quat, half):
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    corners = pos + (signs * half) @ quat_to_matrix(quat).T
    return [(corners[i], corners[j]) for i in range(8) for j in range(i + 1, 8) if np.sum(signs[i] != signs[j]) == 1]


def ref_box_box_separated(pa, qa, sa, pb, qb, sb, k=4001):
    best = np.inf
    for e0, e1 in box_edges(pa, qa, sa):
        best = min(best, np_box_sdf(to_local(samples(e0, e1, k), pb, qb), sb).min())
    for e0, e1 in box_edges(pb, qb, sb):
        best = min(best, np_box_sdf(to_local(samples(e0, e1, k), pa, qa), sa).min())
    return best


def random_shapes(rng, m, kind):
    pos = rng.uniform(-0.15, 0.15, size=(m, 3))
    quat = quat_normalize(rng.normal(size=(m, 4)))
    if kind == GEOM_CAPSULE:
        size = np.stack([rng.uniform(0.01, 0.05, m), rng.uniform(0.0, 0.1, m), np.zeros(m)], axis=1)
    else:
        size = rng.uniform(0.01, 0.08, size=(m, 3))
    return pos, quat, size


# ---------------------------------------------------------------- pair-type accuracy


@pytest.mark.parametrize("device", warp_devices())
def test_capsule_capsule_matches_brute_force(device):
    rng = np.random.default_rng(0)
    m = 200
    pa, qa, sa = random_shapes(rng, m, GEOM_CAPSULE)
    pb, qb, sb = random_shapes(rng, m, GEOM_CAPSULE)
    t = np.full(m, GEOM_CAPSULE)
    d = shape_distances(t, pa, qa, sa, t, pb, qb, sb, device=device)
    ref = np.array([ref_capsule_capsule(pa[i], qa[i], sa[i], pb[i], qb[i], sb[i]) for i in range(m)])
    assert (ref < 0).any() and (ref > 0).any()
    assert np.abs(d - ref).max() < 2e-5


@pytest.mark.parametrize("device", warp_devices())
def test_capsule_box_and_sphere_box_match_brute_force(device):
    rng = np.random.default_rng(1)
    m = 200
    pa, qa, sa = random_shapes(rng, m, GEOM_CAPSULE)
    pb, qb, sb = random_shapes(rng, m, GEOM_BOX)
    # Box first: the kernel must order the pair itself.
    d = shape_distances(np.full(m, GEOM_BOX), pb, qb, sb, np.full(m, GEOM_CAPSULE), pa, qa, sa, device=device)
    ref = np.array([ref_capsule_box(pa[i], qa[i], sa[i], pb[i], qb[i], sb[i]) for i in range(m)])
    assert (ref < 0).any() and (ref > 0).any()
    assert np.abs(d - ref).max() < 2e-5
    # A sphere is a capsule of zero length.
    sphere = sa * np.array([1.0, 0.0, 0.0])
    ds = shape_distances(np.full(m, GEOM_SPHERE), pa, qa, sphere, np.full(m, GEOM_BOX), pb, qb, sb, device=device)
    ref_s = np_box_sdf(np.stack([to_local(pa[i], pb[i], qb[i]) for i in range(m)]), sb) - sa[:, 0]
    assert np.abs(ds - ref_s).max() < 2e-6


@pytest.mark.parametrize("device", warp_devices())
def test_box_box_separated_matches_brute_force_and_penetration_is_exact(device):
    rng = np.random.default_rng(2)
    m = 60
    pa, qa, sa = random_shapes(rng, m, GEOM_BOX)
    pb, qb, sb = random_shapes(rng, m, GEOM_BOX)
    pb = pb * 2.0
    t = np.full(m, GEOM_BOX)
    d = shape_distances(t, pa, qa, sa, t, pb, qb, sb, device=device)
    ref = np.array([ref_box_box_separated(pa[i], qa[i], sa[i], pb[i], qb[i], sb[i]) for i in range(m)])
    sep = ref > 1e-3
    assert sep.sum() > 10
    assert np.abs(d[sep] - ref[sep]).max() < 5e-5
    assert np.all(d[ref < -1e-3] < 0)
    # Hand-computed penetration: unit cubes overlapping by 0.2 along x; a cube turned 45 degrees
    # about z whose vertex pokes 0.1 into the face of the other.
    c45 = np.array([np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)])
    one = np.array([1.0, 0.0, 0.0, 0.0])
    h = np.array([0.5, 0.5, 0.5])
    pos_b = np.array([[0.8, 0.0, 0.0], [0.5 + 0.5 * np.sqrt(2.0) - 0.1, 0.0, 0.0]])
    got = shape_distances([2, 2], np.zeros((2, 3)), [one, one], [h, h], [2, 2], pos_b, [one, c45], [h, h], device)
    np.testing.assert_allclose(got, [-0.2, -0.1], atol=1e-5)


def standing_root(robot, n):
    """The default root position (n, 3) and orientation (n, 4) for n poses."""
    return np.tile(robot.default_root_pos, (n, 1)), np.tile(robot.default_root_quat, (n, 1))


@pytest.mark.parametrize("device", warp_devices())
def test_robot_pairs_match_numpy_on_random_poses(robot, device):
    """Every sphere/capsule pair of the robot against the closed-form numpy reference."""
    rng = np.random.default_rng(3)
    n = 16
    root_pos, root_quat = standing_root(robot, n)
    joint_pos = rng.uniform(-np.pi, np.pi, size=(n, robot.joint_count))
    bp, bq = forward_kinematics_batch(robot, root_pos, root_quat, joint_pos, device=device)
    dist, pairs = self_collision_distances(robot, bp, bq, device=device)
    assert dist.shape == (n, len(robot.self_collision_pairs())) and pairs.shape == (dist.shape[1], 2)
    np.testing.assert_array_equal(pairs, robot.self_collision_pairs())
    sp, sq = shape_frames(robot, *forward_kinematics(robot, root_pos, root_quat, joint_pos))
    checked = 0
    for k, (a, b) in enumerate(pairs):
        ta, tb = robot.shape_type[a], robot.shape_type[b]
        if GEOM_BOX in (ta, tb):
            continue
        for i in range(0, n, 4):
            # A sphere is a capsule of half length 0 (description.py zeroes its size[1]).
            sa, sb = robot.shape_size[a], robot.shape_size[b]
            ref = ref_capsule_capsule(sp[i, a], sq[i, a], sa, sp[i, b], sq[i, b], sb, k=2001)
            assert abs(dist[i, k] - ref) < 2e-4, (robot.shape_names[a], robot.shape_names[b])
            checked += 1
    assert checked > 100


@pytest.mark.parametrize("device", warp_devices())
def test_bounding_sphere_gaps_bound_the_exact_distances_from_below(robot, device):
    """The pair test's cheap first stage may only let through: its gap never exceeds the exact signed distance, so a
    pair it sends on at margin m holds every pair closer than m."""
    rng = np.random.default_rng(5)
    n = 32
    root_pos, root_quat = standing_root(robot, n)
    joint_pos = rng.uniform(-np.pi, np.pi, size=(n, robot.joint_count))
    bp, bq = forward_kinematics_batch(robot, root_pos, root_quat, joint_pos, device=device)
    gaps, pairs = bounding_sphere_gaps(robot, bp, bq, device=device)
    dist, exact_pairs = self_collision_distances(robot, bp, bq, device=device)
    np.testing.assert_array_equal(pairs, exact_pairs)
    assert gaps.shape == dist.shape
    assert np.all(gaps <= dist + 1e-5)
    assert 0 < np.count_nonzero(gaps <= 0.0) < gaps.size  # some pairs go on to the exact distance, most do not


@pytest.mark.parametrize("device", warp_devices())
@pytest.mark.parametrize("margin", [0.0, 0.03])
@pytest.mark.parametrize("two_pass", [False, True])
def test_pair_contacts_match_the_exact_distances(robot, device, margin, two_pass):
    """pair_contacts_warp in one pass (the CPU's default) and in two (CUDA's: bounding spheres, then exact distances
    of the candidate list) against every pair's exact distance: the same counts and body flags, the exact minimum
    where a pair is closer than the margin and otherwise a value between the smallest bounding-sphere gap and the
    exact minimum; a second call on the same scratch (the rollout's graph replays it) gives the same outputs."""
    import warp as wp

    from robotmdm.kernels.fk import kinematics_model, shape_transforms_warp
    from robotmdm.kernels.self_collision import pair_contact_scratch, pair_contacts_warp
    from robotmdm.kernels.warp_util import transforms_from_numpy

    rng = np.random.default_rng(11)
    n = 48
    root_pos, root_quat = standing_root(robot, n)
    joint_pos = robot.default_joint_pos + rng.normal(0.0, 0.8, size=(n, robot.joint_count))
    bp, bq = forward_kinematics_batch(robot, root_pos, root_quat, joint_pos, device=device)
    dist, pairs = self_collision_distances(robot, bp, bq, device=device)
    gaps, _ = bounding_sphere_gaps(robot, bp, bq, device=device)
    close = dist < margin
    assert 0 < np.count_nonzero(close.any(axis=1)) < n  # poses with and without contacts

    model = kinematics_model(robot, device)
    body_tf = wp.array(transforms_from_numpy(bp, bq), dtype=wp.transform, device=model.device)
    shape_tf = wp.empty((n, model.shape_count), dtype=wp.transform, device=device)
    shape_transforms_warp(model, body_tf, shape_tf)
    count = wp.empty(n, dtype=wp.int32, device=device)
    min_dist = wp.empty(n, dtype=wp.float32, device=device)
    flags = wp.empty((n, model.body_count), dtype=wp.int32, device=device)
    scratch = pair_contact_scratch(model, n)
    runs = []
    for _ in range(2):
        pair_contacts_warp(model, shape_tf, margin, count, min_dist, flags, scratch, two_pass=two_pass)
        runs.append((count.numpy(), min_dist.numpy(), flags.numpy()))
        assert scratch.candidate_count.numpy()[0] == (np.count_nonzero(gaps <= margin) if two_pass else 0)
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)
    got_count, got_min, got_flags = runs[0]
    np.testing.assert_array_equal(got_count, close.sum(axis=1))
    want_flags = np.zeros((n, robot.body_count), dtype=bool)
    for i, k in zip(*np.nonzero(close)):
        want_flags[i, robot.shape_body[pairs[k]]] = True
    np.testing.assert_array_equal(got_flags.astype(bool), want_flags)
    touching = close.any(axis=1)
    np.testing.assert_allclose(got_min[touching], dist.min(axis=1)[touching], atol=1e-5)
    assert np.all(got_min[~touching] >= margin - 1e-6) and np.all(got_min <= dist.min(axis=1) + 1e-5)
    assert np.all(got_min >= gaps.min(axis=1) - 1e-5)
    if two_pass:
        with pytest.raises(ValueError, match="scratch"):
            small = pair_contact_scratch(model, n - 1)
            pair_contacts_warp(model, shape_tf, margin, count, min_dist, flags, small, two_pass=True)


# ---------------------------------------------------------------- robot poses


def pose(robot, **joints):
    q = robot.default_joint_pos.copy()
    for name, value in joints.items():
        q[robot.joint_names.index(name)] = value
    return robot.default_root_pos[None], robot.default_root_quat[None], q[None]


@pytest.mark.parametrize("device", warp_devices())
def test_neutral_pose_is_collision_free(robot, device):
    bp, bq = forward_kinematics_batch(robot, *pose(robot), device=device)
    dist, _ = self_collision_distances(robot, bp, bq, device=device)
    assert dist.min() > 0.0
    flags, count, min_dist = self_collision_contacts(robot, bp, bq, margin=0.0, device=device)
    assert not flags.any() and count[0] == 0 and min_dist[0] > 0.0


@pytest.mark.parametrize("device", warp_devices())
def test_arm_through_chest_and_crossed_legs_are_detected(robot, device):
    poses = [
        pose(robot, left_shoulder_pitch=-0.6, left_shoulder_roll=-1.0, left_elbow=-1.5),
        pose(robot, left_hip_roll=-0.6, right_hip_roll=0.6),
    ]
    root_pos, root_quat, joint_pos = (np.concatenate(x) for x in zip(*poses))
    bp, bq = forward_kinematics_batch(robot, root_pos, root_quat, joint_pos, device=device)
    dist, pairs = self_collision_distances(robot, bp, bq, device=device)
    names = [{(robot.shape_names[a], robot.shape_names[b]) for a, b in pairs[dist[i] < 0]} for i in range(2)]
    assert ("chest", "left_forearm") in names[0]
    assert ("left_thigh", "right_thigh") in names[1]
    flags = colliding_bodies(robot, bp, bq, margin=0.0, device=device)
    body = robot.body_index
    assert flags[0, body("torso")] and flags[0, body("left_forearm")] and not flags[0, body("right_forearm")]
    assert flags[1, body("left_thigh")] and flags[1, body("right_thigh")] and not flags[1, body("head")]
    _, count, min_dist = self_collision_contacts(robot, bp, bq, margin=0.0, device=device)
    assert np.all(count >= 1)
    np.testing.assert_allclose(min_dist, dist.min(axis=1), atol=1e-6)
