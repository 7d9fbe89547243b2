"""Augmented copies of reference motions that cover what real (retargeted human) motion has.

The procedural library's clips are upright (root tilt 0), at one standing height, with the hips
never yawed and the arms near the body; retargeted mocap has a forward-leaning torso (median tilt
4-10 deg), crouched and toe-out gaits (hip yaw up to 0.4 rad), bent elbows, a lowered head and
human timing. Each augmented copy of a clip draws, from the distributions written down in
:class:`AugmentConfig`:

* a time warp: tau(u) = integral of s (1 + a sin(2 pi u / P + phi)) du over the output time u, a
  global speed s and a smooth modulation (monotone since a < 1); states are interpolated at tau;
* a root tilt offset R_off = R_y(pitch) R_x(roll) in the root frame, compensated at the hips
  (hip pitch -= pitch, hip roll -= roll; all hinge axes of the robot are +x, +y or +z at rest) so
  the legs keep their orientation in the world;
* a crouch: knee += d, hip pitch -= d / 2, ankle pitch -= d / 2 (thigh and shank of about equal
  length: the ankle stays under the hip and the foot keeps its pitch), which lowers the root;
* a toe-out: left hip yaw -= y, right hip yaw += y;
* a higher step: in each swing phase of a foot (its sole off the ground, from the source's
  contacts) hip pitch -= h b(t), knee += 2 h b(t), ankle pitch -= h b(t) with the bump
  b(t) = sin^2(pi (t - t0) / (t1 - t0)) over the phase [t0, t1]: the thigh swings forward by h and
  the shank back by h, so the ankle rises by about 2 l (1 - cos h) (l: thigh ~ shank length) above
  where it was, not forward, with the foot's pitch kept, and b = 0 where the foot is down (humans
  lift the swing foot higher than the library's gaits, up to a thigh 80 deg from the vertical);
* arm and neck posture offsets: shoulder pitch, shoulder roll (away from the body), elbow bend,
  neck pitch (looking down);
* with ``twist_deg`` > 0 (off by default), a pelvis twist: the root turns about the vertical by a smooth
  psi_off(t) = A sum_k sin(2 pi f_k t + phi_k) / max_t |sum_k ...| (three frequencies f_k in ``twist_hz``, peak A),
  compensated at the hips (both hip yaws -= psi_off, so the thighs keep their heading in the world), and the root's
  path re-derived from the planted feet afterwards (robot/plant_feet.py), so that the stance foot stays where it was
  while the body turns over it. Real mocap twists and pivots the pelvis (the shared CMU clips: yaw rate p95 3.7
  rad/s, p99 6.9) where the library's heading hardly moves (p95 0.33 rad/s; docs/TRACKING.md, session 27). Its draws
  come from a stream of their own (``rng.spawn``), so the other draws of a copy do not depend on it;
* with ``turn_deg`` > 0 (off by default), a turn while stepping: the heading gains psi_turn(t), a total
  Theta = +-U(0, A) spread over the single-support frames of a window of ``turn_window_s`` (a sin^2 bump of the
  window times the single-support indicator, so the body never turns with both feet down), and each leg's hip yaw
  takes delta_k(t) = -(psi_turn(t) - c) over each of its stance phases [a, b] with c = (psi_turn(a) + psi_turn(b)) / 2,
  so the planted foot keeps its heading in the world while the pelvis turns over it (it lands turned by +Delta / 2
  and leaves at -Delta / 2, Delta the turn of that stance), eased from one stance's end value to the next stance's
  start value over the swing in between (the swing foot leads into the turn). Each stance's Delta / 2 is capped at
  ``turn_step_rad`` and at the hip yaw's room to its limits, so the total reached can be less than drawn (recorded as
  ``turn_deg``). With ``turn_pivot`` > 0 a share p of each stance's turn is a pivot of the planted foot about its
  ankle (delta_k scaled by 1 - p; the cap then applies to that part). The root's path is re-derived from the planted
  feet, as for the twist. Real mocap turns while it steps (the shared CMU clips: 135 deg of heading within their
  first steps, the hop 345 deg) where the library turns at most 0.5 rad per step (``turn_in_place``, ``spin``). Its
  draws come from a stream of their own too (a second ``rng.spawn``, after the twist's);
* with ``bend_deg`` > 0 (off by default), a bend at the hips: over one window of double support (both feet down
  throughout; a clip without one long enough gets no bend) the root pitches forward by b(t) = B e(t) with B
  =U(B_max / 3, B_max), cut where the clip already leans so that the root stays within B_max of upright, and e(t)
  an eased envelope (rise, hold, return; with ``bend_count`` N > 1, up to N such bends in a row, upright in between,
  each after the first to a share of B) about the hips (the root moved so that the midpoint of the hip-pitch hinges
  stays where it was), compensated at both hip pitches (-b, so the thighs keep their orientation and the feet their
  place), together with a crouch d(t) = D e(t) (knee +d, hip and ankle pitch -d / 2 each, as the crouch above); then
  the body is moved back over the feet where the robot's CoM leaves them (robot.mocap.retarget.rebalance: a smooth
  horizontal shift of the upper body, feet pinned, IK re-solved). Real mocap bends the pelvis about 75 deg forward
  to pick something up or wash (the CMU held-out subjects), fast, knees bent, and again and again (4-6 times past
  45 deg a motion); the library's deepest bow is 46 deg, slow and straight-legged (docs/TRACKING.md, sessions 31
  and 33). Its draws come from a stream of its own (a third ``rng.spawn``, after the turn's);
* a left/right mirror (robot/mirror.py) with probability ``mirror_prob``.

Then the feet are put back on the ground where the clip had them (the source's contacts: soles
within ``contact_height`` of the ground, time-warped with the clip) and the result is projected
onto the robot's limits (robot/mocap/feasibility.py), so an augmented clip is as feasible as an
imported one. Captions are kept (mirrored with the motion).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmdm.robot.clip import Clip
from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import runs_of


@dataclass
class AugmentConfig:
    """``robotmdm dataset augment``: what each augmented copy draws (U(a, b): uniform)."""

    copies: int = 2
    """Augmented copies per source clip."""
    seed: int = 0
    """Seed of the draws (copy k of clip i uses the stream (seed, i, k))."""
    speed: tuple[float, float] = (0.8, 1.25)
    """Global time-warp speed s =U(a, b) (> 1: faster)."""
    warp_amplitude: float = 0.15
    """Time-warp modulation a =U(0, this) (< 1 keeps time monotone)."""
    warp_period_s: tuple[float, float] = (1.0, 4.0)
    """Time-warp modulation period P =U(a, b) [s]."""
    tilt_pitch_deg: tuple[float, float] = (-3.0, 12.0)
    """Root pitch offset =U(a, b) [deg] (positive: leaning forward)."""
    tilt_roll_deg: float = 4.0
    """Root roll offset =U(-this, this) [deg]."""
    crouch_rad: tuple[float, float] = (0.0, 0.6)
    """Extra knee bend d =U(a, b) [rad] (hip and ankle pitch take -d / 2 each)."""
    toe_out_rad: tuple[float, float] = (-0.1, 0.35)
    """Hip yaw toe-out y =U(a, b) [rad] (left -y, right +y)."""
    step_height_rad: tuple[float, float] = (0.0, 0.6)
    """Extra swing-phase hip flexion h =U(a, b) [rad] (knee +2 h, ankle -h at the bump's peak)."""
    min_swing_s: float = 0.15
    """Swing phases shorter than this get no higher step [s] (contact flicker, shuffles)."""
    shoulder_pitch_rad: float = 0.4
    """Shoulder pitch offset =U(-this, this) [rad], both arms."""
    shoulder_roll_rad: float = 0.3
    """Shoulder roll offset away from the body =U(0, this) [rad]."""
    elbow_rad: float = 1.2
    """Extra elbow bend =U(0, this) [rad]."""
    neck_pitch_rad: tuple[float, float] = (0.0, 0.5)
    """Neck pitch offset =U(a, b) [rad] (positive: looking down)."""
    twist_deg: float = 0.0
    """Pelvis twist peak A =U(0, this) [deg] (0: no twist; see the module docstring)."""
    twist_hz: tuple[float, float] = (0.3, 1.5)
    """Frequencies f_k =U(a, b) [Hz] of the twist's three sines."""
    turn_deg: float = 0.0
    """Turn while stepping: total Theta = +-U(0, this) [deg] (0: no turn; see the module docstring)."""
    turn_window_s: tuple[float, float] = (0.8, 2.5)
    """Length =U(a, b) [s] of the window the turn is spread over (centred on a random single-support frame)."""
    turn_step_rad: float = 0.45
    """Most hip-yaw offset a stance phase of the turn may take, Delta / 2 [rad] (hip yaw range +-0.6 rad)."""
    turn_pivot: float = 0.0
    """Share p =U(0, this) of each stance's turn taken by pivoting the planted foot with the pelvis (only the rest,
    1 - p, goes to the hip yaw): real mocap pivots its stance foot (the shared CMU clips: 51 deg per stance at the
    90th percentile, the CMU training set 18)."""
    bend_deg: float = 0.0
    """Bend at the hips: peak B =U(this / 3, this) [deg], and the root's tilt from upright with it at most this (0: no
    bend; see the module docstring)."""
    bend_rise_s: tuple[float, float] = (0.3, 1.2)
    """Time =U(a, b) [s] the bend takes to reach its peak, and to return."""
    bend_hold_s: tuple[float, float] = (0.2, 1.5)
    """Time =U(a, b) [s] the bend is held at its peak."""
    bend_crouch_rad: tuple[float, float] = (0.0, 1.2)
    """Knee bend D =U(a, b) [rad] that goes with the bend (hip and ankle pitch take -D / 2 each)."""
    bend_count: int = 1
    """Up to this many bends in a row, =U{1, ..., this} drawn, each back to upright before the next (as many as the
    window of double support holds): the CMU held-out subjects bend past 45 deg 4-6 times a motion."""
    bend_gap_s: tuple[float, float] = (0.2, 1.0)
    """Time =U(a, b) [s] upright between two bends in a row."""
    bend_repeat_depth: tuple[float, float] = (0.6, 1.0)
    """Depth of each bend after the first, as a share =U(a, b) of the first's peak B."""
    mirror_prob: float = 0.5
    """Probability that a copy is also mirrored left/right."""
    contact_height: float = 0.01
    """A sole within this height of the ground is in contact in the source clip [m]."""
    project: bool = True
    """Project each copy onto the robot's limits (robot/mocap/feasibility.py)."""
    min_seconds: float = 1.0
    """Copies shorter than this (after the warp) are dropped [s]."""
    clean_only: bool = True
    """Augment only clips without injected defects (meta 'defects'); the others get no copies."""


def _joint(robot: RobotDescription, name: str) -> int:
    return list(robot.joint_names).index(name)


def _warp_states(states, rng, cfg: AugmentConfig):
    """Interpolate states at tau(u); returns the warped states and the parameters drawn."""
    from robotmdm.robot.motion import MotionStates, joint_velocities

    fps = states.fps
    n = states.n_frames
    duration = (n - 1) / fps
    s = rng.uniform(*cfg.speed)
    a = rng.uniform(0.0, cfg.warp_amplitude)
    period = rng.uniform(*cfg.warp_period_s)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    n_max = int(np.ceil(duration * fps / (s * (1.0 - a)))) + 2
    u = np.arange(n_max) / fps
    w = 2.0 * np.pi / period
    tau = s * (u + a / w * (np.cos(phase) - np.cos(w * u + phase)))  # integral of s (1 + a sin(w u + phase))
    tau = tau[tau <= duration + 1e-9]
    x = tau * fps
    i0 = np.clip(np.floor(x).astype(np.int64), 0, max(n - 2, 0))
    f = (x - i0)[:, None]
    i1 = np.minimum(i0 + 1, n - 1)
    lerp = lambda v: (1 - f) * v[i0] + f * v[i1]  # noqa: E731
    q0, q1 = states.root_quat[i0], states.root_quat[i1]
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    quat = (1 - f) * q0 + f * q1
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    joints = lerp(states.joint_pos)
    out = MotionStates(lerp(states.root_pos), quat, joints, joint_velocities(joints, fps), fps)
    return out, {"speed": float(s), "warp_amplitude": float(a), "warp_period_s": float(period)}


def _twist(n: int, fps: float, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray | None:
    """psi_off (n,) [rad] of the pelvis twist (module docstring), or None when ``cfg.twist_deg`` is 0."""
    if cfg.twist_deg <= 0.0:
        return None
    peak = np.deg2rad(rng.uniform(0.0, cfg.twist_deg))
    freqs = rng.uniform(*cfg.twist_hz, 3)
    phases = rng.uniform(0.0, 2.0 * np.pi, 3)
    t = np.arange(n)[:, None] / fps
    sig = np.sin(2.0 * np.pi * freqs * t + phases).sum(axis=1)
    return peak * sig / max(float(np.abs(sig).max()), 1e-9)


def _turn(
    contacts: np.ndarray, hip_yaw: np.ndarray, fps: float, rng: np.random.Generator, cfg: AugmentConfig, room: tuple
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """The turn while stepping (module docstring): psi_turn (n,) [rad], delta (n, 2) [rad] the hip-yaw offsets of the
    left and right leg, and the hip yaw's share 1 - p; None when ``cfg.turn_deg`` is 0 or the clip has no
    single-support frame.

    Args:
        contacts: (n, 2) bool, the feet (left, right) on the ground; hip_yaw: (n, 2) the hip yaws [rad] before the
        turn; room: (lo (2,), hi (2,)) the hip yaws' joint limits [rad].
    """
    from robotmdm.robot.library.base import ease

    if cfg.turn_deg <= 0.0:
        return None
    n = contacts.shape[0]
    theta = np.deg2rad(rng.uniform(0.0, cfg.turn_deg)) * rng.choice([-1.0, 1.0])
    width = rng.uniform(*cfg.turn_window_s) * fps  # [frames]
    single = contacts.sum(axis=1) == 1
    frames = np.flatnonzero(single)
    if frames.size == 0:
        return None
    centre = frames[rng.integers(frames.size)]
    keep = 1.0 - (rng.uniform(0.0, cfg.turn_pivot) if cfg.turn_pivot > 0.0 else 0.0)  # the hip yaw's share, 1 - p
    u = (np.arange(n) - centre) / width + 0.5
    w = np.where((u > 0.0) & (u < 1.0), np.sin(np.pi * u) ** 2, 0.0) * single
    w[0] = 0.0  # psi_turn(0) = 0
    if w.sum() <= 0.0:
        return None
    dpsi = theta * w / w.sum()  # (n,) heading gained between frame t - 1 and t
    lo, hi = room
    margin = 0.02  # [rad] kept from the limit
    for k in range(2):
        for a, b in runs_of(contacts[:, k]):
            spread = abs(dpsi[a + 1 : b].sum())
            fit = min((hi[k] - hip_yaw[a:b, k]).min(), (hip_yaw[a:b, k] - lo[k]).min()) - margin
            fit = min(fit, cfg.turn_step_rad)
            cap = 2.0 * max(fit, 0.0) / max(keep, 1e-6)
            if spread > cap:
                dpsi[a + 1 : b] *= cap / spread
    psi = np.cumsum(dpsi)
    delta = np.zeros((n, 2))
    for k in range(2):
        stances = runs_of(contacts[:, k])
        if not stances:
            continue
        ends = []  # per stance: (a, b, value at a, value at b - 1)
        for a, b in stances:
            c = 0.5 * (psi[a] + psi[b - 1])
            delta[a:b, k] = -(psi[a:b] - c)
            ends.append((a, b, delta[a, k], delta[b - 1, k]))
        delta[: ends[0][0], k] = ends[0][2]
        delta[ends[-1][1] :, k] = ends[-1][3]
        for (_, b0, _, v0), (a1, _, v1, _) in zip(ends[:-1], ends[1:]):  # swings: ease from one stance to the next
            s = (np.arange(b0, a1) - b0 + 1) / (a1 - b0 + 1)
            delta[b0:a1, k] = v0 + (v1 - v0) * ease(s)
    return psi, keep * delta, keep


def _bend(contacts: np.ndarray, fps: float, rng: np.random.Generator, cfg: AugmentConfig) -> tuple | None:
    """The bends at the hips (module docstring): their envelope e (n,) in [0, 1] (one eased rise, hold and return per
    bend, the first to 1, each one after it to its depth share, upright in between), the peak B [rad] and crouch D
    [rad]; None when ``cfg.bend_deg`` is 0 or no run of double support (contacts (n, 2) bool, both True) holds the
    first bend. With ``bend_count`` 1 the draws are those of a single bend only, so such copies are as before."""
    from robotmdm.robot.library.base import envelope

    if cfg.bend_deg <= 0.0:
        return None
    peak = np.deg2rad(rng.uniform(cfg.bend_deg / 3.0, cfg.bend_deg))
    rise, hold = rng.uniform(*cfg.bend_rise_s), rng.uniform(*cfg.bend_hold_s)
    crouch = rng.uniform(*cfg.bend_crouch_rad)
    pick = rng.uniform()  # where the bends sit in their run of double support
    bends = [(0.0, rise, hold, 1.0)]  # (gap before [s], rise [s], hold [s], depth share)
    if cfg.bend_count > 1:
        for _ in range(int(rng.integers(1, cfg.bend_count + 1)) - 1):
            gap, r, h = rng.uniform(*cfg.bend_gap_s), rng.uniform(*cfg.bend_rise_s), rng.uniform(*cfg.bend_hold_s)
            bends.append((gap, r, h, rng.uniform(*cfg.bend_repeat_depth)))
    frames = lambda bs: int(np.ceil(sum(g + 2.0 * r + h for g, r, h, _ in bs) * fps)) + 1  # noqa: E731
    runs = [(a, b) for a, b in runs_of(contacts.all(axis=1)) if b - a >= frames(bends[:1])]
    if not runs:
        return None
    a, b = max(runs, key=lambda r: r[1] - r[0])  # the longest run (the draws above do not depend on the clip)
    while frames(bends) > b - a:  # as many bends as the run holds
        bends.pop()
    start = a + int(pick * (b - a - frames(bends)))
    t = np.arange(contacts.shape[0]) / fps
    e, t0 = np.zeros_like(t), start / fps
    for gap, r, h, depth in bends:
        t0 += gap
        e += depth * envelope(t, t0, t0 + 2.0 * r + h, r)
        t0 += 2.0 * r + h
    return e, peak, crouch, len(bends)


def _hip_pitch_anchors(robot: RobotDescription, root_pos, root_quat, joint_pos) -> np.ndarray:
    """Midpoint (n, 3) [m] of the two hip-pitch hinges in the world (forward kinematics of the states)."""
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.rotations import quat_rotate

    bp, bq = forward_kinematics(robot, root_pos, root_quat, joint_pos)
    anchors = []
    for side in ("left", "right"):
        k = _joint(robot, f"{side}_hip_pitch")
        body = robot.joint_body[k]
        anchors.append(bp[:, body] + quat_rotate(bq[:, body], np.broadcast_to(robot.joint_pos[k], bp[:, body].shape)))
    return 0.5 * (anchors[0] + anchors[1])


def swing_bump(swing: np.ndarray, min_frames: int) -> np.ndarray:
    """b(t) (n,) in [0, 1]: sin^2(pi (t - t0 + 1) / (L + 1)) over each run t0 <= t < t0 + L of True
    frames of ``swing`` (n,) bool at least ``min_frames`` long, 0 elsewhere (it would be zero one frame
    before and after the run: the lifted foot leaves and meets the ground where the source's did)."""
    out = np.zeros(len(swing))
    for a, b in runs_of(swing):
        if b - a < min_frames:
            continue
        t = np.arange(a, b)
        out[a:b] = np.sin(np.pi * (t - a + 1) / (b - a + 1)) ** 2
    return out


def augment_features(
    features: np.ndarray, fps: float, rng: np.random.Generator, cfg: AugmentConfig, robot: RobotDescription
) -> tuple[np.ndarray, dict]:
    """One augmented copy of a (n, 47) motion. Returns (features, parameters drawn incl. 'mirrored')."""
    from robotmdm.robot.mirror import mirror_features
    from robotmdm.robot.mocap.feasibility import FeasibilityConfig, ground_offset, project_motion, sole_heights
    from robotmdm.robot.motion import MotionStates, features_from_states, joint_velocities, states_from_features
    from robotmdm.robot.rotations import quat_from_axis_angle, quat_mul, tilt_rad

    st = states_from_features(features, fps)
    st, params = _warp_states(st, rng, cfg)
    contacts = sole_heights(robot, st.root_pos, st.root_quat, st.joint_pos) <= cfg.contact_height
    q = st.joint_pos.copy()
    j = lambda name: _joint(robot, name)  # noqa: E731
    pitch = np.deg2rad(rng.uniform(*cfg.tilt_pitch_deg))
    roll = np.deg2rad(rng.uniform(-cfg.tilt_roll_deg, cfg.tilt_roll_deg))
    crouch = rng.uniform(*cfg.crouch_rad)
    toe = rng.uniform(*cfg.toe_out_rad)
    sp = rng.uniform(-cfg.shoulder_pitch_rad, cfg.shoulder_pitch_rad, 2)
    sr = rng.uniform(0.0, cfg.shoulder_roll_rad, 2)
    el = rng.uniform(0.0, cfg.elbow_rad, 2)
    neck = rng.uniform(*cfg.neck_pitch_rad)
    step = rng.uniform(*cfg.step_height_rad)
    lo, hi = robot.joint_range[:, 0], robot.joint_range[:, 1]
    e_x, e_y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    off = quat_mul(quat_from_axis_angle(e_y, pitch), quat_from_axis_angle(e_x, roll))
    quat = quat_mul(st.root_quat, np.broadcast_to(off, st.root_quat.shape))
    twist = _twist(st.n_frames, fps, rng.spawn(1)[0], cfg)  # (n,) [rad]: its own stream (module docstring)
    if twist is not None:
        quat = quat_mul(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), twist), quat)  # about the world vertical
    for k, side in enumerate(("left", "right")):
        q[:, j(f"{side}_hip_pitch")] += -pitch - crouch / 2
        q[:, j(f"{side}_hip_roll")] += -roll
        q[:, j(f"{side}_knee")] += crouch
        q[:, j(f"{side}_ankle_pitch")] += -crouch / 2
        q[:, j(f"{side}_hip_yaw")] += toe if side == "right" else -toe
        if twist is not None:
            q[:, j(f"{side}_hip_yaw")] -= twist  # the thigh keeps its world heading while the pelvis turns
        lift = step * swing_bump(~contacts[:, k], int(np.ceil(cfg.min_swing_s * fps)))
        # At most what keeps all three joints inside their ranges (so the foot's pitch is kept exactly).
        hp, kn, an = j(f"{side}_hip_pitch"), j(f"{side}_knee"), j(f"{side}_ankle_pitch")
        room = np.minimum.reduce([q[:, hp] - lo[hp], (hi[kn] - q[:, kn]) / 2.0, q[:, an] - lo[an]])
        lift = np.clip(lift, 0.0, np.maximum(room - 1e-3, 0.0))
        q[:, hp] -= lift
        q[:, kn] += 2.0 * lift
        q[:, an] -= lift
        q[:, j(f"{side}_shoulder_pitch")] += sp[k]
        q[:, j(f"{side}_shoulder_roll")] += sr[k] if side == "left" else -sr[k]
        q[:, j(f"{side}_elbow")] -= el[k]
    q[:, j("neck_pitch")] += neck
    hy = [j("left_hip_yaw"), j("right_hip_yaw")]
    turn = _turn(contacts, q[:, hy], fps, rng.spawn(1)[0], cfg, (lo[hy], hi[hy]))  # its own stream, after the twist's
    if turn is not None:
        psi_turn, delta, _ = turn
        quat = quat_mul(quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), psi_turn), quat)
        q[:, hy] += delta
    bend = _bend(contacts, fps, rng.spawn(1)[0], cfg)  # its own stream, after the turn's
    pos = st.root_pos.copy()
    if bend is not None:
        # The bend leaves the root within B_max of upright, whatever the clip already leans (a bow, a sit, the tilt
        # above): the tilt after the bend is at most the clip's own plus b(t) (the angle between the up vectors,
        # triangle inequality), so B is cut to min over the window of (B_max - own(t)) / e(t), and a clip that leans
        # B_max already gets none (the rebalance and the projection below move the root by up to 4 deg more).
        # Uncut, a 42-deg bow under a bend went past horizontal, head down (session 33: 179 of the 1,351 bent
        # copies of the 3,600-clip library with --bend-deg 90, up to 150 deg; none trackable).
        e, peak, crouch_b, n_bends = bend
        on = e > 1e-3
        room = float(np.min((np.deg2rad(cfg.bend_deg) - tilt_rad(quat[on])) / e[on]))
        bend = (e, min(peak, room), crouch_b, n_bends) if room > 0.0 else None
    if bend is not None:
        e, peak, crouch_b, n_bends = bend
        hips = _hip_pitch_anchors(robot, pos, quat, q)  # (n, 3): where the thighs hinge, before the bend
        quat = quat_mul(quat, quat_from_axis_angle(e_y, peak * e))  # pitch about the root's own lateral axis
        for side in ("left", "right"):
            q[:, j(f"{side}_hip_pitch")] += -peak * e
        pos += hips - _hip_pitch_anchors(robot, pos, quat, q)  # the torso turns about the hips: the legs stay put
        for side in ("left", "right"):
            q[:, j(f"{side}_hip_pitch")] += -crouch_b * e / 2
            q[:, j(f"{side}_knee")] += crouch_b * e
            q[:, j(f"{side}_ankle_pitch")] += -crouch_b * e / 2
    q = np.clip(q, lo, hi)
    pos[:, 2] -= ground_offset(sole_heights(robot, pos, quat, q), contacts)
    if bend is not None:  # the body back over the feet where the bend took the CoM out of them
        from robotmdm.robot.mocap.retarget import RetargetConfig, RetargetResult, rebalance

        feats = features_from_states(MotionStates(pos, quat, q, joint_velocities(q, fps), fps))
        r, report = rebalance(RetargetResult(feats, pos, quat, q, contacts), robot, RetargetConfig(fps=fps))
        # The shift moves the whole upper body alike, so the arms' and neck's angles to the torso stay as they were
        # (the IK's own arm solution can differ where the arm's keypoints leave an angle free): only the root and the
        # legs come from the re-solve.
        legs = robot.lower_body_dofs
        pos, quat = r.root_pos, r.root_quat
        q[:, legs] = r.joint_pos[:, legs]
        params.update(bend_deg=float(np.degrees(peak)), bend_crouch_rad=float(crouch_b),
                      bend_shift_cm=report["max_shift_cm"])  # fmt: skip
        if cfg.bend_count > 1:
            params["bend_count"] = n_bends
    if cfg.project:
        new, _ = project_motion(pos, quat, q, contacts, fps, robot, FeasibilityConfig())
    else:
        new = MotionStates(pos, quat, q, joint_velocities(q, fps), fps)
    out = features_from_states(new)
    if twist is not None or turn is not None:  # the body turns over the stance foot, not the foot under the pelvis
        from robotmdm.robot.plant_feet import plant_feet

        out, _ = plant_feet(out, fps, robot)
    if twist is not None:
        params["twist_peak_deg"] = float(np.degrees(np.abs(twist).max()))
    if turn is not None:
        params["turn_deg"] = float(np.degrees(turn[0][-1]))
        if cfg.turn_pivot > 0.0:
            params["turn_pivot"] = float(1.0 - turn[2])
    mirrored = bool(rng.uniform() < cfg.mirror_prob)
    if mirrored:
        out = mirror_features(out)
    params.update(
        tilt_pitch_deg=float(np.degrees(pitch)), tilt_roll_deg=float(np.degrees(roll)), crouch_rad=float(crouch),
        toe_out_rad=float(toe), step_height_rad=float(step),
        shoulder_pitch_rad=sp.tolist(), shoulder_roll_rad=sr.tolist(), elbow_rad=el.tolist(),
        neck_pitch_rad=float(neck), mirrored=mirrored,
    )  # fmt: skip
    return out, params


