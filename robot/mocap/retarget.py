"""Retargeting canonical keypoints onto the robot: scaling, contacts, batched IK in torch.

1. Scaling (:func:`scale_to_robot`). ratio = L_robot / L_source with L the hip-knee-ankle leg
   length. The pelvis moves as the source pelvis times ratio (height above the source floor too);
   every other keypoint k with parent p in :data:`KEYPOINT_PARENT` is placed at
       y_k = y_p + l_k * (x_k - x_p) / |x_k - x_p|,
   l_k the robot's rest length of that segment: limb directions are kept, lengths are the robot's.
2. Contacts (:func:`detect_contacts`) from the scaled source: a foot is down where its ankle or
   toe is within ``contact_height`` of the clip's floor and its horizontal speed is below
   ``contact_speed``. Each contact segment pins the foot's ankle and toe xy targets to their mean
   over the segment, so the IK cannot slide a planted foot.
3. IK (:func:`solve_ik`): every frame of many clips at once. Parameters per frame: root position
   t, root rotation R (updated as R <- exp([dw]x) R) and the 20 hinge angles q. Residuals:
   keypoint positions, torso x/z axes (pelvis orientation from the hip line and the spine), the
   soles' normals (flat feet on contact frames). Damped least squares (Levenberg-Marquardt):
       (J^T W J + lambda diag(J^T W J) + (w_s + w_r) I_q) d = J^T W r + w_s (qbar - q) + w_r (q0 - q)
   with the geometric Jacobian dp/dq_j = a_j x (p - c_j) (a_j world axis, c_j world anchor of hinge
   j), dp/dt = I, dp/dw = w x (p - t). The smoothness term w_s |q_t - qbar_t|^2, qbar_t the mean
   of the neighbouring frames of the same clip at the current iterate (a Jacobi sweep of the
   temporal coupling), and a weak pull w_r to the rest pose for unobservable joints. Joint limits
   are bounds: q is clamped after each step (a projected step); clamps of the last step count as
   joint-limit hits.
4. Root height from the ground: on contact frames the lowest sole point of the feet in contact is
   put on z = 0, in between the correction is interpolated, and no sole ends below the ground.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.kinematics import forward_kinematics
from robotmdm.robot.mocap.keypoints import KEYPOINT_PARENT, KEYPOINTS, KP, ROBOT_KEYPOINTS, leg_length
from robotmdm.robot.motion import MOTION_FPS, MotionStates, features_from_states, joint_velocities
from robotmdm.robot.rotations import quat_normalize

FEET = (("left_ankle", "left_toe"), ("right_ankle", "right_toe"))


@dataclass
class RetargetConfig:
    """Retargeting settings. Lengths [m] and speeds [m/s] are at the robot's scale."""

    iterations: int = 8
    """Levenberg-Marquardt iterations."""
    damping_start: float = 0.1
    """LM damping lambda of the first iteration, decreasing geometrically to damping_end."""
    damping_end: float = 1e-3
    """LM damping lambda from the fourth iteration on."""
    max_step: float = 0.35
    """Largest change of any parameter in one iteration [rad or m]."""
    w_keypoint: float = 1.0
    """Weight of a keypoint position residual [1/m^2]."""
    w_foot: float = 3.0
    """Weight of ankle and toe position residuals [1/m^2]."""
    w_pin: float = 20.0
    """Weight of the pinned xy targets of feet in contact [1/m^2]."""
    w_torso: float = 0.02
    """Weight of the torso-axis residuals (pelvis orientation)."""
    w_foot_flat: float = 0.01
    """Weight of the sole-normal residual on contact frames."""
    w_smooth: float = 2e-3
    """Weight of the temporal smoothness term [1/rad^2]."""
    w_rest: float = 1e-4
    """Weight of the pull towards the rest pose [1/rad^2]."""
    contact_height: float = 0.03
    """A foot within this height of the clip's floor can be in contact [m]."""
    contact_speed: float = 0.25
    """A foot slower than this can be in contact [m/s]."""
    batch_frames: int = 16384
    """Frames solved together (whole clips are kept in one batch)."""
    fps: float = MOTION_FPS
    """Frame rate of the keypoints and of the output [Hz]."""
    dtype: str = "float32"
    """Torch dtype of the solve."""
    threads: int = 1
    """Torch intra-op threads during the solve (1 is fastest for these small batched ops)."""


