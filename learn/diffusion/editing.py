"""Masked denoising (MDM's editing, Tevet et al. 2023 Sec. 4.3) and motions longer than the denoiser's
window: the sampler behind timelines, keyframes, a fixed upper or lower body and a root path.

A motion of N frames (any length) is covered by windows of at most ``max_frames`` frames, each with its
own text (:class:`Window`). Two ways to join the windows (``WindowPlan.method``):

- ``"blend"`` (MultiDiffusion, Bar-Tal et al. 2023, along time): one global noisy motion x_t (B, N, 47);
  at every reverse step each window's x_0 is predicted from its slice of x_t and the predictions are
  averaged frame by frame with the windows' crossfade weights,
  x0(f) = sum_k w_k(f) x0_k(f - s_k) / sum_k w_k(f), before the scheduler's step on the global x_t.
  All windows are one batch: the cost of N frames, in ``steps`` denoiser calls.
- ``"continue"`` (autoregressive): window k starts ``context`` frames before its own frames; those are
  copied from the finished previous window (x_0 replacement on the known frames at every step), so
  the model continues the motion. Windows run one after the other.

Constraints act on the de-normalised x_0 prediction at every step (and so on the final motion, which
is the last step's x_0), in this order:

1. fixed columns (``Constraints.fixed``/``fixed_mask``): replaced, x0 <- m * known + (1 - m) * x0
   (a fixed upper or lower body taken from another motion);
2. keyframes: a smooth correction per constrained column c, x0_c(f) += sum_l g(f - f_l) a_l with a
   Gaussian g(d) = exp(-d^2 / (2 sigma^2)), the a_l solving G a = r (G_kl = g(f_k - f_l), r_k = target_k -
   x0_c(f_k)), so the motion passes exactly through every keyframe and its neighbours bend with it; a
   joint-position correction adds its time derivative sum_l g'(f - f_l) a_l fps to the joint's
   velocity column;
3. root path: positions are integrated from heading-frame velocities (``robot/motion.py``),
   p_f = sum_{i < f} R_z(psi_i) v_i dt. With the heading psi held, p is linear in the velocities, and the
   smallest correction u (world frame, in the metric of a Gaussian kernel M over frames) with
   p_{f_w} + sum_{i < f_w} u_i dt = target_w is u = M A^T (A M A^T)^-1 e, A_wi = dt [i < f_w],
   e = target - p(f_w); the heading-frame velocities get v_i += R_z(-psi_i) u_i. Before that, with
   ``RootPath.face``, the heading is turned toward the path at each waypoint by a Gaussian correction
   of the integrated yaw (as for keyframes, on psi = sum yaw_rate dt), so the robot walks along it.

The denoiser sees the corrected x_0 through x_t at the next step, so its own predictions bend toward
the constraints (legs that step with the imposed root velocity, a body that reaches the keyframe);
``ConstraintReport`` keeps how far the prediction was before the last correction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from robotmdm.learn.diffusion.mdm import MDM
from robotmdm.learn.diffusion.scheduler import DiffusionScheduler, check_guidance_interval, guidance_at, reverse_loop
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, JOINT_VEL, NUM_JOINTS, ROOT_VEL_XY, ROOT_YAW_RATE

METHODS = ("blend", "continue")


@dataclass
class Window:
    """One denoiser call's slice of a long motion."""

    timeline: int
    """Row of the (B, N, 47) batch this window belongs to."""
    start: int
    """First frame of the window in the whole motion."""
    length: int
    """Frames in the window (<= the model's max_frames)."""
    text: int
    """Row of the text-embedding table that conditions it."""
    weight: np.ndarray
    """Blend weights (length,) > 0 ('blend'): the crossfade with the neighbouring windows."""
    context: int = 0
    """Leading frames copied from the previous window ('continue')."""
    order: int = 0
    """Position of the window in its timeline (0 first); 'continue' runs order 0, 1, ... in turn."""


