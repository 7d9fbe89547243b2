"""Projecting a retargeted reference onto what the robot can do, and reporting what changed.

A retargeted human clip keeps the human's timing and amplitudes: arm joints reach several times
the servos' no-load speed, joints sit on their limits, and mocap noise gives accelerations the
actuators cannot produce. :func:`project_motion` returns the closest motion, frame for frame
(the same frames at the same times: smoothing is zero-phase, no time shift), that respects

* joint ranges:           lo_j + m <= y_j(t) <= hi_j - m,
* joint speeds per class:  |y_j(t+1) - y_j(t)| fps <= s_v vmax_j   (vmax: actuator no-load speed),
* joint accelerations:     |y_j(t+1) - 2 y_j(t) + y_j(t-1)| fps^2 <= s_a amax_j,
  amax_j = tau_max_j / (M_jj + armature_j), M_jj the joint-space inertia of the subtree moved by
  hinge j at the standing pose (a fixed-base bound: the torque alone accelerating the limb),

by solving, for every joint column x (T,) at once,

    min_y  1/2 |y - x|^2 + 1/2 lambda |D2 y|^2   s.t.  y in box, D1 y in box, D2 y in box,

a convex problem (an L2 projection with a second-difference smoothing term; lambda from the
smoothing cut-off: the unconstrained filter 1 / (1 + lambda (2 - 2 cos w)^2) has half power at
``cutoff_hz``). It is solved by ADMM with the splitting z0 = y, z1 = D1 y, z2 = D2 y:

    y   <- (I (1 + rho) + lambda D2^T D2 + rho D1^T D1 + rho D2^T D2)^-1
           (x + rho (z0 - u0) + rho D1^T (z1 - u1) + rho D2^T (z2 - u2))     (pentadiagonal, factored once)
    z_k <- clip(A_k y + u_k, box_k),   u_k <- u_k + A_k y - z_k.

The root trajectory (position, heading, tilt) is smoothed by the same filter. Then the feet are
put back on the ground: on frames where the source has a foot in contact the lowest sole point of
the feet in contact is moved to z = 0 (root height corrected, interpolated in between, no sole
below the ground), as retargeting does (:func:`ground_offset`).

:func:`motion_feasibility` measures a motion (features) against the same limits: peak and p99
joint speed per actuator class as a fraction of the limit, frames over a limit, peak acceleration,
root tilt and root height, and :func:`balance_report`: how often the reference's zero-moment point
(cart-table model of the robot's own CoM) leaves the support polygon of the feet on the ground,
which no joint-wise projection repairs; the import summary and each clip's meta carry it before
and after.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotmdm.robot.description import ACTUATOR_CLASS_ARM, ACTUATOR_CLASS_LEG, RobotDescription, load_robot
from robotmdm.robot.motion import (
    JOINT_POS,
    JOINT_VEL,
    ROOT_HEIGHT,
    MotionStates,
    features_from_states,
    heading_decompose,
    joint_velocities,
    root_tilt_deg,
)

CLASS_NAMES = {ACTUATOR_CLASS_LEG: "leg", ACTUATOR_CLASS_ARM: "arm"}
"""Report names of the actuator classes (the arm class holds the arm and neck servos)."""


@dataclass
class FeasibilityConfig:
    """Settings of the projection onto the robot's limits."""

    enabled: bool = True
    """Project imported clips (False: keep the retargeted reference as it is)."""
    speed_fraction: float = 0.85
    """Joint speeds are limited to this fraction of the actuator's no-load speed (headroom for the
    policy's corrections)."""
    accel_fraction: float = 0.5
    """Joint accelerations are limited to this fraction of tau_max / (M_jj + armature) (the rest
    of the torque holds the load)."""
    range_margin: float = 0.02
    """Joint positions are kept this far inside the joint ranges [rad]."""
    cutoff_hz: float = 6.0
    """Half-power frequency of the zero-phase smoothing of joints and root [Hz] (0: no smoothing)."""
    iterations: int = 300
    """Most ADMM iterations (it stops earlier once every bound holds to 0.1 % of itself)."""
    rho: float = 1.0
    """ADMM penalty."""
    ground: bool = True
    """Put the feet in contact back on the ground after the projection."""
    balance: bool = False
    """Before the projection, move the body over the feet where the robot's CoM leaves its support
    polygon (robot.mocap.retarget.rebalance: a smooth horizontal shift, feet kept, IK re-solved).
    Off by default: on the shared CMU clips it halves the CoM-outside frames but the shipped policy
    falls as often (docs/TRACKING.md)."""
    balance_margin: float = 0.015
    """CoM target distance inside the support polygon's edges [m]."""