def augment_clips(
    clips: list[Clip], cfg: AugmentConfig | None = None, progress: bool = False, workers: int = 1
) -> list[Clip]:
    """``cfg.copies`` augmented copies of every clip (the originals are not included), in clip
    order; ``workers`` processes share the clips (the result does not depend on their number)."""
    from tqdm import tqdm

    cfg = cfg or AugmentConfig()
    jobs = [(i, c, cfg) for i, c in enumerate(clips)]
    if workers <= 1:
        parts = [_augment_one(j) for j in tqdm(jobs, desc="augmenting", unit="clip", disable=not progress)]
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            it = pool.imap(_augment_one, jobs, chunksize=8)
            parts = list(tqdm(it, total=len(jobs), desc="augmenting", unit="clip", disable=not progress))
    return [c for part in parts for c in part]


def _augment_one(job: tuple[int, Clip, AugmentConfig]) -> list[Clip]:
    from robotmdm.robot.mirror import mirror_caption

    i, c, cfg = job
    robot = load_robot()
    out: list[Clip] = []
    if cfg.clean_only and c.meta.get("defects"):
        return out
    for k in range(cfg.copies):
        rng = np.random.default_rng([cfg.seed, i, k])
        feats, params = augment_features(c.features, c.fps, rng, cfg, robot)
        if len(feats) < cfg.min_seconds * c.fps:
            continue
        caps = [mirror_caption(t) for t in c.captions] if params["mirrored"] else list(c.captions)
        cid = str(c.meta.get("clip_id", f"clip_{i:06d}"))
        meta = dict(c.meta, clip_id=f"{cid}_aug{k}", augmented_from=cid, augment=params)
        out.append(Clip(feats.astype(np.float32), caps, c.split, meta, c.fps))
    return out


def augment_dataset(
    src: str | Path,
    out: str | Path,
    cfg: AugmentConfig | None = None,
    include_source: bool = True,
    progress: bool = True,
    workers: int = 1,
) -> dict:
    """Write a dataset at ``out``: (the source clips, when ``include_source``, and) their augmented
    copies. Returns counts."""
    from robotmdm.robot.dataset import load_dataset, write_dataset

    cfg = cfg or AugmentConfig()
    if cfg.copies < 1:
        raise InputError(f"--copies: must be at least 1, got {cfg.copies}")
    ds = load_dataset(src)
    aug = augment_clips(ds.clips, cfg, progress, workers)
    clips = (list(ds.clips) if include_source else []) + aug
    info = {"source": "augmented", "src": str(src), "src_hash": ds.data_hash, "augment": dataclasses.asdict(cfg)}
    path = write_dataset(out, clips, info)
    return {
        "out": str(path),
        "source_clips": len(ds.clips),
        "augmented_clips": len(aug),
        "clips": len(clips),
        "hours": sum(c.duration_s for c in clips) / 3600.0,
    }
