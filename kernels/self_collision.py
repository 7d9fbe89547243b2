"""Signed distances between the robot's non-adjacent collision shapes (one thread per pose and pair).

Shapes: sphere (radius r = size[0]); capsule (segment along local z of half length h = size[1],
radius r = size[0]); box (half extents size). A distance [m] is positive when the shapes are apart
and minus the penetration depth when they overlap.

Accuracy, per pair type (float32 arithmetic adds about 1e-6 m everywhere):

- sphere-sphere, sphere-capsule, capsule-capsule: exact (closest points of two segments,
  clamped as in Ericson, "Real-Time Collision Detection", 5.1.9).
- sphere-box: exact (signed distance of the box at the centre, minus r).
- capsule-box: min over the segment of the box's signed distance, minus r. The box's signed
  distance is a convex function (the set is convex), so its restriction to the segment is
  convex in the segment parameter and golden-section search converges to the minimum:
  after GOLDEN_ITERS = 30 steps the bracket is 0.618^30 = 5e-7 of the segment length, and the
  signed distance is 1-Lipschitz, so the error is below 5e-7 * 2h (< 1e-7 m here). This is exact
  for penetration too (the signed distance inside is minus the distance to the surface).
- box-box: overlapping boxes get the exact penetration depth from the 15 separating axes
  (3 + 3 face normals, 9 edge cross products: the facet normals of the Minkowski difference).
  Separated boxes get the exact distance as the minimum, over the 12 edges of each box, of the
  other box's signed distance along the edge (golden section as above): a closest pair of two
  separated boxes always has one point on an edge of one box.

Culling: with ``cull`` finite, a capsule-box or box-box pair whose cheap lower bound (centre
distance minus bounding radii, or the largest separating-axis gap) already exceeds ``cull``
returns that lower bound instead of the exact distance. Results at or below ``cull`` are exact;
the motion checks use this to skip the expensive cases. ``pair_contacts_warp`` (counts and
flags below a margin) also skips every pair whose bounding spheres are farther apart than the
margin, reporting the bounding-sphere gap (a lower bound) for it: in one kernel on the CPU
(``pair_contact_kernel``), in two on CUDA (``pair_sphere_kernel`` tests every (pose, pair) and
lists the rest, which ``candidate_contact_kernel`` then measures exactly in packed warps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.fk import KinematicsModel, kinematics_model, shape_transforms_warp
from robotmdm.kernels.warp_util import as_batch, launch, np_float, transforms_from_numpy, wxyz_to_xyzw
from robotmdm.robot.description import RobotDescription

wp.set_module_options({"enable_backward": False})

SHAPE_SPHERE = wp.constant(0)
SHAPE_CAPSULE = wp.constant(1)
SHAPE_BOX = wp.constant(2)
GOLDEN_ITERS = wp.constant(30)
GOLDEN_RATIO = wp.constant(0.6180339887)
NO_CULL = 1.0e9
"""Pass as ``cull`` to get exact distances for every pair."""


@wp.func
def point_segment_distance(p: wp.vec3, a: wp.vec3, b: wp.vec3) -> float:
    """Distance [m] from point p to segment [a, b]."""
    ab = b - a
    denom = wp.dot(ab, ab)
    t = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    if denom > 1.0e-12:
        t = wp.clamp(wp.dot(p - a, ab) / denom, 0.0, 1.0)
    return wp.length(p - (a + ab * t))


@wp.func
def segment_segment_distance(p1: wp.vec3, q1: wp.vec3, p2: wp.vec3, q2: wp.vec3) -> float:
    """Distance [m] between segments [p1, q1] and [p2, q2].

    Minimises |p1 + s d1 - p2 - t d2| over s, t in [0, 1]: the unconstrained s from the normal
    equations, clamped, then t for that s, clamped, then s recomputed for a clamped t.
    """
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = wp.dot(d1, d1)
    e = wp.dot(d2, d2)
    f = wp.dot(d2, r)
    eps = 1.0e-12
    s = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    t = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = wp.clamp(f / e, 0.0, 1.0)
    else:
        c = wp.dot(d1, r)
        if e <= eps:
            t = 0.0
            s = wp.clamp(-c / a, 0.0, 1.0)
        else:
            b = wp.dot(d1, d2)
            denom = a * e - b * b
            if denom > eps * a * e:
                s = wp.clamp((b * f - c * e) / denom, 0.0, 1.0)
            else:
                s = 0.0  # parallel segments: any s works, t is then clamped below
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = wp.clamp(-c / a, 0.0, 1.0)
            elif t > 1.0:
                t = 1.0
                s = wp.clamp((b - c) / a, 0.0, 1.0)
    return wp.length(p1 + d1 * s - (p2 + d2 * t))


@wp.func
def box_sdf(half: wp.vec3, p: wp.vec3) -> float:
    """Signed distance [m] of point p (box frame) to the box of half extents ``half``."""
    qx = wp.abs(p[0]) - half[0]
    qy = wp.abs(p[1]) - half[1]
    qz = wp.abs(p[2]) - half[2]
    outside = wp.length(wp.vec3(wp.max(qx, 0.0), wp.max(qy, 0.0), wp.max(qz, 0.0)))
    inside = wp.min(wp.max(qx, wp.max(qy, qz)), 0.0)
    return outside + inside


@wp.func
def segment_box_sdf_min(a: wp.vec3, b: wp.vec3, half: wp.vec3) -> float:
    """min over t in [0, 1] of box_sdf(a + t (b - a)) (box frame), by golden-section search."""
    d = b - a
    lo = float(0.0)  # noqa: UP018 (Warp: a mutable typed local)
    hi = float(1.0)  # noqa: UP018 (Warp: a mutable typed local)
    x1 = hi - GOLDEN_RATIO * (hi - lo)
    x2 = lo + GOLDEN_RATIO * (hi - lo)
    f1 = box_sdf(half, a + d * x1)
    f2 = box_sdf(half, a + d * x2)
    for _i in range(GOLDEN_ITERS):
        if f1 < f2:
            hi = x2
            x2 = x1
            f2 = f1
            x1 = hi - GOLDEN_RATIO * (hi - lo)
            f1 = box_sdf(half, a + d * x1)
        else:
            lo = x1
            x1 = x2
            f1 = f2
            x2 = lo + GOLDEN_RATIO * (hi - lo)
            f2 = box_sdf(half, a + d * x2)
    best = wp.min(f1, f2)
    best = wp.min(best, box_sdf(half, a))
    return wp.min(best, box_sdf(half, b))


@wp.func
def capsule_endpoint(tf: wp.transform, half_length: float, sign: float) -> wp.vec3:
    """World position of a capsule's segment end (sign +1 or -1 along the local z axis)."""
    return wp.transform_point(tf, wp.vec3(0.0, 0.0, sign * half_length))


