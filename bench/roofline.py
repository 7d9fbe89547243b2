"""Roofline estimate of one world-step of our simulator: FLOPs and bytes, from the model's sizes.

``world_step_roofline()`` counts, per world and physics step (the per-policy-step work divided by
the decimation), the floating-point operations of every stage and the bytes each kernel of the
per-kernel (CUDA) path reads and writes in global memory:

* FLOPs: one multiply, add, divide or square root = 1 FLOP (a fused multiply-add = 2). The
  dominant terms are exact functions of the sizes: the CRBA's entries (the ancestor pattern of
  the 26 x 26 mass matrix), the dense Cholesky factorisation (sum_j (2j+1)(D-j) ~ D^3/3)
  and its two triangular solves (2 D^2), or the tree L^T D L (sum over ancestor pairs of the
  depth); the per-body and per-point work (rotations, spatial cross products, inertia products)
  is counted once per operation below (constants ``*_FLOPS``), the way Warp's builtins compute it.
* Bytes: the kernel inputs and outputs of the per-kernel path, float32 / int32 = 4 B each, once
  per kernel (the state, the randomised per-world model fields, the body kinematics, wrenches,
  contact anchors and delay buffer handed between kernels). Model fields shared by all worlds and
  the per-thread scratch (cdofs, spatial work vectors, the 26 x 26 system, which the factorisation
  reads ~D^3/3 times) are not in it: they are cached on chip or per thread (their accesses are
  ``scratch_bytes_per_world_step``, for a kernel whose scratch spills). So the byte count
  is what the step must move through DRAM at least, for an L2 that cannot hold the worlds' state
  between kernels (16384 worlds x ~5 KB = 80 MB > the H100's 50 MB L2).

``fractions(rate, roofline, peak_flops, peak_bytes)`` gives the measured rate as a fraction of
each limit and of the roofline bound min(peak_flops / flops, peak_bytes / bytes). H100 SXM:
3.35e12 B/s HBM3, 66.9e12 FLOP/s fp32 (non-tensor).
"""

from __future__ import annotations

import numpy as np

H100_PEAK_BYTES_PER_S = 3.35e12
"""H100 SXM HBM3 bandwidth [B/s]."""
H100_PEAK_FLOPS = 66.9e12
"""H100 SXM fp32 non-tensor peak [FLOP/s] (132 SMs x 128 FP32 lanes x 2 x 1.98 GHz)."""

# Operation costs [FLOP] of the Warp builtins the kernels use (multiplies + adds + divisions + sqrt).
CROSS_FLOPS = 9  # 6 mul + 3 sub
DOT3_FLOPS = 5
QUAT_MUL_FLOPS = 28  # 16 mul + 12 add
QUAT_ROTATE_FLOPS = 30  # v + 2 w (u x v) + 2 u x (u x v)
QUAT_NORMALIZE_FLOPS = 12  # 4 mul + 3 add + sqrt + 4 div
QUAT_FROM_AXIS_ANGLE_FLOPS = 6  # half angle, sin, cos, 3 mul
QUAT_TO_MATRIX_FLOPS = 30
MAT33_MUL_FLOPS = 45  # 27 mul + 18 add
MAT33_VEC_FLOPS = 15
INERTIA_MUL_FLOPS = MAT33_VEC_FLOPS + CROSS_FLOPS + 3 + 3 + CROSS_FLOPS + 3  # (I w + h x v, m v - h x w)

# Per-item costs built from the ones above (see kernels/dynamics.py, contact.py, actuators.py).
FK_BODY_FLOPS = (
    QUAT_MUL_FLOPS * 2 + QUAT_FROM_AXIS_ANGLE_FLOPS + QUAT_ROTATE_FLOPS * 3 + 9 + QUAT_NORMALIZE_FLOPS  # pose
    + QUAT_ROTATE_FLOPS * 2 + 3 + 3 + CROSS_FLOPS * 2 + 9  # axis, anchor, origin velocity
    + QUAT_ROTATE_FLOPS + 3  # CoM in the world
)  # fmt: skip
RNEA_BODY_FLOPS = (
    CROSS_FLOPS + 3  # velocity at O
    + 3 + QUAT_MUL_FLOPS + QUAT_TO_MATRIX_FLOPS + 9 + MAT33_MUL_FLOPS  # R diag(I) R^T
    + DOT3_FLOPS + 9 + 9 + 9 + 3  # parallel axes I_O, h = m c
    + QUAT_ROTATE_FLOPS * 2 + 3 + CROSS_FLOPS + 2 * CROSS_FLOPS + 3 + 6 + 6  # cdof, bias acceleration
    + 2 * INERTIA_MUL_FLOPS + 3 * CROSS_FLOPS + CROSS_FLOPS + 15  # F = I A + V xf I V - F_ext
)  # fmt: skip
RNEA_BACKWARD_BODY_FLOPS = 3 + 3 + 3 + 1 + 9  # F_ang, F_lin, h, m, I_O into the parent
CONTACT_POINT_FLOPS = QUAT_ROTATE_FLOPS + 3 + 1  # transform the point, depth
CONTACT_FORCE_FLOPS = 3 + CROSS_FLOPS + 6 + 4 + 10 + 4 + 8 + 3 + CROSS_FLOPS + 3 + 6  # touching point
ACTUATOR_FLOPS = 4 + 6 + 3 + 2  # PD, envelope, clamp
SHAPE_TF_FLOPS = QUAT_ROTATE_FLOPS + 3 + QUAT_MUL_FLOPS
PAIR_CULL_FLOPS = 3 + DOT3_FLOPS + 1 + 2 + 1  # bounding spheres