@dataclass
class WindowPlan:
    """How B motions of N frames are covered by windows."""

    n_frames: int
    """Frames N of every motion of the batch."""
    batch: int
    """Motions B."""
    windows: list[Window]
    """The windows; every frame of every motion is covered by at least one."""
    method: str = "blend"
    """'blend' or 'continue' (module docstring)."""

    def validate(self, max_frames: int) -> None:
        if self.method not in METHODS:
            raise InputError(f"transition method must be one of {METHODS}, got {self.method!r}")
        cover = np.zeros((self.batch, self.n_frames), dtype=np.int64)
        for w in self.windows:
            if not 1 <= w.length <= max_frames:
                raise InputError(f"window of {w.length} frames; the model takes 1 to {max_frames}")
            if w.start < 0 or w.start + w.length > self.n_frames:
                raise InputError(
                    f"window [{w.start}, {w.start + w.length}) outside the motion's {self.n_frames} frames"
                )
            cover[w.timeline, w.start : w.start + w.length] += 1
        if cover.min() < 1:
            raise InputError("window plan leaves frames uncovered")


@dataclass
class Keyframe:
    """A pose the motion must pass through at one frame."""

    frame: int
    """Frame index in the motion."""
    values: np.ndarray
    """Target features (47,) (de-normalised); only the columns in ``columns`` are used."""
    columns: np.ndarray
    """Bool (47,): the constrained columns (joint positions, optionally root height / orientation)."""


@dataclass
class RootPath:
    """Waypoints the integrated root must pass (start of the motion at (0, 0), facing +x)."""

    frames: np.ndarray
    """Frame index of each waypoint, int (W,), each >= 1."""
    xy: np.ndarray
    """Root position at those frames in the start frame [m], (W, 2)."""
    face: bool = True
    """Also turn the heading at each waypoint toward the path (the chord from the waypoint before to the
    one after), so that the robot walks along the path instead of side-stepping it."""


@dataclass
class Constraints:
    """What one motion must satisfy (module docstring); every part optional."""

    keyframes: list[Keyframe] = field(default_factory=list)
    """Poses at given frames."""
    fixed: np.ndarray | None = None
    """Known features (N, 47) (de-normalised) where ``fixed_mask`` is set."""
    fixed_mask: np.ndarray | None = None
    """Bool (N, 47): the columns and frames replaced by ``fixed``."""
    root_path: RootPath | None = None
    """Root waypoints."""
    keyframe_sigma_s: float = 0.3
    """Width sigma of the keyframe correction's Gaussian [s]."""
    path_sigma_s: float = 0.5
    """Width sigma of the root-path correction's Gaussian kernel [s]."""

    def empty(self) -> bool:
        return not self.keyframes and self.fixed_mask is None and self.root_path is None


@dataclass
class ConstraintReport:
    """How far the model's own last x_0 was from the constraints before the last correction."""

    keyframe_rms_deg: list[float] = field(default_factory=list)
    """Per keyframe, joint RMS [deg] of the constrained joints."""
    waypoint_error_m: list[float] = field(default_factory=list)
    """Per waypoint, distance of the integrated root [m]."""


def gaussian(d: torch.Tensor, sigma: float) -> torch.Tensor:
    """g(d) = exp(-d^2 / (2 sigma^2)) (d and sigma in frames)."""
    return torch.exp(-0.5 * (d / sigma) ** 2)