@dataclass
class RetargetResult:
    features: np.ndarray
    """(n, 47) float32 motion features."""
    root_pos: np.ndarray
    """(n, 3) [m]."""
    root_quat: np.ndarray
    """(n, 4) (w, x, y, z)."""
    joint_pos: np.ndarray
    """(n, 20) [rad]."""
    contacts: np.ndarray
    """(n, 2) bool, left and right foot in contact (from the source)."""
    metrics: dict = field(default_factory=dict)
    """keypoint_error_cm, limit_hits, limit_hit_frac, skate_source_cm_s, skate_robot_cm_s, scale."""


# ----------------------------------------------------------------------------------------------
# robot-side geometry
# ----------------------------------------------------------------------------------------------
_CACHE: dict[tuple, object] = {}


def robot_rest_keypoints(robot: RobotDescription | None = None) -> np.ndarray:
    """Keypoints of the robot at q = 0, root at the default stance, shape (K, 3) [m]."""
    robot = robot or load_robot()
    key = ("rest", id(robot))
    if key not in _CACHE:
        _CACHE[key] = robot_keypoints_np(
            robot, robot.default_root_pos, robot.default_root_quat, np.zeros(robot.joint_count)
        )
    return _CACHE[key]


def robot_keypoints_np(robot, root_pos, root_quat, joint_pos) -> np.ndarray:
    """Numpy keypoints (..., K, 3) from the reference FK in ``robot/kinematics.py``."""
    from robotmdm.robot.rotations import quat_rotate

    bp, bq = forward_kinematics(robot, np.asarray(root_pos), np.asarray(root_quat), np.asarray(joint_pos))
    out = []
    for k in KEYPOINTS:
        body, off = ROBOT_KEYPOINTS[k]
        b = robot.body_index(body)
        out.append(bp[..., b, :] + quat_rotate(bq[..., b, :], np.broadcast_to(off, bp[..., b, :].shape)))
    return np.stack(out, axis=-2)


def robot_leg_length(robot: RobotDescription | None = None) -> float:
    return leg_length(robot_rest_keypoints(robot)[None])


class TorchFK:
    """Differentiable batched forward kinematics of a :class:`RobotDescription` in torch.

    R_b = R_p R_frame,b R(a, q);  x_b = x_p + R_p t_b + R_p R_frame,b (c - R(a, q) c), with
    R(a, q) = I + sin q [a]x + (1 - cos q) [a]x^2 (Rodrigues).
    """

    def __init__(self, robot: RobotDescription, dtype=torch.float32):
        from robotmdm.robot.rotations import quat_to_matrix

        self.robot = robot
        self.dtype = dtype
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)
        self.nj = robot.joint_count
        self.nb = robot.body_count
        self.parent = [int(p) for p in robot.body_parent]
        self.frame_r = f(quat_to_matrix(robot.body_quat))
        self.body_t = f(robot.body_pos)
        self.axis = f(robot.joint_axis)
        self.anchor = f(robot.joint_pos)
        k = torch.zeros(self.nj, 3, 3, dtype=dtype)
        a = self.axis
        k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
        k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
        self.k1 = k
        self.k2 = k @ k
        self.lo = f(robot.joint_range[:, 0])
        self.hi = f(robot.joint_range[:, 1])
        self.kp_body = [robot.body_index(ROBOT_KEYPOINTS[n][0]) for n in KEYPOINTS]
        self.kp_off = f([ROBOT_KEYPOINTS[n][1] for n in KEYPOINTS])
        # ancestor[b, j]: hinge j moves body b (j's body is b or one of its ancestors).
        anc = np.zeros((self.nb, self.nj), dtype=bool)
        for b in range(self.nb):
            c = b
            while c > 0:
                anc[b, c - 1] = True
                c = self.parent[c]
        self.ancestor = torch.as_tensor(anc)
        self.kp_mask = f(anc[self.kp_body])
        # Sparse (keypoint, hinge) pairs where the hinge moves the keypoint.
        pk, pj = np.nonzero(anc[self.kp_body])
        self.pair_k = torch.as_tensor(pk)
        self.pair_j = torch.as_tensor(pj)
        rows = (pk[:, None] * 3 + np.arange(3)[None]).reshape(-1)
        cols = np.repeat(pj, 3)
        self.pair_flat = torch.as_tensor(rows * (6 + self.nj) + 6 + cols)
        self.feet = [int(b) for b in robot.foot_bodies]
        self.foot_mask = f(anc[self.feet])
        corners = []
        for fb in self.feet:
            s = [i for i in range(robot.shape_count) if robot.shape_body[i] == fb]
            pts = []
            for i in s:
                r = quat_to_matrix(robot.shape_quat[i])
                size = robot.shape_size[i]
                for sx in (-1, 1):
                    for sy in (-1, 1):
                        for sz in (-1, 1):
                            pts.append(robot.shape_pos[i] + r @ (np.array([sx, sy, sz]) * size))
            corners.append(np.array(pts))
        self.foot_corners = f(np.stack(corners))  # (2, C, 3)

    def forward(self, root_pos, root_r, q):
        """Body origins (N, B, 3), rotations (N, B, 3, 3), hinge world axes and anchors (N, J, 3)."""
        eye = torch.eye(3, dtype=self.dtype)
        xs, rs, axes, anchors = [root_pos], [root_r], [], []
        s, c = torch.sin(q), torch.cos(q)
        for j in range(self.nj):
            b = j + 1
            p = self.parent[b]
            rp, xp = rs[p], xs[p]
            rf = rp @ self.frame_r[b]
            rq = eye + s[:, j, None, None] * self.k1[j] + (1.0 - c[:, j, None, None]) * self.k2[j]
            base = xp + rp @ self.body_t[b]
            anchor_w = base + rf @ self.anchor[j]
            xs.append(anchor_w - (rf @ rq) @ self.anchor[j])
            rs.append(rf @ rq)
            axes.append(rf @ self.axis[j])
            anchors.append(anchor_w)
        return torch.stack(xs, 1), torch.stack(rs, 1), torch.stack(axes, 1), torch.stack(anchors, 1)

    def keypoints(self, body_x, body_r):
        """Keypoint positions (N, K, 3)."""
        x = body_x[:, self.kp_body]
        r = body_r[:, self.kp_body]
        return x + torch.einsum("nkij,kj->nki", r, self.kp_off)

    def sole_height(self, body_x, body_r):
        """Lowest z of each foot's collision box (N, 2)."""
        x = body_x[:, self.feet]  # (N, 2, 3)
        r = body_r[:, self.feet]
        z = x[..., None, 2] + torch.einsum("nfj,fcj->nfc", r[:, :, 2, :], self.foot_corners)
        return z.min(dim=-1).values