# ----------------------------------------------------------------------------------------------
# limits
# ----------------------------------------------------------------------------------------------
def joint_inertia_diagonal(robot: RobotDescription) -> np.ndarray:
    """M_jj [kg m^2] (J,): inertia about hinge j of every body it moves, at the standing pose.

    M_jj = sum_b a^T R_b I_b R_b^T a + m_b |a x (c_b - p_j)|^2 over the bodies b of j's subtree,
    a the hinge's world axis, p_j its world anchor, c_b the body's world CoM (fixed base).
    """
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.rotations import quat_mul, quat_rotate, quat_to_matrix

    bp, bq = forward_kinematics(robot, robot.default_root_pos, robot.default_root_quat, robot.default_joint_pos)
    com = bp + quat_rotate(bq, robot.body_com)
    r_inertia = quat_to_matrix(quat_mul(bq, robot.body_iquat))  # principal frame in the world
    inertia_w = np.einsum("bij,bj,bkj->bik", r_inertia, robot.body_inertia, r_inertia)
    out = np.zeros(robot.joint_count)
    for j in range(robot.joint_count):
        b = int(robot.joint_body[j])
        axis = quat_rotate(bq[b], robot.joint_axis[j])
        anchor = bp[b] + quat_rotate(bq[b], robot.joint_pos[j])
        sub = [c for c in range(robot.body_count) if _descends(robot, c, b)]
        for c in sub:
            lever = np.cross(axis, com[c] - anchor)
            out[j] += axis @ inertia_w[c] @ axis + robot.body_mass[c] * lever @ lever
    return out


def _descends(robot: RobotDescription, body: int, ancestor: int) -> bool:
    while body >= 0:
        if body == ancestor:
            return True
        body = int(robot.body_parent[body])
    return False


_INERTIA: dict[int, np.ndarray] = {}


def joint_limits(robot: RobotDescription, cfg: FeasibilityConfig) -> dict[str, np.ndarray]:
    """Per-joint bounds used by the projection: lo, hi [rad], vmax [rad/s], amax [rad/s^2], (J,) each."""
    if id(robot) not in _INERTIA:
        _INERTIA[id(robot)] = joint_inertia_diagonal(robot)
    lo = robot.joint_range[:, 0] + cfg.range_margin
    hi = robot.joint_range[:, 1] - cfg.range_margin
    vmax = cfg.speed_fraction * robot.actuator_max_speed
    amax = cfg.accel_fraction * robot.actuator_torque_limit / (_INERTIA[id(robot)] + robot.joint_armature)
    return {"lo": lo, "hi": hi, "vmax": vmax, "amax": amax}


# ----------------------------------------------------------------------------------------------
# the projection
# ----------------------------------------------------------------------------------------------
def smoothing_weight(cutoff_hz: float, fps: float) -> float:
    """lambda with half power of 1 / (1 + lambda (2 - 2 cos w)^2) at w = 2 pi cutoff / fps."""
    if cutoff_hz <= 0:
        return 0.0
    w = 2.0 * np.pi * min(cutoff_hz / fps, 0.5)
    return float(1.0 / (2.0 - 2.0 * np.cos(w)) ** 2)


def _d1(y: np.ndarray) -> np.ndarray:
    return y[1:] - y[:-1]


def _d1t(v: np.ndarray) -> np.ndarray:
    z = np.zeros_like(v[:1])
    return np.concatenate([z, v]) - np.concatenate([v, z])