class ConstraintOperator:
    """Applies one motion's :class:`Constraints` to a de-normalised x_0 (N, 47) (module docstring, 1-3).

    The kernels and the path system depend only on frames, so they are built once per motion.
    """

    def __init__(self, c: Constraints, n_frames: int, fps: float, device: torch.device | str):
        self.c, self.n, self.fps = c, n_frames, float(fps)
        dev = torch.device(device)
        f = torch.arange(n_frames, dtype=torch.float64, device=dev)
        self.fixed = self.fixed_mask = None
        if c.fixed_mask is not None:
            if c.fixed is None or c.fixed.shape != (n_frames, FEATURE_DIM) or c.fixed_mask.shape != c.fixed.shape:
                raise InputError(f"fixed features and mask must be ({n_frames}, {FEATURE_DIM})")
            self.fixed = torch.as_tensor(c.fixed, dtype=torch.float32, device=dev)
            self.fixed_mask = torch.as_tensor(c.fixed_mask, dtype=torch.bool, device=dev)
        # Keyframes: per constrained column, the keyframes that constrain it and G^-1.
        self.kf_cols: list[tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]] = []
        if c.keyframes:
            frames = np.array([k.frame for k in c.keyframes])
            if frames.min() < 0 or frames.max() >= n_frames:
                raise InputError(f"keyframe frames must be in [0, {n_frames - 1}], got {frames.min()}..{frames.max()}")
            if len(set(frames.tolist())) != len(frames):
                raise InputError("two keyframes at the same frame")
            sigma = max(c.keyframe_sigma_s * self.fps, 1.0)
            ff = torch.as_tensor(frames, dtype=torch.float64, device=dev)
            self.kf_g = gaussian(f[:, None] - ff[None, :], sigma)  # (N, K)
            # g'(d) = -d / sigma^2 g(d) per frame; times fps gives rad/s for a joint-position correction.
            self.kf_dg = -(f[:, None] - ff[None, :]) / sigma**2 * self.kf_g * self.fps
            cols = np.stack([k.columns for k in c.keyframes])  # (K, 47)
            vals = np.stack([k.values for k in c.keyframes])
            for col in np.flatnonzero(cols.any(axis=0)):
                sel = np.flatnonzero(cols[:, col])
                sel_t = torch.as_tensor(sel, device=dev)
                G = self.kf_g[ff[sel_t].long()][:, sel_t]
                target = torch.as_tensor(vals[sel, col], dtype=torch.float64, device=dev)
                self.kf_cols.append((int(col), sel_t, torch.linalg.inv(G), target))
            self.kf_frames = torch.as_tensor(frames, device=dev)
        self.path = None
        if c.root_path is not None:
            if self.fixed_mask is not None and bool(self.fixed_mask[:, ROOT_VEL_XY].any()):
                raise InputError("--root-path: not with a fixed lower body (its root velocities are fixed)")
            pf = np.asarray(c.root_path.frames, dtype=np.int64)
            if pf.min() < 1 or pf.max() >= n_frames:
                raise InputError(f"root path waypoints must lie in frames [1, {n_frames - 1}]")
            sigma = max(c.path_sigma_s * self.fps, 1.0)
            dt = 1.0 / self.fps
            A = (f[None, :] < torch.as_tensor(pf, dtype=torch.float64, device=dev)[:, None]).double() * dt  # (W, N)
            M = gaussian(f[:, None] - f[None, :], sigma)  # (N, N), positive definite
            B = M @ A.T  # (N, W)
            self.path = (
                torch.as_tensor(pf, device=dev),
                torch.as_tensor(c.root_path.xy, dtype=torch.float64, device=dev),
                B,
                torch.linalg.inv(A @ B),
            )
            self.heading = None
            if c.root_path.face:
                pts = np.concatenate([np.zeros((1, 2)), np.asarray(c.root_path.xy, dtype=np.float64)])
                nxt = np.minimum(np.arange(len(pf)) + 2, len(pts) - 1)
                chord = pts[nxt] - pts[np.arange(len(pf))]
                theta = np.arctan2(chord[:, 1], chord[:, 0])
                pft = torch.as_tensor(pf, dtype=torch.float64, device=dev)
                # psi(0) = 0 is fixed: the kernel g(f - f_l) - g(-f_l) keeps the correction zero at frame 0.
                K = gaussian(f[:, None] - pft[None, :], sigma) - gaussian(-pft, sigma)[None, :]
                self.heading = (torch.as_tensor(theta, dtype=torch.float64, device=dev), K, torch.linalg.inv(K[pf]))

    def root_positions(self, x0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Heading psi (N,) [rad] and root xy (N, 2) [m] integrated from x0's velocity columns (float64)."""
        x = x0.double()
        dt = 1.0 / self.fps
        psi = torch.cat([x.new_zeros(1), torch.cumsum(x[:-1, ROOT_YAW_RATE], 0) * dt])
        v = x[:, ROOT_VEL_XY]
        c, s = torch.cos(psi), torch.sin(psi)
        world = torch.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], dim=1)
        xy = torch.cat([x.new_zeros(1, 2), torch.cumsum(world[:-1] * dt, 0)])
        return psi, xy

    def __call__(self, x0: torch.Tensor, report: ConstraintReport | None = None) -> torch.Tensor:
        """x0 (N, 47) de-normalised -> the corrected x0 (a new tensor)."""
        x = x0.clone()
        # 1. Fixed columns: replacement.
        if self.fixed_mask is not None:
            x = torch.where(self.fixed_mask, self.fixed, x)
        # 2. Keyframes: Gaussian corrections through each keyframe, exact at the keyframe frames.
        if self.kf_cols:
            if report is not None:
                report.keyframe_rms_deg = self._keyframe_rms(x)
            xd = x.double()
            for col, sel, G_inv, target in self.kf_cols:
                r = target - xd[self.kf_frames[sel], col]
                a = G_inv @ r
                xd[:, col] = xd[:, col] + self.kf_g[:, sel] @ a
                j = col - JOINT_POS.start
                if 0 <= j < NUM_JOINTS:
                    vcol = JOINT_VEL.start + j
                    xd[:, vcol] = xd[:, vcol] + self.kf_dg[:, sel] @ a
            x = xd.to(x.dtype)
            if self.fixed_mask is not None:  # a keyframe never moves a fixed column
                x = torch.where(self.fixed_mask, self.fixed, x)
        # 3. Root path: smallest smooth velocity correction through the waypoints (heading held).
        if self.path is not None:
            frames, target, B, S_inv = self.path
            if self.heading is not None:
                # Heading psi_f = sum_{i<f} yaw_rate_i dt: a smooth correction d(f) through the chord
                # directions at the waypoints is yaw_rate_i += (d_{i+1} - d_i) fps.
                theta, K, K_inv = self.heading
                psi, _ = self.root_positions(x)
                r = torch.remainder(theta - psi[frames] + math.pi, 2 * math.pi) - math.pi
                d = K @ (K_inv @ r)
                x = x.clone()
                x[:-1, ROOT_YAW_RATE] = (x[:-1, ROOT_YAW_RATE].double() + torch.diff(d) * self.fps).to(x.dtype)
            psi, xy = self.root_positions(x)
            e = target - xy[frames]  # (W, 2)
            if report is not None:
                report.waypoint_error_m = torch.linalg.norm(e, dim=1).tolist()
            u = B @ (S_inv @ e)  # (N, 2) world-frame velocity correction [m/s]
            c, s = torch.cos(psi), torch.sin(psi)
            dv = torch.stack([c * u[:, 0] + s * u[:, 1], -s * u[:, 0] + c * u[:, 1]], dim=1)  # R_z(-psi) u
            x = x.clone()
            x[:, ROOT_VEL_XY] = (x[:, ROOT_VEL_XY].double() + dv).to(x.dtype)
        return x

    def _keyframe_rms(self, x: torch.Tensor) -> list[float]:
        out = []
        for k in self.c.keyframes:
            cols = np.flatnonzero(k.columns[JOINT_POS])
            if cols.size == 0:
                out.append(0.0)
                continue
            q = x[k.frame, JOINT_POS][cols].double().cpu().numpy()
            out.append(float(np.degrees(np.sqrt(np.mean((q - k.values[JOINT_POS][cols]) ** 2)))))
        return out