# ----------------------------------------------------------------------------------------------
# scaling and contacts
# ----------------------------------------------------------------------------------------------
def _floor(kp: np.ndarray) -> float:
    feet = kp[:, [KP[n] for pair in FEET for n in pair], 2]
    return float(np.percentile(feet.min(axis=1), 5))


def scale_to_robot(src: np.ndarray, robot: RobotDescription | None = None) -> tuple[np.ndarray, float]:
    """Canonical source keypoints (T, K, 3) -> robot-proportioned targets, and the scale ratio."""
    rest = robot_rest_keypoints(robot)
    ratio = robot_leg_length(robot) / max(leg_length(src), 1e-9)
    out = np.zeros_like(src, dtype=np.float64)
    pel = KP["pelvis"]
    out[:, pel, :2] = src[:, pel, :2] * ratio
    out[:, pel, 2] = (src[:, pel, 2] - _floor(src)) * ratio
    for name in KEYPOINTS:
        parent = KEYPOINT_PARENT[name]
        if parent is None:
            continue
        k, p = KP[name], KP[parent]
        d = src[:, k] - src[:, p]
        norm = np.linalg.norm(d, axis=-1, keepdims=True)
        rest_d = rest[k] - rest[p]
        length = np.linalg.norm(rest_d)
        unit = np.where(norm > 1e-8, d / np.maximum(norm, 1e-12), rest_d / max(length, 1e-12))
        out[:, k] = out[:, p] + unit * length
    return out, float(ratio)


def _clean(mask: np.ndarray) -> np.ndarray:
    """Fill one-frame gaps and drop one-frame contacts."""
    m = mask.copy()
    if len(m) >= 3:
        gap = ~m[1:-1] & m[:-2] & m[2:]
        m[1:-1] |= gap
        blip = m[1:-1] & ~m[:-2] & ~m[2:]
        m[1:-1] &= ~blip
    return m


def foot_points(kp: np.ndarray) -> np.ndarray:
    """Midpoints of ankle and toe, (T, 2, 3)."""
    return np.stack([(kp[:, KP[a]] + kp[:, KP[t]]) / 2 for a, t in FEET], axis=1)