def _d2(y: np.ndarray) -> np.ndarray:
    return y[2:] - 2.0 * y[1:-1] + y[:-2]


def _d2t(w: np.ndarray) -> np.ndarray:
    z = np.zeros_like(w[:1])
    return np.concatenate([w, z, z]) - 2.0 * np.concatenate([z, w, z]) + np.concatenate([z, z, w])


def _normal_banded(t: int, c0: float, c1: float, c2: float) -> np.ndarray:
    """Upper banded storage (3, t) of c0 I + c1 D1^T D1 + c2 D2^T D2 (pentadiagonal)."""
    import scipy.sparse as sp

    d1 = sp.diags([-np.ones(t - 1), np.ones(t - 1)], [0, 1], shape=(t - 1, t))
    d2 = sp.diags([np.ones(t - 2), -2.0 * np.ones(t - 2), np.ones(t - 2)], [0, 1, 2], shape=(t - 2, t))
    h = (c0 * sp.eye(t) + c1 * (d1.T @ d1) + c2 * (d2.T @ d2)).tocsr()
    ab = np.zeros((3, t))
    for k in range(3):
        ab[2 - k, k:] = h.diagonal(k)
    return ab


def project_trajectories(
    x: np.ndarray,
    fps: float,
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
    vmax: np.ndarray | None = None,
    amax: np.ndarray | None = None,
    smooth: float = 0.0,
    iterations: int = 300,
    rho: float = 1.0,
    tol: float = 1e-3,
) -> np.ndarray:
    """ADMM solution of the module docstring's problem for the columns of x (T, C); bounds (C,) or None.

    Returns y (T, C). Without bounds (all None) this is the zero-phase smoothing filter alone.
    Every 10 iterations it stops when the speed and acceleration residuals |A_k y - z_k| are below
    ``tol`` times their bounds and the range residual below ``tol`` rad.
    """
    from scipy.linalg import cho_solve_banded, cholesky_banded

    x = np.asarray(x, dtype=np.float64)
    t, c = x.shape
    if t < 3:
        out = x.copy()
        if lo is not None:
            out = np.clip(out, lo, hi)
        return out
    big = np.full(c, np.inf)
    lo_ = -big if lo is None else np.asarray(lo, dtype=np.float64)
    hi_ = big if hi is None else np.asarray(hi, dtype=np.float64)
    v_ = big if vmax is None else np.asarray(vmax, dtype=np.float64) / fps  # per frame
    a_ = big if amax is None else np.asarray(amax, dtype=np.float64) / fps**2  # per frame^2
    constrained = lo is not None or vmax is not None or amax is not None
    r = rho if constrained else 0.0
    chol = cholesky_banded(_normal_banded(t, 1.0 + r, r, smooth + r))
    if not constrained:
        return cho_solve_banded((chol, False), x)
    z0, z1, z2 = np.clip(x, lo_, hi_), np.clip(_d1(x), -v_, v_), np.clip(_d2(x), -a_, a_)
    u0, u1, u2 = np.zeros_like(z0), np.zeros_like(z1), np.zeros_like(z2)
    y = x
    for it in range(iterations):
        rhs = x + r * (z0 - u0) + r * _d1t(z1 - u1) + r * _d2t(z2 - u2)
        y = cho_solve_banded((chol, False), rhs)
        g1, g2 = _d1(y), _d2(y)
        z0, z1, z2 = np.clip(y + u0, lo_, hi_), np.clip(g1 + u1, -v_, v_), np.clip(g2 + u2, -a_, a_)
        u0 += y - z0
        u1 += g1 - z1
        u2 += g2 - z2
        if it % 10 == 9:
            res = max(
                float(np.abs(y - z0).max()),
                float((np.abs(g1 - z1) / v_).max()),
                float((np.abs(g2 - z2) / a_).max()) if len(g2) else 0.0,
            )
            if res < tol:
                break
    return np.clip(y, lo_, hi_)