def _dof_parents(body_parent: np.ndarray) -> np.ndarray:
    """lambda(i) of every dof (kernels/dynamics.dof_parent)."""
    B = len(body_parent)
    lam = [-1, 0, 1, 2, 3, 4]
    for b in range(1, B):
        p = int(body_parent[b])
        lam.append(5 if p == 0 else p + 5)
    return np.array(lam)


def _ancestors(lam: np.ndarray, i: int) -> list[int]:
    out, j = [], int(lam[i])
    while j >= 0:
        out.append(j)
        j = int(lam[j])
    return out


def world_step_roofline(robot=None, decimation: int = 5, touching_points: int = 8, solver: str = "dense") -> dict:
    """FLOPs and bytes of one world-step (physics step of one world), with their breakdown.

    Args:
        robot: the description (default: the shipped biped).
        decimation: physics steps per policy step (the per-policy-step work is divided by it).
        touching_points: contact points touching the floor (8: the two soles' corners, standing).
        solver: 'dense' (the CUDA path: full CRBA, dense Cholesky) or 'tree' (the CPU path).
    """
    from robotmdm.kernels.contact import contact_points
    from robotmdm.robot.description import load_robot

    robot = robot if robot is not None else load_robot()
    B, J, S = robot.body_count, robot.joint_count, robot.shape_count
    D = 6 + J
    P = contact_points(robot).point_count
    pairs = len(robot.self_collision_pairs())
    K = 2  # action-delay ring buffer (max delay 1 + 1)
    lam = _dof_parents(robot.body_parent)
    anc = [_ancestors(lam, i) for i in range(D)]
    nnz_lower = int(sum(len(a) + 1 for a in anc))  # M[i, k], k = i or an ancestor dof

    flops: dict[str, float] = {}
    flops["body_kinematics"] = (B - 1) * FK_BODY_FLOPS + QUAT_NORMALIZE_FLOPS + QUAT_ROTATE_FLOPS * 2
    flops["contact"] = P * CONTACT_POINT_FLOPS + touching_points * CONTACT_FORCE_FLOPS
    flops["actuators"] = J * ACTUATOR_FLOPS
    flops["rnea_bias"] = B * RNEA_BODY_FLOPS + (B - 1) * RNEA_BACKWARD_BODY_FLOPS + D * (2 * DOT3_FLOPS + 1) + 2 * J
    flops["crba"] = D * INERTIA_MUL_FLOPS + nnz_lower * (2 * DOT3_FLOPS + 1) + J
    if solver == "dense":
        # Cholesky: column j costs j multiply-adds + sqrt for the diagonal, then (D-1-j) entries of
        # j multiply-adds + 1 multiply each; forward and back substitution 2 x (D^2 - D) + 2 D.
        flops["factorisation"] = float(sum(2 * j + 1 + (D - 1 - j) * (2 * j + 1) for j in range(D)))
        flops["triangular_solves"] = float(2 * (D * D - D) + 2 * D)
    elif solver == "tree":
        # L^T D L: for each ancestor i of k, a = A[k, i] / A[k, k] and A[i, j] -= a A[k, j] over
        # j = i and i's ancestors (2 FLOP each); solves: 2 FLOP per strictly-lower entry, twice, + D.
        flops["factorisation"] = float(sum(1 + 2 * (len(anc[i]) + 1) for k in range(D) for i in anc[k]))
        flops["triangular_solves"] = float(4 * (nnz_lower - D) + 2 * D)
    else:
        raise ValueError(f"solver must be 'dense' or 'tree', got {solver!r}")
    flops["implicit_terms_integration"] = float(J * 12 + D * 4 + QUAT_FROM_AXIS_ANGLE_FLOPS + QUAT_MUL_FLOPS + 20)
    per_policy = {
        "body_kinematics": flops["body_kinematics"],
        "contact_flags": P * CONTACT_POINT_FLOPS,
        "nan_guard": float(20 + 4 * J),
        "self_collision": S * SHAPE_TF_FLOPS + pairs * PAIR_CULL_FLOPS,
    }
    flops["per_policy_step_share"] = sum(per_policy.values()) / decimation

    # Bytes of the per-kernel path (4 B per float / int read or written by a kernel, per world).
    state = 3 + 4 + 3 + 3 + 2 * J  # root pos, quat, lin / ang velocity, q, qd
    body_kin = B * (7 + 6 + 3)  # body_q, body_qd, body_com_world
    rand_body = B * (1 + 3 + 3 + 4)  # mass, CoM, inertia, inertia frame (per world)
    words: dict[str, float] = {}
    words["body_kinematics"] = state + B * 3 + body_kin
    words["contact"] = B * 6 + 2 + B * (7 + 6) + S + P * 4 * 2 + B * 6 * 2 + S + 2  # clear, read, anchors r/w
    words["pushes"] = 2 * 7 + 6 * 2
    words["actuators"] = 4 * J + 1 + 2 * J + J + 1 + K * J + J + 2 * J + 2  # params, state, target, history, out
    words["dynamics"] = rand_body + 2 * J + 3 + state + body_kin + B * 6 + J + D + J + 3 * D + state
    words["per_policy_step_share"] = (state * 2 + body_kin + B * 13 + S * 7 * 2 + 3 + P * 4) / decimation
    bytes_ = {k: 4.0 * v for k, v in words.items()}
    # Accesses to the per-world scratch of the dynamics (not in bytes_: on chip if the caches hold it).
    if solver == "dense":
        system = D * D + 2 * nnz_lower + J + sum((D - 1 - j) * (2 * j + 2) + 2 * j + 2 for j in range(D)) + 2 * D * D
    else:
        system = nnz_lower + J + sum(2 + 3 * (len(anc[i]) + 1) for k in range(D) for i in anc[k]) + 6 * nnz_lower
    work = B * (8 * 3 + 1 + 9) * 3 + D * 6 * (2 + 2 * 4)  # spatial vectors, composites; cdof reads
    scratch = {"system_matrix": 4.0 * system, "spatial_work": 4.0 * work}
    return {
        "engine": "roofline-estimate",
        "solver": solver,
        "decimation": decimation,
        "sizes": {"bodies": B, "joints": J, "dofs": D, "shapes": S, "contact_points": P, "pairs": pairs},
        "mass_matrix_nnz_lower": nnz_lower,
        "touching_points": touching_points,
        "flops_per_world_step": float(sum(flops.values())),
        "bytes_per_world_step": float(sum(bytes_.values())),
        "flops": flops,
        "bytes": bytes_,
        "scratch_bytes_per_world_step": float(sum(scratch.values())),
        "scratch_bytes": scratch,
    }