def detect_contacts(kp: np.ndarray, fps: float, cfg: RetargetConfig) -> np.ndarray:
    """Foot contacts (T, 2) from robot-scale keypoints: low (height) and slow (speed)."""
    t = kp.shape[0]
    ref_ankle = np.percentile(kp[:, [KP["left_ankle"], KP["right_ankle"]], 2], 5)
    ref_toe = np.percentile(kp[:, [KP["left_toe"], KP["right_toe"]], 2], 5)
    mid = foot_points(kp)
    vel = np.zeros((t, 2))
    if t > 1:
        v = np.linalg.norm(np.diff(mid[..., :2], axis=0), axis=-1) * fps
        vel[1:-1] = 0.5 * (v[1:] + v[:-1])
        vel[0], vel[-1] = v[0], v[-1]
    out = np.zeros((t, 2), dtype=bool)
    for f, (a, toe) in enumerate(FEET):
        h = np.minimum(kp[:, KP[a], 2] - ref_ankle, kp[:, KP[toe], 2] - ref_toe)
        out[:, f] = _clean((h < cfg.contact_height) & (vel[:, f] < cfg.contact_speed))
    return out


def segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of True."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def foot_skate(kp: np.ndarray, contacts: np.ndarray, fps: float) -> float:
    """Mean horizontal speed of feet in contact (both ends of a step in contact) [m/s]."""
    mid = foot_points(kp)
    if kp.shape[0] < 2:
        return 0.0
    v = np.linalg.norm(np.diff(mid[..., :2], axis=0), axis=-1) * fps
    both = contacts[1:] & contacts[:-1]
    return float(v[both].mean()) if both.any() else 0.0