def ground_offset(sole: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Per-frame height correction [m]: contact soles to z = 0, interpolated, never below ground."""
    t = sole.shape[0]
    any_c = contacts.any(axis=1)
    lowest = sole.min(axis=1)
    if any_c.any():
        on = np.where(contacts, sole, np.inf).min(axis=1)
        idx = np.flatnonzero(any_c)
        off = np.interp(np.arange(t), idx, on[idx])
    else:
        off = np.full(t, lowest.min())
    return np.minimum(off, lowest)


def sole_heights(
    robot: RobotDescription,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    q: np.ndarray,
    body_frames: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Lowest z of each foot's collision shapes [m], shape (T, 2) (left, right as robot.foot_bodies).
    ``body_frames``: the poses' :func:`~robotmdm.robot.kinematics.forward_kinematics` where the caller has it."""
    from robotmdm.robot.kinematics import forward_kinematics, shape_frames, shape_z_extent

    bp, bq = body_frames if body_frames is not None else forward_kinematics(robot, root_pos, root_quat, q)
    feet = np.flatnonzero(np.isin(robot.shape_body, robot.foot_bodies))  # only the feet's shapes are measured
    lo = shape_z_extent(robot, *shape_frames(robot, bp, bq, feet), feet)[0]
    return np.stack([lo[:, robot.shape_body[feet] == fb].min(axis=1) for fb in robot.foot_bodies], axis=1)


def project_motion(
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    joint_pos: np.ndarray,
    contacts: np.ndarray | None,
    fps: float,
    robot: RobotDescription | None = None,
    cfg: FeasibilityConfig | None = None,
    soles: np.ndarray | None = None,
) -> tuple[MotionStates, dict]:
    """Project one retargeted clip (root_pos (T, 3) [m], root_quat (T, 4), joint_pos (T, J) [rad],
    contacts (T, 2) bool or None) onto the robot's limits. Returns the new states and a report of
    what changed (frames clipped, peak speeds before/after, tilt, height, sole heights). ``soles``: the input's
    :func:`sole_heights` (T, 2) [m] where the caller has them already."""
    from robotmdm.robot.rotations import quat_from_rotvec, quat_from_yaw, quat_mul, quat_normalize, quat_to_rotvec

    robot = robot or load_robot()
    cfg = cfg or FeasibilityConfig()
    lim = joint_limits(robot, cfg)
    lam = smoothing_weight(cfg.cutoff_hz, fps)
    q0 = np.asarray(joint_pos, dtype=np.float64)
    q = project_trajectories(q0, fps, lim["lo"], lim["hi"], lim["vmax"], lim["amax"], lam, cfg.iterations, cfg.rho)
    # Root: zero-phase smoothing of position, unwrapped heading and tilt (rotation vector of q_rel).
    psi, q_rel = heading_decompose(quat_normalize(np.asarray(root_quat, dtype=np.float64)))
    psi = np.unwrap(psi)
    tilt = quat_to_rotvec(q_rel)
    root = np.concatenate([np.asarray(root_pos, dtype=np.float64), psi[:, None], tilt], axis=1)
    root = project_trajectories(root, fps, smooth=lam) if lam > 0 else root
    pos = root[:, :3].copy()
    quat = quat_normalize(quat_mul(quat_from_yaw(root[:, 3]), quat_from_rotvec(root[:, 4:7])))
    if soles is None:
        soles = sole_heights(robot, np.asarray(root_pos, dtype=np.float64), root_quat, q0)
    soles_before = soles
    soles_after = sole_heights(robot, pos, quat, q)
    if cfg.ground:
        c = np.zeros((len(q), 2), dtype=bool) if contacts is None else np.asarray(contacts, dtype=bool)
        offset = ground_offset(soles_after, c)
        pos[:, 2] -= offset
        soles_after = soles_after - offset[:, None]  # a root shift in z moves every sole by as much
    states = MotionStates(pos, quat, q, joint_velocities(q, fps), fps)
    changed = np.abs(q - q0) > np.deg2rad(1.0)
    range_hit = (q0 < lim["lo"]) | (q0 > lim["hi"])
    report = {
        "frames": int(len(q)),
        "frames_range_clipped": int(range_hit.any(axis=1).sum()),
        "frames_changed_1deg": int(changed.any(axis=1).sum()),
        "max_joint_change_deg": float(np.degrees(np.abs(q - q0).max())) if len(q) else 0.0,
        "root_height_change_m": float(np.abs(pos[:, 2] - np.asarray(root_pos)[:, 2]).max()) if len(q) else 0.0,
        "sole_min_before_m": float(soles_before.min()) if len(q) else 0.0,
        "sole_min_after_m": float(soles_after.min()) if len(q) else 0.0,
    }
    return states, report


# ----------------------------------------------------------------------------------------------
# measuring a motion against the limits
# ----------------------------------------------------------------------------------------------
def motion_feasibility(
    features: np.ndarray, fps: float, robot: RobotDescription | None = None, balance: bool = True
) -> dict:
    """Measures of (n, 47) features against the robot's limits (speed fractions of the actuator
    no-load speed, acceleration from the joint velocities, root tilt [deg], root height [m]) and,
    with ``balance``, :func:`balance_report` (ZMP / CoM outside the feet)."""
    robot = robot or load_robot()
    f = np.asarray(features, dtype=np.float64)
    qd = np.abs(f[:, JOINT_VEL])
    ratio = qd / robot.actuator_max_speed
    q = f[:, JOINT_POS]
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    acc = np.abs(np.diff(f[:, JOINT_VEL], axis=0)) * fps if len(f) > 1 else np.zeros((1, qd.shape[1]))
    tilt = root_tilt_deg(f)
    out: dict = {}
    for cls, name in CLASS_NAMES.items():
        cols = robot.actuator_class == cls
        if not cols.any():
            continue
        out[f"peak_speed_{name}_rad_s"] = float(qd[:, cols].max())
        out[f"p99_speed_{name}_rad_s"] = float(np.percentile(qd[:, cols], 99))
        out[f"peak_speed_{name}_frac"] = float(ratio[:, cols].max())
        out[f"peak_accel_{name}_rad_s2"] = float(acc[:, cols].max())
    out["frames_over_speed"] = int((ratio > 1.0).any(axis=1).sum())
    out["frames_out_of_range"] = int(((q < lo - 1e-4) | (q > hi + 1e-4)).any(axis=1).sum())
    if balance:
        from robotmdm.robot.motion import states_from_features

        out.update(balance_report(states_from_features(f, fps), robot))
    out["root_tilt_median_deg"] = float(np.median(tilt))
    out["root_tilt_p95_deg"] = float(np.percentile(tilt, 95))
    out["root_height_median_m"] = float(np.median(f[:, ROOT_HEIGHT]))
    return out


def hull_distances(points: np.ndarray, mask: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, a signed distance-like measure of p_t (T, 2) to the convex hull of the points
    points_t (T, P, 2) where mask_t (T, P) [m]: the max over the hull's edges of n_e . (p - a_e),
    n_e the outward unit normal and a_e a vertex of edge e; negative inside (minus the distance to
    the nearest edge), positive outside (a lower bound of the distance, exact when the nearest hull
    feature is an edge); inf where the masked points span no area (a line, a point, none).
    A pair (i, j) is a hull edge with normal n when every masked point k has n . (x_k - x_i) <= 0;
    all pairs are tested at once, in blocks of frames. Returns (d (T,), n (T, 2), 0 where inf)."""
    t_all, n_pts = mask.shape
    ii, jj = np.triu_indices(n_pts, 1)
    d_out = np.full(t_all, np.inf)
    n_out = np.zeros((t_all, 2))
    for a in range(0, t_all, 512):
        x, m, q = points[a : a + 512], mask[a : a + 512], p[a : a + 512]
        e = x[:, jj] - x[:, ii]  # (T, M, 2)
        length = np.linalg.norm(e, axis=-1)
        ok_pair = m[:, ii] & m[:, jj] & (length > 1e-9)
        nrm = np.stack([e[..., 1], -e[..., 0]], axis=-1) / np.maximum(length, 1e-12)[..., None]
        rel = x[:, None, :, :] - x[:, ii][:, :, None, :]  # (T, M, P, 2): x_k - x_i
        side = np.einsum("tmkc,tmc->tmk", rel, nrm)  # (T, M, P)
        side = np.where(m[:, None, :], side, 0.0)
        width = np.abs(side).max(axis=-1)  # (T, M): extent of the set across the pair's line
        best_d = np.full(len(x), -np.inf)
        best_n = np.zeros((len(x), 2))
        for sgn in (1.0, -1.0):
            valid = ok_pair & (sgn * side <= 1e-9).all(axis=-1)
            dist = sgn * np.einsum("tmc,tmc->tm", q[:, None, :] - x[:, ii], nrm)
            dist = np.where(valid, dist, -np.inf)
            k = dist.argmax(axis=1)
            dk = dist[np.arange(len(x)), k]
            better = dk > best_d
            best_d = np.where(better, dk, best_d)
            best_n = np.where(better[:, None], sgn * nrm[np.arange(len(x)), k], best_n)
        area = (np.where(ok_pair, width, 0.0).max(axis=1) > 1e-6) & np.isfinite(best_d)
        d_out[a : a + 512] = np.where(area, best_d, np.inf)
        n_out[a : a + 512] = np.where(area[:, None], best_n, 0.0)
    return d_out, n_out


def hull_distance(points: np.ndarray, p: np.ndarray, with_normal: bool = False):
    """:func:`hull_distances` of one point p (2,) and one point set (n, 2); with ``with_normal``
    returns (distance, outward unit normal (2,) of the edge that attains it, or None)."""
    pts = np.asarray(points, dtype=np.float64)
    d, n = hull_distances(pts[None], np.ones((1, len(pts)), dtype=bool), np.asarray(p, dtype=np.float64)[None])
    if with_normal:
        return float(d[0]), (n[0] if np.isfinite(d[0]) else None)
    return float(d[0])


def com_and_support(robot: RobotDescription, root_pos, root_quat, joint_pos, contact_height: float = 0.01):
    """Whole-body CoM (T, 3) [m] and the support: (xy (T, P, 2) of the foot collision-box corners,
    mask (T, P) of those within ``contact_height`` of the ground; all False in flight)."""
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.rotations import quat_rotate

    bp, bq = forward_kinematics(robot, np.asarray(root_pos), np.asarray(root_quat), np.asarray(joint_pos))
    com_b = bp + quat_rotate(bq, np.broadcast_to(robot.body_com, bp.shape))
    com = (com_b * robot.body_mass[:, None]).sum(axis=1) / robot.total_mass
    # The sole face of each foot box (its 4 bottom corners): the points that can touch the ground.
    corners = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)], dtype=np.float64)
    pts = []
    for fb in robot.foot_bodies:
        for i in np.flatnonzero(robot.shape_body == fb):
            local = robot.shape_pos[i] + quat_rotate(
                np.broadcast_to(robot.shape_quat[i], (4, 4)), corners * robot.shape_size[i]
            )
            pts.append(bp[:, fb, None, :] + quat_rotate(np.broadcast_to(bq[:, fb, None, :], (len(bp), 4, 4)), local))
    pts = np.concatenate(pts, axis=1)  # (T, P, 3)
    z = pts[..., 2]
    low = z.min(axis=1, keepdims=True)
    mask = (z <= low + contact_height) & (low <= contact_height)
    return com, (pts[..., :2], mask)


def com_correction(com: np.ndarray, support: tuple[np.ndarray, np.ndarray], margin: float) -> np.ndarray:
    """Horizontal shift (T, 2) [m] that brings the CoM ``margin`` inside the support polygon on each
    supported frame where it is not (along the outward normal of the most violated edge; 0 in flight
    and where the support is a line or a point)."""
    d, n = hull_distances(support[0], support[1], com[:, :2])
    need = np.isfinite(d) & (d > -margin)
    return np.where(need[:, None], -(np.where(need, d, 0.0) + margin)[:, None] * n, 0.0)


def balance_report(
    states: MotionStates, robot: RobotDescription | None = None, contact_height: float = 0.01, margin: float = 0.0
) -> dict:
    """Where the reference asks the impossible of balance. Cart-table ZMP of the whole-body CoM,
    p_zmp = c_xy - c_z / g * c_xy'' (c'' by central differences of the smoothed CoM), against the
    support polygon: the convex hull of the foot collision-box corners within ``contact_height`` of
    the ground. Returns the fraction of supported frames whose ZMP lies outside (``margin`` [m]
    inside the edges counts as outside), the fraction of frames with no foot down, and the same for
    the CoM itself (static balance)."""
    robot = robot or load_robot()
    c_raw, support = com_and_support(robot, states.root_pos, states.root_quat, states.joint_pos, contact_height)
    fps = states.fps
    c = project_trajectories(c_raw, fps, smooth=smoothing_weight(6.0, fps)) if len(c_raw) >= 3 else c_raw
    acc = np.zeros_like(c)
    if len(c) >= 3:
        acc[1:-1] = (c[2:] - 2 * c[1:-1] + c[:-2]) * fps**2
        acc[0], acc[-1] = acc[1], acc[-2]
    zmp = c[:, :2] - c[:, 2:3] / 9.81 * acc[:, :2]
    down = support[1].any(axis=1)
    flight = int((~down).sum())
    dz = hull_distances(support[0], support[1], zmp)[0][down]
    dc = hull_distances(support[0], support[1], c[:, :2])[0][down]
    out_z, out_c = dz[dz > -margin], dc[dc > -margin]
    finite = lambda x: x[np.isfinite(x)]  # noqa: E731
    return {
        "zmp_outside_frac": float(len(out_z) / max(len(dz), 1)),
        "zmp_outside_median_cm": float(100 * np.median(finite(out_z))) if len(finite(out_z)) else 0.0,
        "com_outside_frac": float(len(out_c) / max(len(dc), 1)),
        "com_outside_median_cm": float(100 * np.median(finite(out_c))) if len(finite(out_c)) else 0.0,
        "flight_frac": flight / max(len(down), 1),
    }


def project_features(features: np.ndarray, fps: float, robot=None, cfg: FeasibilityConfig | None = None):
    """:func:`project_motion` of a motion given as (n, 47) features (no contact information: the
    lowest sole of each frame is kept off the ground, none put on it). Returns (features, report)."""
    from robotmdm.robot.motion import states_from_features

    st = states_from_features(features, fps)
    c = None
    robot = robot or load_robot()
    soles = sole_heights(robot, st.root_pos, st.root_quat, st.joint_pos)
    if cfg is None or cfg.ground:
        # Contacts from the motion itself: a foot within 1 cm of the clip's lowest sole is down.
        c = soles <= soles.min(axis=1, keepdims=True) + 0.01
    new, report = project_motion(st.root_pos, st.root_quat, st.joint_pos, c, fps, robot, cfg, soles)
    return features_from_states(new), report


def _project_chunk(features: list[np.ndarray], fps: float) -> list[tuple[np.ndarray, dict]]:
    robot = load_robot()
    return [project_features(f, fps, robot) for f in features]


def project_features_many(
    motions: list[np.ndarray], fps: float, workers: int | None = None
) -> list[tuple[np.ndarray, dict]]:
    """:func:`project_features` (default settings) of every (n_i, 47) motion, in order, over ``workers`` processes
    (robot/parallel.py; default the usable cores, at most 16; 1: in this process): ~25 ms per 10-s motion on one
    core (bench/projection_speed.py), minutes for a benchmark's 10,000 one at a time."""
    from robotmdm.robot.parallel import map_in_chunks

    return map_in_chunks(_project_chunk, motions, fps, workers)
