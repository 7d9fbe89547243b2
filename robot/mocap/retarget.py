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
   joint-limit hits. No residual involves hinges of two root subtrees (legs, arms, neck), so the
   normal matrix is block-arrow shaped (root 6 x 6 coupled to per-subtree blocks of <= 5 hinges):
   each step eliminates the blocks (Schur complement on the root) instead of a dense 26 x 26 solve,
   with the Jacobian built analytically, frames-last (every op runs over contiguous rows of frames),
   and J^T W J, J^T W r from one batched matmul per chunk of ``chunk_frames`` frames.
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
from robotmdm.robot.mocap.feasibility import ground_offset
from robotmdm.robot.mocap.keypoints import KEYPOINT_PARENT, KEYPOINTS, KP, ROBOT_KEYPOINTS, leg_length
from robotmdm.robot.motion import MOTION_FPS, MotionStates, features_from_states, joint_velocities, runs_of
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
    chunk_frames: int = 512
    """Frames of one batch whose normal equations are formed and solved at once (cache-sized)."""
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
    R(a, q) = I + sin q [a]x + (1 - cos q) [a]x^2 (Rodrigues). The local factors
    M_b = R_frame,b R(a, q) = F + sin q F[a]x + (1 - cos q) F[a]x^2 and
    u_b = t_b - sin q F[a]x c - (1 - cos q) F[a]x^2 c are formed for all hinges at once; the
    chain products R_b = R_p M_b, x_b = x_p + R_p u_b run one tree depth at a time. Since
    R(a, q) a = a and x_b = c_w - R_b c, the hinge's world axis is R_b a and its anchor x_b + R_b c.

    The work is done frames-last (:meth:`forward_soa`: (..., N) tensors) so that every elementwise
    op runs over long contiguous rows of frames; :meth:`forward` is the frames-first view of it.

    For the IK the hinges are grouped in blocks, one per subtree hanging from the root (a leg, an
    arm, the neck): no residual depends on hinges of two blocks, so the normal equations are
    block-arrow shaped (the root's 6 x 6 coupled to each block, blocks not coupled to each other).
    """

    def __init__(self, robot: RobotDescription, dtype=torch.float32):
        from robotmdm.robot.rotations import quat_to_matrix

        self.robot = robot
        self.dtype = dtype
        f = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)
        self.nj = robot.joint_count
        self.nb = robot.body_count
        self.parent = [int(p) for p in robot.body_parent]
        if self.nb != self.nj + 1 or any(not 0 <= self.parent[b] < b for b in range(1, self.nb)):
            raise ValueError("TorchFK expects joint j to move body j + 1 and parents before children")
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
        fr = self.frame_r[1:]
        # Frames-last constants: (J, 3, 3, 1) and (J, 3, 1).
        self.m_f, self.m_k1, self.m_k2 = fr[..., None], (fr @ self.k1)[..., None], (fr @ self.k2)[..., None]
        self.u_t = self.body_t[1:, :, None]
        self.u_k1 = fr @ self.k1 @ self.anchor[..., None]
        self.u_k2 = fr @ self.k2 @ self.anchor[..., None]
        self.lo = f(robot.joint_range[:, 0])
        self.hi = f(robot.joint_range[:, 1])
        self.kp_body = [robot.body_index(ROBOT_KEYPOINTS[n][0]) for n in KEYPOINTS]
        self.kp_off = f([ROBOT_KEYPOINTS[n][1] for n in KEYPOINTS])
        # ancestor[b, j]: hinge j moves body b (j's body is b or one of its ancestors).
        anc = np.zeros((self.nb, self.nj), dtype=bool)
        depth = np.zeros(self.nb, dtype=int)
        for b in range(self.nb):
            c = b
            while c > 0:
                anc[b, c - 1] = True
                depth[b] += 1
                c = self.parent[c]
        self.ancestor = torch.as_tensor(anc)
        self.kp_mask = f(anc[self.kp_body])
        self.feet = [int(b) for b in robot.foot_bodies]
        self.foot_mask = f(anc[self.feet])
        # Tree levels: the hinges of the bodies of depth d and their parents' positions in level d - 1.
        self.levels = []
        prev = np.array([0])
        for d in range(1, int(depth.max()) + 1):
            bodies = np.flatnonzero(depth == d)
            pos = {int(b): i for i, b in enumerate(prev)}
            self.levels.append((torch.as_tensor(bodies - 1), torch.as_tensor([pos[self.parent[b]] for b in bodies])))
            prev = bodies
        self.level_inv = torch.as_tensor(np.argsort(np.argsort(depth, kind="stable"), kind="stable"))
        self._blocks(anc)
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

    def _blocks(self, anc: np.ndarray) -> None:
        """Hinge blocks (one per subtree of the root), padded to ``blk_size`` slots.

        blk_joint (C, m): hinge of each slot (nj = padding); blk_kp (C, P): keypoints on the block's
        bodies (K = padding); blk_foot (C, F): feet in the block (len(feet) = padding); blk_kp_mask
        (C, P, m, 1, 1): the slot's hinge moves the keypoint; blk_foot_mask likewise for the soles;
        root_kp: keypoints on the root body; blk_slot (J,): each hinge's slot in the (C * m) layout.
        """
        top = [b for b in range(1, self.nb) if self.parent[b] == 0]
        blocks = [[b - 1 for b in range(1, self.nb) if anc[b, t - 1]] for t in top]
        m = max(len(b) for b in blocks)
        kps = [[k for k, b in enumerate(self.kp_body) if b > 0 and anc[b, blk[0]]] for blk in blocks]
        feet = [[i for i, b in enumerate(self.feet) if anc[b, blk[0]]] for blk in blocks]
        p = max(max(len(k) for k in kps), 1)
        nf = max(max(len(x) for x in feet), 1)
        nk, nj = len(self.kp_body), self.nj
        bj = np.full((len(blocks), m), nj)
        bk = np.full((len(blocks), p), nk)
        bf = np.full((len(blocks), nf), len(self.feet))
        slot = np.zeros(nj, dtype=int)
        for c, blk in enumerate(blocks):
            bj[c, : len(blk)] = blk
            bk[c, : len(kps[c])] = kps[c]
            bf[c, : len(feet[c])] = feet[c]
            slot[blk] = c * m + np.arange(len(blk))
        anc_pad = np.zeros((self.nb, nj + 1), dtype=bool)
        anc_pad[:, :nj] = anc
        kp_body_pad = np.array(self.kp_body + [0])
        feet_pad = np.array(self.feet + [0])
        mask = lambda bodies: torch.as_tensor(anc_pad[bodies[..., None], bj[:, None, :]], dtype=self.dtype)
        self.blk_joint = torch.as_tensor(bj.reshape(-1))
        self.blk_kp = torch.as_tensor(bk.reshape(-1))
        self.blk_foot = torch.as_tensor(bf.reshape(-1))
        self.blk_kp_mask = mask(kp_body_pad[bk])[..., None, None]
        self.blk_foot_mask = mask(feet_pad[bf])[..., None, None]
        self.blk_real = torch.as_tensor(bj < nj)
        self.root_kp = torch.as_tensor([k for k, b in enumerate(self.kp_body) if b == 0])
        self.blk_slot = torch.as_tensor(slot)
        self.blk_shape = (len(blocks), m, p, nf)

    def forward_soa(self, root_pos, root_r, q):
        """Frames-last FK: root_pos (3, N), root_r (3, 3, N), q (J, N) -> body origins (B, 3, N),
        rotations (B, 3, 3, N), hinge world axes and anchors (J, 3, N)."""
        s, c1 = torch.sin(q), 1.0 - torch.cos(q)
        m_loc = self.m_f + s[:, None, None] * self.m_k1 + c1[:, None, None] * self.m_k2  # (J, 3, 3, N)
        u_loc = self.u_t - s[:, None] * self.u_k1 - c1[:, None] * self.u_k2  # (J, 3, N)
        xs, rs = [root_pos[None]], [root_r[None]]
        for joints, parents in self.levels:
            rp, xp = rs[-1].index_select(0, parents), xs[-1].index_select(0, parents)
            rs.append(_mm(rp, m_loc.index_select(0, joints)))
            xs.append(xp + _mv(rp, u_loc.index_select(0, joints)))
        bx = torch.cat(xs).index_select(0, self.level_inv)
        br = torch.cat(rs).index_select(0, self.level_inv)
        axes = _mv(br[1:], self.axis[..., None])
        anchors = bx[1:] + _mv(br[1:], self.anchor[..., None])
        return bx, br, axes, anchors

    def forward(self, root_pos, root_r, q):
        """Body origins (N, B, 3), rotations (N, B, 3, 3), hinge world axes and anchors (N, J, 3)."""
        bx, br, ax, an = self.forward_soa(root_pos.T, root_r.permute(1, 2, 0), q.T)
        return bx.permute(2, 0, 1), br.permute(3, 0, 1, 2), ax.permute(2, 0, 1), an.permute(2, 0, 1)

    def keypoints_soa(self, body_x, body_r):
        """Frames-last keypoint positions (K, 3, N) from (B, 3, N) and (B, 3, 3, N)."""
        idx = torch.as_tensor(self.kp_body)
        return body_x.index_select(0, idx) + _mv(body_r.index_select(0, idx), self.kp_off[..., None])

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


def _mm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Frames-last matrix product: (..., i, j, N) x (..., j, k, N) -> (..., i, k, N)."""
    return (a[..., :, :, None, :] * b[..., None, :, :, :]).sum(-3)


def _mv(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Frames-last matrix-vector product: (..., i, j, N) x (..., j, N) -> (..., i, N)."""
    return (a * v[..., None, :, :]).sum(-2)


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
        for a, b in runs_of(contacts[:, f]):
            for n in names:
                out[a:b, KP[n], :2] = targets[a:b, KP[n], :2].mean(axis=0)
    return out


# ----------------------------------------------------------------------------------------------
# IK
# ----------------------------------------------------------------------------------------------
def _frame_from_targets(tg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Target torso x (forward) and z (up) axes from the hip line and the spine, (N, 3) each."""
    y = tg[:, KP["left_hip"]] - tg[:, KP["right_hip"]]
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    up = 0.5 * (tg[:, KP["spine"]] + tg[:, KP["neck"]]) - tg[:, KP["pelvis"]]
    z = up - (up * y).sum(-1, keepdim=True) * y
    z = z / z.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    x = torch.cross(y, z, dim=-1)
    return x, z


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Frames-last cross product of (..., 3, N) vectors."""
    a0, a1, a2 = a.unbind(-2)
    b0, b1, b2 = b.unbind(-2)
    return torch.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -2)


def _rot_cols(d: torch.Tensor) -> torch.Tensor:
    """Columns e_i x d of the rotation Jacobian -[d]x of points/directions d (..., 3, N): (..., 3, 3, N)."""
    dx, dy, dz = d.unbind(-2)
    z = torch.zeros_like(dx)
    return torch.stack(
        [torch.stack([z, -dz, dy], -2), torch.stack([dz, z, -dx], -2), torch.stack([-dy, dx, z], -2)], -3
    )


def _expmap(w: torch.Tensor) -> torch.Tensor:
    """Frames-last exp([w]x) (3, 3, N) of rotation vectors w (3, N) (Rodrigues)."""
    angle = w.norm(dim=0, keepdim=True).clamp_min(1e-12)
    k = _rot_cols(w / angle)  # [u]x: row i is e_i x u
    eye = torch.eye(3, dtype=w.dtype)[..., None]
    return eye + torch.sin(angle) * k + (1.0 - torch.cos(angle)) * _mm(k, k)


def _solve_spd(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Frames-last X with a X = b for small SPD matrices a (..., m, m, N), b (..., m, r, N).

    Gauss-Jordan elimination without pivoting (stable for SPD matrices), vectorised over frames:
    m steps of a few tensor ops instead of one LAPACK call per matrix.
    """
    m = a.shape[-2]
    aug = torch.cat([a, b], -2)
    for j in range(m):
        row = aug[..., j : j + 1, :, :] / aug[..., j : j + 1, j : j + 1, :]
        aug = aug - aug[..., :, j : j + 1, :] * row
        aug[..., j : j + 1, :, :] = row
    return aug[..., m:, :]


class _Problem:
    """Targets and square-root weights of :func:`solve_ik`, frames-last, in TorchFK's block layout.

    Root rows: keypoints on the root body (per-axis weights) and the torso x/z axes (w_torso).
    Block rows: the block's keypoints (padded, zero weight) and the sole normals of its feet.
    """

    def __init__(self, fk: TorchFK, tg: torch.Tensor, wk: torch.Tensor, wf: torch.Tensor, cfg: RetargetConfig):
        n, dt = tg.shape[0], fk.dtype
        nc, _m, p, nf = fk.blk_shape
        x_t, z_t = _frame_from_targets(tg)
        self.x_t, self.z_t = x_t, z_t
        tg_s = tg.permute(1, 2, 0)  # (K, 3, N)
        sw = wk.permute(1, 2, 0).sqrt()
        pad = lambda t: torch.cat([t, torch.zeros_like(t[:1])])
        self.tg_root = torch.cat([tg_s.index_select(0, fk.root_kp), torch.stack([x_t.T, z_t.T])])
        self.sw_root = torch.cat(
            [sw.index_select(0, fk.root_kp), torch.full((2, 3, n), cfg.w_torso, dtype=dt).sqrt()]
        )  # (K0 + 2, 3, N)
        self.tg_blk = pad(tg_s).index_select(0, fk.blk_kp).view(nc, p, 3, n)
        swf = pad(wf.T.sqrt()).index_select(0, fk.blk_foot).view(nc, nf, 1, n).expand(nc, nf, 3, n)
        self.sw_blk = torch.cat([pad(sw).index_select(0, fk.blk_kp).view(nc, p, 3, n), swf], 1)  # (C, P + F, 3, N)

    def cols(self, sl: slice) -> tuple:
        return tuple(t[..., sl] for t in (self.tg_root, self.sw_root, self.tg_blk, self.sw_blk))


def _lm_step(fk: TorchFK, pb: tuple, root_x, root_r, q, prior, lam: float, w_q: float) -> torch.Tensor:
    """One damped least-squares step (t, w, q) of N frames, frames-last (6 + J, N), by block elimination.

    Rows J_r (one per residual coordinate) are built as columns [dt: e_i | dw: e_i x d | dq_s: a_s x (p - c_s)]
    (dt = 0 and d = v for directions). The normal matrix H + lambda diag(H) + (w_s + w_r) I_q, with
    H = J^T W J, is block-arrow shaped: [[A, B_1 .. B_C], [B_c^T, D_c]] with A the root's 6 x 6 and
    D_c one hinge block. With X_c = D_c^-1 [B_c^T | g_c]: (A - sum_c B_c X_c,B) d_root =
    g_root - sum_c B_c X_c,g and d_c = X_c,g - X_c,B d_root, the same step as the dense solve.
    ``prior`` (J, N) = w_s (qbar - q) + w_r (q0 - q) is the smoothness and rest-pull gradient and
    ``w_q`` = w_s + w_r their curvature.
    """
    tg_root, sw_root, tg_blk, sw_blk = pb
    n, dt = q.shape[-1], fk.dtype
    nc, m, p, nf = fk.blk_shape
    bx, br, ax, an = fk.forward_soa(root_x, root_r, q)
    kp = fk.keypoints_soa(bx, br)  # (K, 3, N)
    eye = torch.eye(3, dtype=dt)[..., None].expand(3, 3, n)
    # Root rows: points on the root body, then the torso x and z axes (root_r columns 0 and 2).
    k0 = len(fk.root_kp)
    kp0 = kp.index_select(0, fk.root_kp)
    v0 = root_r[:, [0, 2]].transpose(0, 1)  # (2, 3, N)
    e0 = _rot_cols(torch.cat([kp0 - root_x, v0]))  # (K0 + 2, 3, 3, N)
    t0 = torch.cat([eye.expand(k0, 3, 3, n), torch.zeros(2, 3, 3, n, dtype=dt)])
    j0 = torch.cat([t0, e0], 1) * sw_root[:, None]  # (R0, 6, 3, N), weighted
    r0 = (tg_root - torch.cat([kp0, v0])) * sw_root  # (R0, 3, N)
    a = (j0[:, :, None] * j0[:, None]).sum((0, 3))  # (6, 6, N)
    g_r = (j0 * r0[:, None]).sum((0, 2))  # (6, N)
    # Block rows: the keypoints of each block, the sole normals (body z axes) of its feet.
    pad = lambda t: torch.cat([t, torch.zeros_like(t[:1])])
    ax_b = pad(ax).index_select(0, fk.blk_joint).view(nc, 1, m, 3, n)
    an_b = pad(an).index_select(0, fk.blk_joint).view(nc, 1, m, 3, n)
    kp_b = pad(kp).index_select(0, fk.blk_kp).view(nc, p, 3, n)
    feet = torch.as_tensor(fk.feet + fk.feet[:1])
    sole = br.index_select(0, feet)[:, :, 2].index_select(0, fk.blk_foot).view(nc, nf, 3, n)
    jq = torch.cat(
        [
            _cross(ax_b, kp_b[:, :, None] - an_b) * fk.blk_kp_mask,
            _cross(ax_b, sole[:, :, None]) * fk.blk_foot_mask,
        ],
        1,
    )  # (C, P + F, m, 3, N)
    tb = torch.cat([eye.expand(nc, p, 3, 3, n), torch.zeros(nc, nf, 3, 3, n, dtype=dt)], 1)
    eb = _rot_cols(torch.cat([kp_b - root_x, sole], 1))
    up = torch.zeros(3, 1, dtype=dt)
    up[2] = 1.0
    rb = torch.cat([tg_blk - kp_b, up - sole], 1)  # (C, P + F, 3, N)
    # [J_c | r_c], weighted, as rows (block, frame): one batched matmul gives H_c = J_c^T W J_c
    # and g_c = J_c^T W r_c together.
    jb = torch.cat([tb, eb, jq, rb[:, :, None]], 2) * sw_blk[:, :, None]  # (C, P + F, 7 + m, 3, N)
    jt = jb.permute(0, 4, 1, 3, 2).reshape(nc * n, (p + nf) * 3, 7 + m)
    hg = (jt.transpose(1, 2) @ jt[..., : 6 + m]).view(nc, n, 7 + m, 6 + m).permute(0, 2, 3, 1).contiguous()
    h_b, g_b = hg[:, : 6 + m], hg[:, 6 + m]  # (C, 6 + m, 6 + m, N), (C, 6 + m, N)
    a = a + h_b[:, :6, :6].sum(0)
    g_r = g_r + g_b[:, :6].sum(0)
    bm = h_b[:, :6, 6:]  # (C, 6, m, N)
    d = h_b[:, 6:, 6:].contiguous()  # (C, m, m, N)
    reg = torch.where(fk.blk_real, w_q + 1e-6, 1.0).to(dt)  # padding slots: identity, zero gradient
    dg = d.diagonal(dim1=1, dim2=2)  # (C, N, m) view
    dg.mul_(1.0 + lam).add_(reg[:, None])
    ag = a.diagonal(dim1=0, dim2=1)
    ag.mul_(1.0 + lam).add_(1e-6)
    g_q = g_b[:, 6:] + pad(prior).index_select(0, fk.blk_joint).view(nc, m, n)
    x = _solve_spd(d, torch.cat([bm.transpose(1, 2), g_q[:, :, None]], 2))  # (C, m, 7, N)
    s = a - _mm(bm, x[:, :, :6]).sum(0)
    rhs = g_r - _mv(bm, x[:, :, 6]).sum(0)
    d_root = _solve_spd(s, rhs[:, None])[:, 0]  # (6, N)
    d_blk = x[:, :, 6] - _mv(x[:, :, :6], d_root)  # (C, m, N)
    return torch.cat([d_root, d_blk.reshape(nc * m, n).index_select(0, fk.blk_slot)])


def solve_ik(
    fk: TorchFK,
    targets: np.ndarray,
    kp_weight: np.ndarray,
    foot_flat: np.ndarray,
    clip_start: np.ndarray,
    cfg: RetargetConfig,
) -> dict[str, np.ndarray]:
    """Batched LM over N frames. targets (N, K, 3); kp_weight (N, K, 3); foot_flat (N, 2) weights;
    clip_start (N,) bool, True on the first frame of each clip (no smoothing across clips).

    Each iteration takes qbar from the current iterate of all frames, then steps the frames in
    chunks of ``cfg.chunk_frames`` (independent given qbar; a chunk's temporaries stay in cache)."""
    dt = fk.dtype
    tg = torch.as_tensor(targets, dtype=dt)
    n, nj = tg.shape[0], fk.nj
    prob = _Problem(fk, tg, torch.as_tensor(kp_weight, dtype=dt), torch.as_tensor(foot_flat, dtype=dt), cfg)
    first = torch.as_tensor(clip_start)
    last = torch.cat([first[1:], torch.tensor([True])])
    x_t, z_t = prob.x_t, prob.z_t
    root_x = tg[:, KP["pelvis"]].T.contiguous()  # (3, N)
    root_r = torch.stack([x_t, torch.cross(z_t, x_t, dim=-1), z_t], dim=-1).permute(1, 2, 0).contiguous()
    lo, hi = fk.lo[:, None], fk.hi[:, None]
    q0 = torch.zeros(nj, 1, dtype=dt).clamp(lo, hi)
    q = torch.zeros(nj, n, dtype=dt)
    for j, name in enumerate(fk.robot.joint_names):
        if name.endswith("knee"):
            q[j] = 0.3
        elif name.endswith("elbow"):
            q[j] = -0.3
    q = q.clamp(lo, hi)
    clamped = torch.zeros(nj, n, dtype=torch.bool)
    lams = np.geomspace(cfg.damping_start, cfg.damping_end, 4)
    chunk = max(int(cfg.chunk_frames), 1)
    for it in range(cfg.iterations):
        # Smoothness: qbar = mean of the neighbours in the same clip; rest pull.
        q_prev = torch.where(first, q, torch.roll(q, 1, 1))
        q_next = torch.where(last, q, torch.roll(q, -1, 1))
        prior = cfg.w_smooth * (0.5 * (q_prev + q_next) - q) + cfg.w_rest * (q0 - q)
        lam = float(lams[min(it, 3)])
        new_x, new_r, new_q = torch.empty_like(root_x), torch.empty_like(root_r), torch.empty_like(q)
        for a in range(0, n, chunk):
            sl = slice(a, min(a + chunk, n))
            step = _lm_step(
                fk, prob.cols(sl), root_x[:, sl], root_r[..., sl], q[:, sl], prior[:, sl], lam,
                cfg.w_smooth + cfg.w_rest,
            )  # fmt: skip
            step = step.clamp(-cfg.max_step, cfg.max_step)
            new_x[:, sl] = root_x[:, sl] + step[:3]
            new_r[..., sl] = _mm(_expmap(step[3:6]), root_r[..., sl])
            q_new = q[:, sl] + step[6:]
            new_q[:, sl] = q_new.clamp(lo, hi)
            clamped[:, sl] = (q_new - new_q[:, sl]).abs() > 1e-3
        root_x, root_r, q = new_x, new_r, new_q
    bx, br, _, _ = fk.forward_soa(root_x, root_r, q)
    kp = fk.keypoints_soa(bx, br)
    sole = fk.sole_height(bx.permute(2, 0, 1), br.permute(3, 0, 1, 2))
    return {
        "root_pos": root_x.T.double().numpy(),
        "root_r": root_r.permute(2, 0, 1).double().numpy(),
        "joint_pos": q.T.double().numpy(),
        "keypoints": kp.permute(2, 0, 1).double().numpy(),
        "sole": sole.double().numpy(),
        "clamped": clamped.T.numpy(),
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
    off = ground_offset(sol["sole"], contacts)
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


_UPPER = ("pelvis", "left_hip", "right_hip", "spine", "neck", "head", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow", "left_wrist", "right_wrist")  # fmt: skip
"""Keypoints moved by the whole CoM shift of :func:`rebalance` (the knees move by half of it)."""


def rebalance(
    r: RetargetResult,
    robot: RobotDescription | None = None,
    cfg: RetargetConfig | None = None,
    margin: float = 0.015,
    cutoff_hz: float = 2.0,
    rounds: int = 2,
) -> tuple[RetargetResult, dict]:
    """Move the body over the feet where the robot's CoM is outside its support polygon.

    A human retargeted keypoint by keypoint keeps the human's balance, not the robot's (the robot's
    mass sits higher, in its torso): in the shared CMU walks the robot's CoM is outside the feet in
    60-85 % of the supported frames. Each round computes the horizontal shift s_t that puts the CoM
    ``margin`` [m] inside the support polygon (``feasibility.com_correction``), low-passes it
    (zero-phase, ``cutoff_hz``) so that the change is smooth, shifts the pelvis, hips, torso, head
    and arms targets by s_t / f (f = 0.85, the share of the mass above the knees) and the knees by
    half of it, keeps the ankles and toes where they are (weight w_pin in all axes), and solves the
    IK again (:func:`solve_ik`), the feet put back on the ground afterwards. Returns the new result
    and a report (CoM-outside fraction before/after, largest shift [cm]).
    """
    from robotmdm.robot.mocap.feasibility import com_and_support, com_correction, project_trajectories, smoothing_weight

    robot = robot or load_robot()
    cfg = cfg or RetargetConfig()
    fk = _torch_fk(robot, cfg.dtype)
    fps = cfg.fps
    n = len(r.joint_pos)

    def outside(res: RetargetResult) -> float:
        com, support = com_and_support(robot, res.root_pos, res.root_quat, res.joint_pos)
        s = com_correction(com, support, 0.0)
        sup = support[1].any(axis=1)
        return float((np.linalg.norm(s, axis=1)[sup] > 1e-9).mean()) if sup.any() else 0.0

    before = outside(r)
    largest = 0.0
    cur = r
    for _ in range(rounds):
        com, support = com_and_support(robot, cur.root_pos, cur.root_quat, cur.joint_pos)
        shift = com_correction(com, support, margin)
        if not np.abs(shift).max() > 1e-6 or n < 3:
            break
        shift = project_trajectories(shift, fps, smooth=smoothing_weight(cutoff_hz, fps))
        largest = max(largest, float(np.linalg.norm(shift, axis=1).max()))
        kp = robot_keypoints_np(robot, cur.root_pos, cur.root_quat, cur.joint_pos)
        tg = kp.copy()
        for name in _UPPER:
            tg[:, KP[name], :2] += shift / 0.85
        for name in ("left_knee", "right_knee"):
            tg[:, KP[name], :2] += 0.5 * shift / 0.85
        w = np.full(tg.shape, cfg.w_keypoint)
        for names in FEET:
            for name in names:
                w[:, KP[name]] = cfg.w_pin
        flat = cur.contacts.astype(np.float64) * cfg.w_foot_flat
        old_threads = torch.get_num_threads()
        torch.set_num_threads(cfg.threads)
        try:
            sol = solve_ik(fk, tg, w, flat, np.arange(n) == 0, cfg)
        finally:
            torch.set_num_threads(old_threads)
        root_pos = sol["root_pos"].copy()
        root_pos[:, 2] -= ground_offset(sol["sole"], cur.contacts)
        root_quat = matrix_to_quat(sol["root_r"])
        q = sol["joint_pos"]
        feats = features_from_states(MotionStates(root_pos, root_quat, q, joint_velocities(q, fps), fps))
        cur = RetargetResult(feats, root_pos, root_quat, q, cur.contacts, dict(cur.metrics))
    report = {"com_outside_frac_before": before, "com_outside_frac_after": outside(cur), "max_shift_cm": 100 * largest}
    cur.metrics["rebalance"] = report
    return cur, report