def fractions(
    world_steps_per_s: float,
    roofline: dict,
    peak_flops: float = H100_PEAK_FLOPS,
    peak_bytes_per_s: float = H100_PEAK_BYTES_PER_S,
) -> dict:
    """A measured rate against the roofline: achieved FLOP/s and B/s, their fractions of the peaks,
    the bound min(peak_flops / flops, peak_bytes / bytes) [world-steps/s] and the fraction of it."""
    f, b = roofline["flops_per_world_step"], roofline["bytes_per_world_step"]
    bound = min(peak_flops / f, peak_bytes_per_s / b)
    return {
        "achieved_flops_per_s": world_steps_per_s * f,
        "achieved_bytes_per_s": world_steps_per_s * b,
        "flop_fraction": world_steps_per_s * f / peak_flops,
        "bandwidth_fraction": world_steps_per_s * b / peak_bytes_per_s,
        "arithmetic_intensity_flop_per_byte": f / b,
        "roofline_bound_world_steps_per_s": bound,
        "limited_by": "compute" if peak_flops / f < peak_bytes_per_s / b else "memory",
        "fraction_of_roofline": world_steps_per_s / bound,
    }


def annotate(records: list[dict]) -> dict | None:
    """Add ``roofline`` (fractions of the H100 limits) to every CUDA record of our engine, and return
    the ``roofline-estimate`` record (None when there is no CUDA record)."""
    cuda = [r for r in records if str(r.get("device", "")).startswith("cuda")]
    if not cuda:
        return None
    est = world_step_roofline()
    for r in cuda:
        if r.get("engine") == "robotmdm-warp" and r.get("world_steps_per_s"):
            r["roofline"] = fractions(r["world_steps_per_s"], est)
    est.update({"device": cuda[0]["device"], "card": cuda[0].get("card"), "world_count": 0})
    est["peaks"] = {"flops_per_s": H100_PEAK_FLOPS, "bytes_per_s": H100_PEAK_BYTES_PER_S, "card": "H100 SXM"}
    return est


if __name__ == "__main__":  # print the estimate
    for solver in ("dense", "tree"):
        est = world_step_roofline(solver=solver)
        print(
            f"{solver}: {est['flops_per_world_step']:,.0f} FLOP, {est['bytes_per_world_step']:,.0f} B per world-step"
            f" (+ {est['scratch_bytes_per_world_step']:,.0f} B of scratch accesses)"
        )
        for k, v in est["flops"].items():
            print(f"  {k:<28}{v:>10,.0f} FLOP")
        for k, v in est["bytes"].items():
            print(f"  {k:<28}{v:>10,.0f} B")
        fr = fractions(16.79e6, est)
        print(
            f"  at 16.79 M world-steps/s: {fr['flop_fraction']:.1%} of fp32 peak,"
            f" {fr['bandwidth_fraction']:.1%} of HBM,"
            f" bound {fr['roofline_bound_world_steps_per_s'] / 1e6:.1f} M ({fr['limited_by']}),"
            f" {fr['fraction_of_roofline']:.1%} of it"
        )