def _gather(plan_windows: list[Window], n_frames: int, device) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat frame indices (W, L) into a (B * N) frame table and the valid mask (W, L)."""
    L = max(w.length for w in plan_windows)
    idx = torch.zeros(len(plan_windows), L, dtype=torch.long)
    mask = torch.zeros(len(plan_windows), L, dtype=torch.bool)
    for k, w in enumerate(plan_windows):
        idx[k, : w.length] = w.timeline * n_frames + w.start + torch.arange(w.length)
        mask[k, : w.length] = True
    return idx.to(device), mask.to(device)


@torch.no_grad()
def sample_plan(
    model: MDM,
    scheduler: DiffusionScheduler,
    plan: WindowPlan,
    text_table: torch.Tensor,
    guidance: float = 2.5,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    constraints: list[Constraints | None] | None = None,
    batch_size: int = 64,
    reports: list[ConstraintReport] | None = None,
    guidance_interval: tuple[float, float] | None = None,
) -> torch.Tensor:
    """Sample the B motions of ``plan`` (module docstring); returns de-normalised (B, N, 47) features.

    ``text_table``: (T, 384) embeddings that ``Window.text`` indexes; ``constraints``: one per motion
    (None: free); ``batch_size``: windows per denoiser call; ``reports``: filled per motion.
    ``guidance_interval``: (lo, hi) noise fractions where ``guidance`` applies (scheduler.guidance_at; None: every
    step); every window of a step gets the same scale.
    """
    plan.validate(model.config.max_frames)
    interval = check_guidance_interval(guidance_interval)
    n_train = scheduler.config.num_train_timesteps
    dev = text_table.device
    B, N, D = plan.batch, plan.n_frames, model.config.feature_dim
    ops: list[ConstraintOperator | None] = [None] * B
    if constraints is not None:
        if len(constraints) != B:
            raise InputError(f"constraints: expected {B} (one per motion), got {len(constraints)}")
        ops = [None if c is None or c.empty() else ConstraintOperator(c, N, model.config.fps, dev) for c in constraints]
    if reports is not None:
        reports[:] = [ConstraintReport() for _ in range(B)]
    norm = model.normalizer

    def impose_physical(x: torch.Tensor, last: bool = False) -> torch.Tensor:
        """x (B, N, 47) in physical units -> constrained, for the motions that have constraints."""
        for b, op in enumerate(ops):
            if op is not None:
                x[b] = op(x[b], reports[b] if (reports is not None and last) else None)
        return x

    def impose(x0: torch.Tensor) -> torch.Tensor:
        """x0 (B, N, 47) normalised -> constrained (normalised). The normaliser reads a column that was
        constant in training as its constant, so the final motion is constrained in physical units
        (:func:`impose_physical`) after the last step, never through this round trip."""
        if all(op is None for op in ops):
            return x0
        return norm.normalize(impose_physical(norm.denormalize(x0)))

    def predict(windows: list[Window], xw: torch.Tensor, mask: torch.Tensor, t: int) -> torch.Tensor:
        emb = text_table[torch.as_tensor([w.text for w in windows], device=dev)]
        s_t = guidance_at(t, n_train, guidance, interval)
        out = []
        for s in range(0, len(windows), batch_size):
            sl = slice(s, s + batch_size)
            tt = torch.full((xw[sl].shape[0],), t, dtype=torch.long, device=dev)
            out.append(model.guided_x0(xw[sl], tt, emb[sl], mask[sl], s_t))
        return torch.cat(out)

    if plan.method == "blend":
        windows = sorted(plan.windows, key=lambda w: w.length)  # less padding per chunk
        idx, mask = _gather(windows, N, dev)
        weight = torch.zeros(idx.shape, dtype=torch.float32)
        for k, w in enumerate(windows):
            weight[k, : w.length] = torch.as_tensor(w.weight, dtype=torch.float32)
        weight = weight.to(dev)
        flat_idx, flat_w = idx[mask], weight[mask]
        den = torch.zeros(B * N, device=dev).index_add_(0, flat_idx, flat_w)[:, None]

        def x0_fn(x: torch.Tensor, t: int) -> torch.Tensor:
            table = x.reshape(B * N, D)
            xw = table[idx] * mask[..., None]
            x0w = predict(windows, xw, mask, t)
            num = torch.zeros(B * N, D, device=dev).index_add_(0, flat_idx, x0w[mask] * flat_w[:, None])
            return impose((num / den).reshape(B, N, D))

        x0 = reverse_loop(scheduler, x0_fn, (B, N, D), dev, generator, steps, sampler)
        return impose_physical(norm.denormalize(x0), last=True)

    # 'continue': the windows of order k (one per motion at most) after those of order k - 1.
    done = torch.zeros(B, N, D, device=dev)  # normalised, finished frames
    for order in sorted({w.order for w in plan.windows}):
        windows = [w for w in plan.windows if w.order == order]
        idx, mask = _gather(windows, N, dev)
        L = idx.shape[1]
        known = torch.zeros(len(windows), L, dtype=torch.bool, device=dev)
        for k, w in enumerate(windows):
            known[k, : w.context] = True
        known_x0 = done.reshape(B * N, D)[idx] * mask[..., None]

        def x0_fn(x: torch.Tensor, t: int, windows=windows, mask=mask, known=known, known_x0=known_x0) -> torch.Tensor:
            x0w = predict(windows, x * mask[..., None], mask, t)
            # x_0 replacement on the context frames (MDM's inpainting).
            return torch.where(known[..., None], known_x0, x0w)

        x0w = reverse_loop(scheduler, x0_fn, (len(windows), L, D), dev, generator, steps, sampler)
        table = done.reshape(B * N, D)
        table[idx[mask & ~known]] = x0w[mask & ~known]
    x = norm.denormalize(done)
    if any(op is not None for op in ops):  # constraints on the joined motion (the windows ran free)
        x = impose_physical(x, last=True)
    return x