@wp.func
def box_edge_point(half: wp.vec3, edge: int, along: float) -> wp.vec3:
    """Point of box edge ``edge`` (0..11) at ``along`` in {-1, +1} (box frame).

    Edge e runs along axis k = e // 4; the other two coordinates take the signs of bits 0 and 1.
    """
    k = edge // 4
    s1 = float(1.0)  # noqa: UP018 (Warp: a mutable typed local)
    s2 = float(1.0)  # noqa: UP018 (Warp: a mutable typed local)
    if edge % 2 == 1:
        s1 = -1.0
    if (edge // 2) % 2 == 1:
        s2 = -1.0
    if k == 0:
        return wp.vec3(along * half[0], s1 * half[1], s2 * half[2])
    if k == 1:
        return wp.vec3(s1 * half[0], along * half[1], s2 * half[2])
    return wp.vec3(s1 * half[0], s2 * half[1], along * half[2])


@wp.func
def box_axis_gap(n: wp.vec3, d: wp.vec3, ra: wp.mat33, ha: wp.vec3, rb: wp.mat33, hb: wp.vec3) -> float:
    """Gap [m] between two boxes projected on axis n (negative: overlap), -1e9 for a degenerate axis.

    ra, rb hold the boxes' world axes as rows; d is the centre offset.
    """
    ln = wp.length(n)
    if ln < 1.0e-6:
        return -1.0e9
    u = n / ln
    pa = ha[0] * wp.abs(wp.dot(ra[0], u)) + ha[1] * wp.abs(wp.dot(ra[1], u)) + ha[2] * wp.abs(wp.dot(ra[2], u))
    pb = hb[0] * wp.abs(wp.dot(rb[0], u)) + hb[1] * wp.abs(wp.dot(rb[1], u)) + hb[2] * wp.abs(wp.dot(rb[2], u))
    return wp.abs(wp.dot(d, u)) - pa - pb


@wp.func
def box_box_distance(tfa: wp.transform, ha: wp.vec3, tfb: wp.transform, hb: wp.vec3, cull: float) -> float:
    """Signed distance [m] of two boxes (see the module docstring)."""
    ra = wp.transpose(wp.quat_to_matrix(wp.transform_get_rotation(tfa)))
    rb = wp.transpose(wp.quat_to_matrix(wp.transform_get_rotation(tfb)))
    d = wp.transform_get_translation(tfb) - wp.transform_get_translation(tfa)
    gap = float(-1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    for i in range(3):
        gap = wp.max(gap, box_axis_gap(ra[i], d, ra, ha, rb, hb))
        gap = wp.max(gap, box_axis_gap(rb[i], d, ra, ha, rb, hb))
        for j in range(3):
            gap = wp.max(gap, box_axis_gap(wp.cross(ra[i], rb[j]), d, ra, ha, rb, hb))
    if gap <= 0.0:
        return gap  # overlapping: exact penetration depth (minimum overlap over the 15 axes)
    if gap > cull:
        return gap  # lower bound on the distance
    inv_a = wp.transform_inverse(tfa)
    inv_b = wp.transform_inverse(tfb)
    best = float(1.0e9)  # noqa: UP018 (Warp: a mutable typed local)
    for edge in range(12):
        # Edges of A in B's frame, then edges of B in A's frame.
        a0 = wp.transform_point(inv_b, wp.transform_point(tfa, box_edge_point(ha, edge, -1.0)))
        a1 = wp.transform_point(inv_b, wp.transform_point(tfa, box_edge_point(ha, edge, 1.0)))
        best = wp.min(best, segment_box_sdf_min(a0, a1, hb))
        b0 = wp.transform_point(inv_a, wp.transform_point(tfb, box_edge_point(hb, edge, -1.0)))
        b1 = wp.transform_point(inv_a, wp.transform_point(tfb, box_edge_point(hb, edge, 1.0)))
        best = wp.min(best, segment_box_sdf_min(b0, b1, ha))
    return best


@wp.func
def shape_pair_distance(
    type_a: int, tfa: wp.transform, size_a: wp.vec3, type_b: int, tfb: wp.transform, size_b: wp.vec3, cull: float
) -> float:
    """Signed distance [m] between two shapes given their world frames; needs type_a <= type_b."""
    pa = wp.transform_get_translation(tfa)
    pb = wp.transform_get_translation(tfb)
    if type_a == SHAPE_SPHERE:
        if type_b == SHAPE_SPHERE:
            return wp.length(pa - pb) - size_a[0] - size_b[0]
        if type_b == SHAPE_CAPSULE:
            b0 = capsule_endpoint(tfb, size_b[1], -1.0)
            b1 = capsule_endpoint(tfb, size_b[1], 1.0)
            return point_segment_distance(pa, b0, b1) - size_a[0] - size_b[0]
        return box_sdf(size_b, wp.transform_point(wp.transform_inverse(tfb), pa)) - size_a[0]
    if type_a == SHAPE_CAPSULE:
        a0 = capsule_endpoint(tfa, size_a[1], -1.0)
        a1 = capsule_endpoint(tfa, size_a[1], 1.0)
        if type_b == SHAPE_CAPSULE:
            b0 = capsule_endpoint(tfb, size_b[1], -1.0)
            b1 = capsule_endpoint(tfb, size_b[1], 1.0)
            return segment_segment_distance(a0, a1, b0, b1) - size_a[0] - size_b[0]
        bound = wp.length(pa - pb) - size_a[0] - size_a[1] - wp.length(size_b)
        if bound > cull:
            return bound
        inv_b = wp.transform_inverse(tfb)
        return segment_box_sdf_min(wp.transform_point(inv_b, a0), wp.transform_point(inv_b, a1), size_b) - size_a[0]
    bound = wp.length(pa - pb) - wp.length(size_a) - wp.length(size_b)
    if bound > cull:
        return bound
    return box_box_distance(tfa, size_a, tfb, size_b, cull)


@wp.func
def ordered_shape_distance(
    type_a: int, tfa: wp.transform, size_a: wp.vec3, type_b: int, tfb: wp.transform, size_b: wp.vec3, cull: float
) -> float:
    """:func:`shape_pair_distance` for shape types in either order."""
    if type_a <= type_b:
        return shape_pair_distance(type_a, tfa, size_a, type_b, tfb, size_b, cull)
    return shape_pair_distance(type_b, tfb, size_b, type_a, tfa, size_a, cull)


@wp.kernel
def pair_distance_kernel(
    # Model:
    pair_shape: wp.array(dtype=wp.vec2i),
    shape_type: wp.array(dtype=wp.int32),
    shape_size: wp.array(dtype=wp.vec3),
    # Inputs:
    shape_tf_in: wp.array2d(dtype=wp.transform),
    cull: float,
    # Outputs:
    dist_out: wp.array2d(dtype=wp.float32),
):
    worldid, pairid = wp.tid()
    a = pair_shape[pairid][0]
    b = pair_shape[pairid][1]
    tfa = shape_tf_in[worldid, a]
    tfb = shape_tf_in[worldid, b]
    dist_out[worldid, pairid] = ordered_shape_distance(
        shape_type[a], tfa, shape_size[a], shape_type[b], tfb, shape_size[b], cull
    )


@wp.func
def bounding_sphere_gap(tfa: wp.transform, tfb: wp.transform, radius_a: float, radius_b: float) -> float:
    """|c_a - c_b| - r_a - r_b [m]: the gap of the two shapes' bounding spheres, a lower bound on their distance."""
    return wp.length(wp.transform_get_translation(tfa) - wp.transform_get_translation(tfb)) - radius_a - radius_b


@wp.func
def record_pair_distance(
    worldid: int,
    a: int,
    b: int,
    d: float,
    margin: float,
    shape_body: wp.array(dtype=wp.int32),
    count_out: wp.array(dtype=wp.int32),
    min_dist_out: wp.array(dtype=wp.float32),
    body_flag_out: wp.array2d(dtype=wp.int32),
):
    """Pose ``worldid``'s outputs of the pair (shape a, shape b) at distance d [m]: the minimum, and where d is below
    the margin, the count and both bodies' flags."""
    wp.atomic_min(min_dist_out, worldid, d)
    if d < margin:
        wp.atomic_add(count_out, worldid, 1)
        body_flag_out[worldid, shape_body[a]] = 1
        body_flag_out[worldid, shape_body[b]] = 1


@wp.kernel
def pair_contact_kernel(
    # Model:
    pair_shape: wp.array(dtype=wp.vec2i),
    shape_body: wp.array(dtype=wp.int32),
    shape_type: wp.array(dtype=wp.int32),
    shape_size: wp.array(dtype=wp.vec3),
    shape_radius: wp.array(dtype=wp.float32),
    # Inputs:
    shape_tf_in: wp.array2d(dtype=wp.transform),
    margin: float,
    # Outputs (zeroed / min_dist_out set large by the caller):
    count_out: wp.array(dtype=wp.int32),
    min_dist_out: wp.array(dtype=wp.float32),
    body_flag_out: wp.array2d(dtype=wp.int32),
):
    """The pair test in one pass (the CPU's): each (pose, pair) thread takes the bounding-sphere test and, where it
    passes, the exact distance. Threads run one after another on the CPU, so the few that pass cost only their own
    time; on CUDA a warp pays for its costliest lane, hence the two passes below there."""
    worldid, pairid = wp.tid()
    a = pair_shape[pairid][0]
    b = pair_shape[pairid][1]
    tfa = shape_tf_in[worldid, a]
    tfb = shape_tf_in[worldid, b]
    d = bounding_sphere_gap(tfa, tfb, shape_radius[a], shape_radius[b])
    if d <= margin:
        d = ordered_shape_distance(shape_type[a], tfa, shape_size[a], shape_type[b], tfb, shape_size[b], margin)
    record_pair_distance(worldid, a, b, d, margin, shape_body, count_out, min_dist_out, body_flag_out)


@wp.kernel
def pair_sphere_kernel(
    # Model:
    pair_shape: wp.array(dtype=wp.vec2i),
    shape_radius: wp.array(dtype=wp.float32),
    # Inputs:
    shape_tf_in: wp.array2d(dtype=wp.transform),
    margin: float,
    # Outputs (zeroed / min_dist_out set large by the caller):
    min_dist_out: wp.array(dtype=wp.float32),
    candidate_count_out: wp.array(dtype=wp.int32),
    candidate_out: wp.array(dtype=wp.int32),
):
    """Pass 1 of the pair test on CUDA: the bounding-sphere gap |c_a - c_b| - r_a - r_b, a lower bound on the pair's
    distance. Pairs above the margin only need to be known as "above" (their gap goes into the pose's minimum); the
    rest are appended to ``candidate_out`` as pose * pair_count + pair for pass 2."""
    worldid, pairid = wp.tid()
    a = pair_shape[pairid][0]
    b = pair_shape[pairid][1]
    gap = bounding_sphere_gap(shape_tf_in[worldid, a], shape_tf_in[worldid, b], shape_radius[a], shape_radius[b])
    if gap <= margin:
        slot = wp.atomic_add(candidate_count_out, 0, 1)
        candidate_out[slot] = worldid * pair_shape.shape[0] + pairid
    else:
        wp.atomic_min(min_dist_out, worldid, gap)


@wp.kernel
def candidate_contact_kernel(
    # Model:
    pair_shape: wp.array(dtype=wp.vec2i),
    shape_body: wp.array(dtype=wp.int32),
    shape_type: wp.array(dtype=wp.int32),
    shape_size: wp.array(dtype=wp.vec3),
    # Inputs:
    shape_tf_in: wp.array2d(dtype=wp.transform),
    margin: float,
    candidate_count_in: wp.array(dtype=wp.int32),
    candidate_in: wp.array(dtype=wp.int32),
    # Outputs:
    count_out: wp.array(dtype=wp.int32),
    min_dist_out: wp.array(dtype=wp.float32),
    body_flag_out: wp.array2d(dtype=wp.int32),
):
    """Pass 2: the exact distance (culled at the margin) of each candidate of pass 1. The launch covers every
    (pose, pair), so no candidate list can overflow; threads past the list's length return at once, and the ones
    that work sit side by side in whole warps instead of one per warp among cheap rejections."""
    slotid = wp.tid()
    if slotid >= candidate_count_in[0]:
        return
    pair_count = pair_shape.shape[0]
    worldid = candidate_in[slotid] // pair_count
    pairid = candidate_in[slotid] - worldid * pair_count
    a = pair_shape[pairid][0]
    b = pair_shape[pairid][1]
    tfa = shape_tf_in[worldid, a]
    tfb = shape_tf_in[worldid, b]
    d = ordered_shape_distance(shape_type[a], tfa, shape_size[a], shape_type[b], tfb, shape_size[b], margin)
    record_pair_distance(worldid, a, b, d, margin, shape_body, count_out, min_dist_out, body_flag_out)


@wp.kernel
def shape_distance_kernel(
    # Inputs:
    type_a: wp.array(dtype=wp.int32),
    tf_a: wp.array(dtype=wp.transform),
    size_a: wp.array(dtype=wp.vec3),
    type_b: wp.array(dtype=wp.int32),
    tf_b: wp.array(dtype=wp.transform),
    size_b: wp.array(dtype=wp.vec3),
    cull: float,
    # Outputs:
    dist_out: wp.array(dtype=wp.float32),
):
    queryid = wp.tid()
    dist_out[queryid] = ordered_shape_distance(
        type_a[queryid], tf_a[queryid], size_a[queryid], type_b[queryid], tf_b[queryid], size_b[queryid], cull
    )


def _shape_tf_array(model: KinematicsModel, body_pos: np.ndarray, body_quat: np.ndarray) -> wp.array:
    body_pos = np.asarray(body_pos)
    body_quat = np.asarray(body_quat)
    if body_pos.ndim == 2:
        body_pos, body_quat = body_pos[None], body_quat[None]
    b = model.body_count
    if body_pos.shape[1:] != (b, 3) or body_quat.shape[1:] != (b, 4) or body_pos.shape[0] != body_quat.shape[0]:
        from robotmdm.robot.errors import InputError

        raise InputError(
            f"body frames: expected (N, {b}, 3) and (N, {b}, 4), got {body_pos.shape} and {body_quat.shape}"
        )
    body_tf = wp.array(transforms_from_numpy(body_pos, body_quat), dtype=wp.transform, device=model.device)
    shape_tf = wp.empty((body_tf.shape[0], model.shape_count), dtype=wp.transform, device=model.device)
    return shape_transforms_warp(model, body_tf, shape_tf)


def pair_distances_warp(model: KinematicsModel, shape_tf: wp.array, dist_out: wp.array, cull: float = NO_CULL):
    """Device-level: signed distances (N, pair_count) of every self-collision pair, in place, from
    the shapes' world frames (N, shape_count) (``fk.shape_transforms_warp``)."""
    launch(
        pair_distance_kernel,
        dim=(shape_tf.shape[0], model.pair_count),
        inputs=[model.pair_shape, model.shape_type, model.shape_size, shape_tf, float(cull)],
        outputs=[dist_out],
        device=model.device,
    )
    return dist_out


@dataclass
class PairContactScratch:
    """Work buffers of the two-pass :func:`pair_contacts_warp` for N poses: ``candidate_count`` (1,) int32 and
    ``candidate`` (N * pair_count,) int32, the flattened (pose, pair) ids that pass the bounding-sphere test.
    Allocate once (:func:`pair_contact_scratch`) where the test runs inside a CUDA graph."""

    candidate_count: wp.array
    candidate: wp.array


def pair_contact_scratch(model: KinematicsModel, poses: int) -> PairContactScratch:
    """Scratch for :func:`pair_contacts_warp` on up to ``poses`` poses."""
    return PairContactScratch(
        candidate_count=wp.zeros(1, dtype=wp.int32, device=model.device),
        candidate=wp.zeros(max(int(poses), 1) * model.pair_count, dtype=wp.int32, device=model.device),
    )


def pair_contacts_warp(
    model: KinematicsModel,
    shape_tf: wp.array,
    margin: float,
    count_out: wp.array,
    min_dist_out: wp.array,
    body_flag_out: wp.array,
    scratch: PairContactScratch | None = None,
    two_pass: bool | None = None,
) -> None:
    """Device-level: per pose, the number of pairs closer than ``margin``, the smallest distance
    (exact where below ``margin``, else a lower bound) and per-body flags; resets the outputs.
    ``shape_tf`` holds the shapes' world frames (N, shape_count) (``fk.shape_transforms_warp``).

    ``two_pass`` (default: on CUDA devices) runs the bounding-sphere gap of every (pose, pair), then the exact
    distance of the few that pass (5.8 of 223 pairs per library pose at margin 0: bench/self_collision_pairs.py),
    packed into whole warps; otherwise one kernel does both (``pair_contact_kernel``). Same outputs either way.
    ``scratch`` holds the two-pass candidate list (allocated here when None; pass one made for at least N poses
    where the call is captured in a CUDA graph)."""
    n = shape_tf.shape[0]
    if two_pass is None:
        two_pass = wp.get_device(model.device).is_cuda
    count_out.zero_()
    body_flag_out.zero_()
    min_dist_out.fill_(NO_CULL)
    if not two_pass:
        launch(
            pair_contact_kernel,
            dim=(n, model.pair_count),
            inputs=[
                model.pair_shape,
                model.shape_body,
                model.shape_type,
                model.shape_size,
                model.shape_radius,
                shape_tf,
                float(margin),
            ],
            outputs=[count_out, min_dist_out, body_flag_out],
            device=model.device,
        )
        return
    if scratch is None:
        scratch = pair_contact_scratch(model, n)
    elif scratch.candidate.shape[0] < n * model.pair_count:
        raise ValueError(f"pair_contacts_warp: scratch for {scratch.candidate.shape[0]} (pose, pair) ids, {n} poses")
    scratch.candidate_count.zero_()
    launch(
        pair_sphere_kernel,
        dim=(n, model.pair_count),
        inputs=[model.pair_shape, model.shape_radius, shape_tf, float(margin)],
        outputs=[min_dist_out, scratch.candidate_count, scratch.candidate],
        device=model.device,
    )
    launch(
        candidate_contact_kernel,
        dim=n * model.pair_count,
        inputs=[
            model.pair_shape,
            model.shape_body,
            model.shape_type,
            model.shape_size,
            shape_tf,
            float(margin),
            scratch.candidate_count,
            scratch.candidate,
        ],
        outputs=[count_out, min_dist_out, body_flag_out],
        device=model.device,
    )


def self_collision_distances(
    robot: RobotDescription | KinematicsModel | None,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    device: str | None = "cpu",
) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distances of all self-collision pairs.

    Args:
        body_pos: body frames (N, body_count, 3) [m]; body_quat: (N, body_count, 4) (w, x, y, z).

    Returns:
        dist (N, pair_count) [m] (negative: penetration depth) and pairs (pair_count, 2) shape ids.
    """
    model = kinematics_model(robot, device)
    shape_tf = _shape_tf_array(model, body_pos, body_quat)
    dist = wp.empty((shape_tf.shape[0], model.pair_count), dtype=wp.float32, device=model.device)
    pair_distances_warp(model, shape_tf, dist)
    return dist.numpy(), model.pair_shape.numpy().reshape(-1, 2)


def bounding_sphere_gaps(
    robot: RobotDescription | KinematicsModel | None,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    device: str | None = "cpu",
) -> tuple[np.ndarray, np.ndarray]:
    """The first test of :func:`pair_contacts_warp` (its bounding spheres): per pose and pair, the distance of the
    two shapes' centres minus their bounding radii [m] (sphere r, capsule r + h, box |half extents|), a lower bound
    on the pair's signed distance; only pairs at or below the margin go on to the exact distance.

    Args:
        body_pos: body frames (N, body_count, 3) [m]; body_quat: (N, body_count, 4) (w, x, y, z).

    Returns:
        gaps (N, pair_count) [m] and pairs (pair_count, 2) shape ids.
    """
    model = kinematics_model(robot, device)
    centres = _shape_tf_array(model, body_pos, body_quat).numpy()[..., :3]  # (N, shapes, 3)
    radius = model.shape_radius.numpy()
    pairs = model.pair_shape.numpy().reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    return np.linalg.norm(centres[:, a] - centres[:, b], axis=-1) - radius[a] - radius[b], pairs


def self_collision_contacts(
    robot: RobotDescription | KinematicsModel | None,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    margin: float = 0.0,
    device: str | None = "cpu",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs closer than ``margin`` [m] (positive: near misses count; negative: tolerate shallow
    penetration). Returns body flags (N, body_count) bool, pair counts (N,) int and the smallest
    pair distance (N,) [m] (exact where below ``margin``, else a lower bound)."""
    model = kinematics_model(robot, device)
    shape_tf = _shape_tf_array(model, body_pos, body_quat)
    n = shape_tf.shape[0]
    count = wp.empty(n, dtype=wp.int32, device=model.device)
    min_dist = wp.empty(n, dtype=wp.float32, device=model.device)
    flags = wp.empty((n, model.body_count), dtype=wp.int32, device=model.device)
    pair_contacts_warp(model, shape_tf, margin, count, min_dist, flags)
    return flags.numpy().astype(bool), count.numpy(), min_dist.numpy()


def colliding_bodies(
    robot: RobotDescription | KinematicsModel | None,
    body_pos: np.ndarray,
    body_quat: np.ndarray,
    margin: float = 0.0,
    device: str | None = "cpu",
) -> np.ndarray:
    """(N, body_count) bool: bodies in at least one self-collision pair closer than ``margin`` [m]."""
    return self_collision_contacts(robot, body_pos, body_quat, margin, device)[0]


def shape_distances(
    type_a: np.ndarray,
    pos_a: np.ndarray,
    quat_a: np.ndarray,
    size_a: np.ndarray,
    type_b: np.ndarray,
    pos_b: np.ndarray,
    quat_b: np.ndarray,
    size_b: np.ndarray,
    device: str | None = "cpu",
    cull: float = NO_CULL,
) -> np.ndarray:
    """Signed distances [m] of M arbitrary shape pairs: types (M,), world positions (M, 3),
    quaternions (M, 4) (w, x, y, z), sizes (M, 3) as in RobotDescription.shape_size."""
    from robotmdm.kernels.warp_util import resolve_device

    dev = resolve_device(device)
    ta = np.ascontiguousarray(np.asarray(type_a, dtype=np.int32).reshape(-1))
    tb = np.ascontiguousarray(np.asarray(type_b, dtype=np.int32).reshape(-1))
    m = ta.shape[0]

    def tf(p, q):
        p = as_batch(p, 3, "pos")
        q = as_batch(q, 4, "quat")
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        rows = np.concatenate([p, wxyz_to_xyzw(q)], axis=1).astype(np_float)
        return wp.array(rows, dtype=wp.transform, device=dev)

    def vec(s):
        return wp.array(as_batch(s, 3, "size").astype(np_float), dtype=wp.vec3, device=dev)

    out = wp.empty(m, dtype=wp.float32, device=dev)
    launch(
        shape_distance_kernel,
        dim=m,
        inputs=[
            wp.array(ta, dtype=wp.int32, device=dev),
            tf(pos_a, quat_a),
            vec(size_a),
            wp.array(tb, dtype=wp.int32, device=dev),
            tf(pos_b, quat_b),
            vec(size_b),
            float(cull),
        ],
        outputs=[out],
        device=dev,
    )
    return out.numpy()