def pin_targets(targets: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Targets with each contact segment's ankle and toe xy fixed to the segment mean."""
    out = targets.copy()
    for f, names in enumerate(FEET):
        for a, b in segments(contacts[:, f]):
            for n in names:
                out[a:b, KP[n], :2] = targets[a:b, KP[n], :2].mean(axis=0)
    return out


# ----------------------------------------------------------------------------------------------
# IK
# ----------------------------------------------------------------------------------------------
def _skew(v: torch.Tensor) -> torch.Tensor:
    z = torch.zeros_like(v[..., 0])
    return torch.stack(
        [
            torch.stack([z, -v[..., 2], v[..., 1]], -1),
            torch.stack([v[..., 2], z, -v[..., 0]], -1),
            torch.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    a0, a1, a2 = a.unbind(-1)
    b0, b1, b2 = b.unbind(-1)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _expmap(w: torch.Tensor) -> torch.Tensor:
    angle = w.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    k = _skew(w / angle)
    a = angle[..., None]
    eye = torch.eye(3, dtype=w.dtype)
    return eye + torch.sin(a) * k + (1.0 - torch.cos(a)) * (k @ k)


def _frame_from_targets(tg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Target torso x (forward) and z (up) axes from the hip line and the spine, (N, 3) each."""
    y = tg[:, KP["left_hip"]] - tg[:, KP["right_hip"]]
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    up = 0.5 * (tg[:, KP["spine"]] + tg[:, KP["neck"]]) - tg[:, KP["pelvis"]]
    z = up - (up * y).sum(-1, keepdim=True) * y
    z = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    x = torch.cross(y, z, dim=-1)
    return x, z


def solve_ik(
    fk: TorchFK,
    targets: np.ndarray,
    kp_weight: np.ndarray,
    foot_flat: np.ndarray,
    clip_start: np.ndarray,
    cfg: RetargetConfig,
) -> dict[str, np.ndarray]:
    """Batched LM over N frames. targets (N, K, 3); kp_weight (N, K, 3); foot_flat (N, 2) weights;
    clip_start (N,) bool, True on the first frame of each clip (no smoothing across clips)."""
    dt = fk.dtype
    tg = torch.as_tensor(targets, dtype=dt)
    wk = torch.as_tensor(kp_weight, dtype=dt).reshape(len(tg), -1)
    wf = torch.as_tensor(foot_flat, dtype=dt)
    n, nk, nj = tg.shape[0], tg.shape[1], fk.nj
    first = torch.as_tensor(clip_start)
    last = torch.cat([first[1:], torch.tensor([True])])
    x_t, z_t = _frame_from_targets(tg)
    root_x = tg[:, KP["pelvis"]].clone()
    root_r = torch.stack([x_t, torch.cross(z_t, x_t, dim=-1), z_t], dim=-1)
    q0 = torch.zeros(nj, dtype=dt).clamp(fk.lo, fk.hi)
    q = torch.zeros(n, nj, dtype=dt)
    names = fk.robot.joint_names
    for j, name in enumerate(names):
        if name.endswith("knee"):
            q[:, j] = 0.3
        elif name.endswith("elbow"):
            q[:, j] = -0.3
    q = q.clamp(fk.lo, fk.hi)
    up = torch.tensor([0.0, 0.0, 1.0], dtype=dt).expand(n, 3)
    w_tor = torch.full((n, 6), cfg.w_torso, dtype=dt)
    w_all = torch.cat([wk, w_tor, wf.repeat_interleave(3, dim=1)], dim=1)
    eye3 = torch.eye(3, dtype=dt).expand(n, 3, 3)
    clamped = torch.zeros(n, nj, dtype=torch.bool)
    lams = np.geomspace(cfg.damping_start, cfg.damping_end, 4)
    for it in range(cfg.iterations + 1):
        bx, br, ax, an = fk.forward(root_x, root_r, q)
        kp = fk.keypoints(bx, br)
        if it == cfg.iterations:
            break
        # Residuals r = target - current, Jacobian of the current value.
        d = kp - root_x[:, None]
        jk_t = eye3[:, None].expand(n, nk, 3, 3)
        jk_w = -_skew(d)
        j_kp = torch.zeros(n, nk * 3 * (6 + nj), dtype=dt)
        jq = _cross(ax[:, fk.pair_j], kp[:, fk.pair_k] - an[:, fk.pair_j])
        j_kp[:, fk.pair_flat] = jq.reshape(n, -1)
        j_kp = j_kp.reshape(n, nk, 3, 6 + nj)
        j_kp[..., :3] = jk_t
        j_kp[..., 3:6] = jk_w
        j_kp = j_kp.reshape(n, nk * 3, 6 + nj)
        r_kp = (tg - kp).reshape(n, nk * 3)
        tor_rows, tor_res = [], []
        for axis_i, target in ((0, x_t), (2, z_t)):
            v = root_r[:, :, axis_i]
            tor_rows.append(torch.cat([torch.zeros(n, 3, 3, dtype=dt), -_skew(v), torch.zeros(n, 3, nj, dtype=dt)], -1))
            tor_res.append(target - v)
        for fi, fb in enumerate(fk.feet):
            v = br[:, fb, :, 2]
            jq = _cross(ax, v[:, None].expand(n, nj, 3)) * fk.foot_mask[fi][None, :, None]
            tor_rows.append(torch.cat([torch.zeros(n, 3, 3, dtype=dt), -_skew(v), jq.permute(0, 2, 1)], -1))
            tor_res.append(up - v)
        jac = torch.cat([j_kp] + tor_rows, dim=1)
        res = torch.cat([r_kp] + tor_res, dim=1)
        jw = jac * w_all[..., None]
        h = jac.transpose(1, 2) @ jw
        g = (jw * res[..., None]).sum(1)
        # Smoothness: qbar = mean of the neighbours in the same clip; rest pull.
        q_prev = torch.where(first[:, None], q, torch.roll(q, 1, 0))
        q_next = torch.where(last[:, None], q, torch.roll(q, -1, 0))
        qbar = 0.5 * (q_prev + q_next)
        lam = float(lams[min(it, 3)])
        diag = torch.diagonal(h, dim1=1, dim2=2)
        reg = torch.zeros(n, 6 + nj, dtype=dt)
        reg[:, 6:] = cfg.w_smooth + cfg.w_rest
        h = h + torch.diag_embed(lam * diag + reg + 1e-6)
        g[:, 6:] += cfg.w_smooth * (qbar - q) + cfg.w_rest * (q0 - q)
        chol, info = torch.linalg.cholesky_ex(h)
        if bool((info != 0).any()):
            step = torch.linalg.solve(h, g[..., None])[..., 0]
        else:
            step = torch.cholesky_solve(g[..., None], chol)[..., 0]
        step = step.clamp(-cfg.max_step, cfg.max_step)
        root_x = root_x + step[:, :3]
        root_r = _expmap(step[:, 3:6]) @ root_r
        q_new = q + step[:, 6:]
        q = q_new.clamp(fk.lo, fk.hi)
        clamped = (q_new - q).abs() > 1e-3
    sole = fk.sole_height(bx, br)
    return {
        "root_pos": root_x.double().numpy(),
        "root_r": root_r.double().numpy(),
        "joint_pos": q.double().numpy(),
        "keypoints": kp.double().numpy(),
        "sole": sole.double().numpy(),
        "clamped": clamped.numpy(),
    }


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> unit quaternions (w, x, y, z), w >= 0."""
    m = r
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = np.stack(
        [
            np.stack(
                [1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
            ),
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + 2 * m[..., 0, 0] - tr,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - tr,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - tr,
                ],
                -1,
            ),
        ],
        -2,
    )
    best = np.argmax(
        np.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr, 1 + 2 * m[..., 2, 2] - tr], -1), -1
    )
    q = np.take_along_axis(cand, best[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return np.where(q[..., :1] < 0, -q, q)


def _ground_offset(sole: np.ndarray, contacts: np.ndarray) -> np.ndarray:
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


def retarget_clips(
    sources: list[np.ndarray],
    robot: RobotDescription | None = None,
    cfg: RetargetConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[RetargetResult]:
    """Retarget canonical keypoint clips (each (T_i, K, 3), metres, z up, ``cfg.fps``) in batches.

    ``progress(n_frames)`` is called after each solved batch.
    """
    robot = robot or load_robot()
    cfg = cfg or RetargetConfig()
    fk = _torch_fk(robot, cfg.dtype)
    prepared = []
    for src in sources:
        scaled, ratio = scale_to_robot(src, robot)
        contacts = detect_contacts(scaled, cfg.fps, cfg)
        pinned = pin_targets(scaled, contacts)
        w = np.full(scaled.shape, cfg.w_keypoint)
        for f, names in enumerate(FEET):
            for name in names:
                w[:, KP[name]] = cfg.w_foot
                w[contacts[:, f], KP[name], :2] = cfg.w_pin
        flat = contacts.astype(np.float64) * cfg.w_foot_flat
        prepared.append((scaled, pinned, w, flat, contacts, ratio))
    results: list[RetargetResult | None] = [None] * len(sources)
    batch: list[int] = []
    frames = 0

    def flush():
        nonlocal batch, frames
        if not batch:
            return
        cat = lambda i: np.concatenate([prepared[b][i] for b in batch], axis=0)
        starts = np.concatenate([np.arange(len(prepared[b][0])) == 0 for b in batch])
        old_threads = torch.get_num_threads()
        torch.set_num_threads(cfg.threads)
        try:
            sol = solve_ik(fk, cat(1), cat(2), cat(3), starts, cfg)
        finally:
            torch.set_num_threads(old_threads)
        o = 0
        for b in batch:
            n = len(prepared[b][0])
            part = {k: v[o : o + n] for k, v in sol.items()}
            results[b] = _finish(robot, part, prepared[b], cfg)
            o += n
        if progress is not None:
            progress(frames)
        batch, frames = [], 0

    for i, p in enumerate(prepared):
        n = len(p[0])
        if batch and frames + n > cfg.batch_frames:
            flush()
        batch.append(i)
        frames += n
    flush()
    return results  # type: ignore[return-value]


def _torch_fk(robot: RobotDescription, dtype: str) -> TorchFK:
    key = ("fk", id(robot), dtype)
    if key not in _CACHE:
        _CACHE[key] = TorchFK(robot, getattr(torch, dtype))
    return _CACHE[key]


def _finish(robot, sol: dict, prep: tuple, cfg: RetargetConfig) -> RetargetResult:
    scaled, _pinned, _w, _flat, contacts, ratio = prep
    kp = sol["keypoints"]
    err = float(np.linalg.norm(kp - scaled, axis=-1).mean())
    off = _ground_offset(sol["sole"], contacts)
    root_pos = sol["root_pos"].copy()
    root_pos[:, 2] -= off
    kp_final = kp.copy()
    kp_final[..., 2] -= off[:, None]
    root_quat = matrix_to_quat(sol["root_r"])
    q = sol["joint_pos"]
    states = MotionStates(root_pos, root_quat, q, joint_velocities(q, cfg.fps), cfg.fps)
    feats = features_from_states(states)
    clamped = sol["clamped"]
    metrics = {
        "frames": int(len(q)),
        "scale": ratio,
        "keypoint_error_cm": 100.0 * err,
        "limit_hits": int(clamped.sum()),
        "limit_hit_frac": float(clamped.mean()),
        "skate_source_cm_s": 100.0 * foot_skate(scaled, contacts, cfg.fps),
        "skate_robot_cm_s": 100.0 * foot_skate(kp_final, contacts, cfg.fps),
        "contact_frac": float(contacts.mean()),
    }
    return RetargetResult(feats, root_pos, root_quat, q, contacts, metrics)
