"""Shared machinery of the procedural motion library: smooth curves, leg IK, the family interface,
caption templating and the root solver that keeps stance feet planted.

A family turns (rng, duration) into a :class:`Spec`: joint trajectories, which foot carries the
body in each frame, the torso tilt, and the captions. :func:`finalize` turns a spec into the
(n, 47) features: the root heading and horizontal position follow from the stance foot, fixed in
the world (forward kinematics of ``robot/kinematics.py``), and the root height puts the lowest
collision point on z = 0 (plus a ballistic height during the flight phase of a jump).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robotmdm.robot.description import RobotDescription
from robotmdm.robot.kinematics import forward_kinematics, lowest_point, shape_frames
from robotmdm.robot.motion import MOTION_FPS, MotionStates, features_from_states, joint_velocities
from robotmdm.robot.rotations import quat_from_rotvec, quat_from_yaw, quat_mul, rotate_z, yaw_from_quat

# Joint indices (robot/assets/biped.xml, depth-first order).
L_HIP_YAW, L_HIP_ROLL, L_HIP_PITCH, L_KNEE, L_ANKLE = 0, 1, 2, 3, 4
R_HIP_YAW, R_HIP_ROLL, R_HIP_PITCH, R_KNEE, R_ANKLE = 5, 6, 7, 8, 9
L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW = 10, 11, 12, 13
R_SH_PITCH, R_SH_ROLL, R_SH_YAW, R_ELBOW = 14, 15, 16, 17
NECK_PITCH, HEAD_YAW = 18, 19
LEFT_ARM = np.array([L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW])
RIGHT_ARM = np.array([R_SH_PITCH, R_SH_ROLL, R_SH_YAW, R_ELBOW])

# Mirror left <-> right: swap sides; roll and yaw joints change sign (axes x and z).
MIRROR_PERM = np.array([5, 6, 7, 8, 9, 0, 1, 2, 3, 4, 14, 15, 16, 17, 10, 11, 12, 13, 18, 19])
MIRROR_SIGN = np.array([-1, -1, 1, 1, 1, -1, -1, 1, 1, 1, 1, -1, -1, 1, 1, -1, -1, 1, 1, -1], dtype=float)

THIGH = 0.2
"""Hip pitch axis to knee [m]."""
SHANK = 0.2
"""Knee to ankle [m]."""
HIP_Y = 0.07
"""Lateral offset of the hip joints from the root [m]."""
HIP_Z = -0.07
"""Height of the hip roll/pitch centre below the root origin [m]."""
STAND_LEG = 0.385
"""Hip-to-ankle distance of the default, slightly bent stance [m]."""

# Neutral arms: slightly abducted, elbows a little bent.
NEUTRAL_ARMS = {L_SH_ROLL: 0.12, R_SH_ROLL: -0.12, L_ELBOW: -0.3, R_ELBOW: -0.3}


# ----------------------------------------------------------------------------------------------
# Smooth curves. All take times t [s] (n,) and return (n,) arrays.
# ----------------------------------------------------------------------------------------------
def ease(s: np.ndarray) -> np.ndarray:
    """Quintic smoothstep 6 s^5 - 15 s^4 + 10 s^3 on [0, 1] (C2: zero velocity and acceleration at ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def ramp(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """0 before t0, eased to 1 at t1."""
    return ease((t - t0) / max(t1 - t0, 1e-6))


def envelope(t: np.ndarray, t_in: float, t_out: float, rise: float, fall: float | None = None) -> np.ndarray:
    """0 -> 1 over [t_in, t_in + rise], 1 until t_out - fall, back to 0 at t_out."""
    fall = rise if fall is None else fall
    return ramp(t, t_in, t_in + rise) * (1.0 - ramp(t, t_out - fall, t_out))


def bump(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """A smooth bump: sin^2(pi s) on s = (t - t0) / (t1 - t0) in [0, 1], zero outside."""
    s = np.clip((t - t0) / max(t1 - t0, 1e-6), 0.0, 1.0)
    return np.sin(np.pi * s) ** 2


def repeated_bumps(t: np.ndarray, t0: float, t1: float, count: int, duty: float = 1.0) -> np.ndarray:
    """``count`` bumps evenly spread over [t0, t1]; each occupies ``duty`` of its slot."""
    out = np.zeros_like(t)
    slot = (t1 - t0) / max(count, 1)
    for k in range(count):
        a = t0 + k * slot
        out = np.maximum(out, bump(t, a, a + duty * slot))
    return out


def osc(t: np.ndarray, freq: float, phase: float = 0.0) -> np.ndarray:
    """sin(2 pi f t + phase)."""
    return np.sin(2.0 * np.pi * freq * t + phase)


def mirror_joints(q: np.ndarray) -> np.ndarray:
    """The left-right mirror image of joint trajectories (n, 20)."""
    return q[:, MIRROR_PERM] * MIRROR_SIGN


def neutral_pose(n: int) -> np.ndarray:
    q = np.zeros((n, 20))
    for j, v in NEUTRAL_ARMS.items():
        q[:, j] = v
    return q


# ----------------------------------------------------------------------------------------------
# Leg inverse kinematics.
# ----------------------------------------------------------------------------------------------
def leg_ik(foot: np.ndarray, foot_yaw: np.ndarray, tilt: np.ndarray | None = None) -> np.ndarray:
    """Leg joint angles (n, 10) that put each ankle at a target, soles kept level in pitch.

    Args:
        foot: ankle targets relative to the root origin in the heading frame [m], shape (n, 2, 3),
            feet (left, right).
        foot_yaw: foot yaw relative to the torso [rad], shape (n, 2) (the hip yaw angle).
        tilt: torso orientation relative to the heading frame as a rotation vector, shape (n, 3).

    Maths: the target is expressed in the torso frame, then relative to the hip centre; the hip
    yaw turns it, hip roll = atan2(y, -z) takes it into the sagittal plane, where the two-link
    law of cosines gives knee = pi - acos((T^2 + S^2 - d^2) / 2TS), hip pitch = phi - beta with
    phi = atan2(-x, -z'), beta = acos((T^2 + d^2 - S^2) / 2Td); ankle = -(torso pitch + hip + knee).
    """
    n = foot.shape[0]
    q = np.zeros((n, 10))
    pitch = np.zeros(n)
    if tilt is not None:
        q_rel = quat_from_rotvec(tilt)
        inv = q_rel * np.array([1.0, -1.0, -1.0, -1.0])
        from robotmdm.robot.rotations import quat_rotate

        foot = quat_rotate(inv[:, None, :], foot)
        # Torso pitch about y (positive leans forward with the +y axis convention).
        pitch = tilt[:, 1]
    for side, sign in ((0, 1.0), (1, -1.0)):
        rel = foot[:, side] - np.array([0.0, sign * HIP_Y, HIP_Z])
        yaw = foot_yaw[:, side]
        x = np.cos(yaw) * rel[:, 0] + np.sin(yaw) * rel[:, 1]
        y = -np.sin(yaw) * rel[:, 0] + np.cos(yaw) * rel[:, 1]
        z = rel[:, 2]
        roll = np.arctan2(y, -z)
        zp = -np.sqrt(y * y + z * z)
        d = np.clip(np.sqrt(x * x + zp * zp), 0.08, THIGH + SHANK - 1e-3)
        knee = np.pi - np.arccos(np.clip((THIGH**2 + SHANK**2 - d * d) / (2 * THIGH * SHANK), -1, 1))
        phi = np.arctan2(-x, -zp)
        beta = np.arccos(np.clip((THIGH**2 + d * d - SHANK**2) / (2 * THIGH * d), -1, 1))
        hip = phi - beta
        q[:, 5 * side + 0] = yaw
        q[:, 5 * side + 1] = roll
        q[:, 5 * side + 2] = hip
        q[:, 5 * side + 3] = knee
        q[:, 5 * side + 4] = -(pitch + hip + knee)
    return q


def standing_feet(n: int, leg: float | np.ndarray = STAND_LEG, width: float = HIP_Y) -> np.ndarray:
    """Ankle targets (n, 2, 3) for both feet under the hips, hip-to-ankle distance ``leg``."""
    feet = np.zeros((n, 2, 3))
    feet[:, 0, 1] = width
    feet[:, 1, 1] = -width
    feet[:, :, 2] = (HIP_Z - np.broadcast_to(leg, (n,)))[:, None]
    return feet


# ----------------------------------------------------------------------------------------------
# Family interface.
# ----------------------------------------------------------------------------------------------
@dataclass
class Spec:
    """What a family generates for one clip, before the root is solved."""

    joint_pos: np.ndarray
    """Joint angles [rad], shape (n, 20)."""
    templates: list[str]
    """Unused (kept for compatibility): captions come from ``Family.templates``."""
    params: dict[str, Any]
    """The sampled parameters (JSON-able)."""
    stance: np.ndarray | None = None
    """Foot that carries the body per frame: 0 left, 1 right, -1 airborne; shape (n,), int."""
    tilt: np.ndarray | None = None
    """Torso orientation relative to the heading frame, rotation vector [rad], shape (n, 3)."""
    extra_yaw: np.ndarray | None = None
    """Root yaw added on top of the stance-foot heading (the feet pivot with it) [rad], shape (n,)."""
    flight_height: np.ndarray | None = None
    """Extra root height during flight [m], shape (n,)."""
    words: dict[str, Any] = field(default_factory=dict)
    """Slot fillers for the caption templates: a string or a list of alternatives, e.g. {"side": "left"}."""
    defects: list[str] = field(default_factory=list)
    """Defects this variant injects (see ``defects.py``)."""
    variant: str = "default"


@dataclass(frozen=True)
class Family:
    """A motion family: a name, a kind and a generator ``generate(rng, t, defective) -> Spec``."""

    name: str
    kind: str
    """'locomotion', 'gesture' or 'whole_body'."""
    generate: Callable[[np.random.Generator, np.ndarray, bool], Spec]
    templates: dict[str, list[str]]
    """Caption templates per variant (3-10 each, see :func:`expand`): feasible and infeasible variants share them."""
    can_be_defective: bool = False
    """Whether the family has infeasible variants under the same captions."""
    min_duration: float = 2.0
    max_duration: float = 10.0


FAMILIES: dict[str, Family] = {}


def register(family: Family) -> Family:
    if family.name in FAMILIES:
        raise ValueError(f"duplicate motion family {family.name!r}")
    for variant, temps in family.templates.items():
        if not 3 <= len(temps) <= 10:
            raise ValueError(f"family {family.name}/{variant}: needs 3-10 caption templates")
    FAMILIES[family.name] = family
    return family


def pick(rng: np.random.Generator, options):
    """One element of a sequence, drawn with ``rng``."""
    return options[int(rng.integers(len(options)))]


# ----------------------------------------------------------------------------------------------
# Captions.
#
# A template is a short sentence with slots in braces, expanded innermost first:
#   {key}      a slot filler from the clip's words: a string, or a list of alternatives (one drawn);
#   {a|b|}     inline alternatives, one drawn (an empty one makes the phrase optional).
# Every caption also draws a subject with matching possessive and reflexive pronouns
# ({subj}, {poss}, {refl}; all third person singular, so verbs always take -s).
# Grounded slots (speed, side, counts, angles, duration) come from the clip's parameters; families
# with infeasible variants only ground words in parameters drawn the same way in both variants, so
# the caption distribution never reveals a defect.
# ----------------------------------------------------------------------------------------------
SUBJECTS = (
    ("a person", "their", "themselves"),
    ("the person", "their", "themselves"),
    ("someone", "their", "themselves"),
    ("a man", "his", "himself"),
    ("the man", "his", "himself"),
    ("a woman", "her", "herself"),
    ("the woman", "her", "herself"),
    ("a figure", "its", "itself"),
    ("the figure", "its", "itself"),
    ("a character", "its", "itself"),
    ("the character", "its", "itself"),
    ("a robot", "its", "itself"),
    ("the robot", "its", "itself"),
    ("a humanoid", "its", "itself"),
    ("a small robot", "its", "itself"),
)
"""(subject, possessive, reflexive) triples."""

_ONES = "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen fifteen sixteen \
seventeen eighteen nineteen".split()
_TENS = "twenty thirty forty fifty sixty seventy eighty ninety".split()


def number_word(k: int) -> str:
    """English number word for 0 <= k < 100 (digits beyond)."""
    k = int(k)
    if k < 20:
        return _ONES[max(k, 0)]
    if k < 100:
        return _TENS[k // 10 - 2] + ("" if k % 10 == 0 else "-" + _ONES[k % 10])
    return str(k)


def times_words(k: int) -> list[str]:
    """Alternatives for "k times": once, twice, three times, ... (and vaguer forms for k > 3)."""
    k = int(k)
    if k <= 1:
        return ["once", "one time", "a single time"]
    if k == 2:
        return ["twice", "two times"]
    out = [f"{number_word(k)} times"]
    out += ["a few times", f"about {number_word(k)} times"] if k <= 5 else ["many times", "over and over"]
    return out


def count_words(k: int, noun: str, plural: str | None = None) -> list[str]:
    """Alternatives for "k nouns": "one squat", "three squats", "a few squats"."""
    k = int(k)
    plural = plural or noun + "s"
    if k <= 1:
        return [f"one {noun}", f"a single {noun}"]
    out = [f"{number_word(k)} {plural}"]
    if k == 2:
        out.append(f"a couple of {plural}")
    elif k <= 5:
        out.append(f"a few {plural}")
    else:
        out += [f"many {plural}", f"about {number_word(k)} {plural}"]
    return out


SPEED_ADVERBS = {
    "slow": ["slowly", "at a slow pace", "leisurely", "unhurriedly", "at an easy pace", "gently"],
    "normal": ["steadily", "at a normal pace", "at a steady pace", "at an even pace", "at a moderate pace"],
    "fast": ["quickly", "briskly", "at a fast pace", "at a brisk pace", "hurriedly", "swiftly"],
}
"""Adverbs per speed bin; the bins share no word (tests rely on it)."""
SPEED_ADJECTIVES = {
    "slow": ["slow", "careful", "unhurried", "leisurely"],
    "normal": ["steady", "regular", "even", "measured"],
    "fast": ["quick", "brisk", "fast", "hurried"],
}


def speed_words(level: str) -> dict[str, list[str]]:
    """Slots for a speed bin 'slow' / 'normal' / 'fast': {speed} adverb, {adj} adjective, {pace} noun phrase."""
    pace = {"slow": "a slow pace", "normal": "a normal pace", "fast": "a fast pace"}[level]
    return {"speed": SPEED_ADVERBS[level], "adj": SPEED_ADJECTIVES[level], "pace": [pace], "level": [level]}


def tempo_level(value: float, lo: float, hi: float, inverse: bool = False) -> str:
    """Speed bin of a parameter drawn in [lo, hi] (tertiles); ``inverse`` for periods (longer = slower)."""
    s = (value - lo) / max(hi - lo, 1e-9)
    s = 1.0 - s if inverse else s
    return "slow" if s < 1 / 3 else ("normal" if s < 2 / 3 else "fast")


def side_words(side: str) -> dict[str, str]:
    """{side} and {other} ('left' / 'right')."""
    other = "right" if side == "left" else "left"
    return {"side": side, "other": other}


def duration_words(duration: float) -> dict[str, list[str]]:
    """{dur}: how long the clip lasts [s], e.g. "briefly", "for about six seconds"."""
    secs = number_word(int(round(duration)))
    about = [f"for about {secs} seconds", f"for {secs} seconds or so", f"for roughly {secs} seconds"]
    if duration < 4.0:
        vague = ["briefly", "for a moment", "for a short moment", "for a couple of seconds"]
    elif duration < 7.0:
        vague = ["for a few seconds", "for a while", "for several seconds"]
    else:
        vague = ["for a long time", "for a long while", "for many seconds"]
    return {"dur": vague + about, "secs": [secs]}


def turn_words(angle: float) -> list[str]:
    """Alternatives for a total turn of ``angle`` [rad] (>= 0): "a quarter turn", "about 180 degrees"."""
    deg = float(np.degrees(angle))
    near = int(round(deg / 45.0)) * 45
    out = [f"about {near} degrees"] if near > 0 else []
    if deg < 60:
        out += ["a little", "slightly", "a bit"]
    elif deg < 135:
        out += ["a quarter turn", "about a quarter of a turn"]
    elif deg < 225:
        out += ["half a turn", "halfway around"]
    elif deg < 315:
        out += ["three quarters of a turn", "most of the way around"]
    elif deg < 500:
        out += ["a full turn", "all the way around", "one full circle"]
    else:
        out += ["more than a full turn", "around more than once"]
    return out


_SLOT = re.compile(r"\{([^{}]*)\}")


def expand(rng: np.random.Generator, template: str, words: dict[str, Any]) -> str:
    """Fill a template's slots (innermost first) and tidy the spaces."""
    text = template
    for _ in range(64):
        m = _SLOT.search(text)
        if m is None:
            break
        body = m.group(1)
        if "|" in body:
            fill = pick(rng, body.split("|"))
        else:
            value = words[body]
            fill = value if isinstance(value, str) else pick(rng, list(value))
        text = text[: m.start()] + fill + text[m.end() :]
    text = re.sub(r"\s+", " ", text).strip()
    return re.sub(r" ([,.])", r"\1", text).strip(" ,")


def render_captions(rng: np.random.Generator, templates: list[str], words: dict[str, Any]) -> list[str]:
    """3 to 5 distinct captions from distinct templates, in random order, each with its own subject."""
    k = int(rng.integers(3, min(5, len(templates)) + 1))
    out: list[str] = []
    for i in rng.permutation(len(templates)):
        for _ in range(4):  # a repeated sentence draws again
            subj, poss, refl = SUBJECTS[int(rng.integers(len(SUBJECTS)))]
            text = expand(rng, templates[i], {"subj": subj, "poss": poss, "refl": refl} | dict(words))
            if text not in out:
                out.append(text)
                break
        if len(out) == k:
            break
    return out


# ----------------------------------------------------------------------------------------------
# Root solver.
# ----------------------------------------------------------------------------------------------
@dataclass
class Solved:
    """A finished clip: features plus what the tests need to check it."""

    features: np.ndarray
    """(n, 47) float32."""
    stance: np.ndarray
    """(n,) int, as in :class:`Spec`."""
    states: MotionStates


def finalize(robot: RobotDescription, spec: Spec, fps: float = MOTION_FPS) -> Solved:
    """Solve the root trajectory of a spec and encode it as features.

    Within a stance segment with foot s (world heading Psi_s, world position P_s, both fixed):
        psi(t) = Psi_s - phi_s(t) + extra(t),    xy(t) = P_s - R_z(psi(t)) r_s(t),
    where r_s, phi_s are the foot's position and heading relative to the root (FK with the root
    at the origin, heading 0). Airborne segments keep the take-off velocity and yaw rate.
    Height: z(t) = -min_shapes z(t) + flight(t), so the lowest point touches the ground.
    """
    q = spec.joint_pos
    n = q.shape[0]
    tilt = spec.tilt if spec.tilt is not None else np.zeros((n, 3))
    stance = spec.stance if spec.stance is not None else np.zeros(n, dtype=np.int64)
    extra = spec.extra_yaw if spec.extra_yaw is not None else np.zeros(n)
    q_rel = quat_from_rotvec(tilt)
    body_pos, body_quat = forward_kinematics(robot, np.zeros((n, 3)), q_rel, q)
    sp, sq = shape_frames(robot, body_pos, body_quat)
    z = -lowest_point(robot, sp, sq)
    if spec.flight_height is not None:
        z = z + spec.flight_height
    feet = robot.foot_bodies
    r = body_pos[:, feet, :2]  # (n, 2, 2)
    phi = np.unwrap(yaw_from_quat(body_quat[:, feet]), axis=0)  # (n, 2)

    psi = np.zeros(n)
    xy = np.zeros((n, 2))
    starts = np.flatnonzero(np.r_[True, stance[1:] != stance[:-1]])
    ends = np.r_[starts[1:], n]
    for a, b in zip(starts, ends):
        s = int(stance[a])
        # The segment starts where the previous one left the root at frame a (a - 1 if a is new).
        if a > 0:
            prev_psi, prev_xy = psi[a - 1], xy[a - 1]
            if int(stance[a - 1]) >= 0:
                s_prev = int(stance[a - 1])
                # Continue the previous segment's law one frame to get the root at frame a.
                Psi_p = psi[a - 1] + phi[a - 1, s_prev] - extra[a - 1]
                prev_psi = Psi_p - phi[a, s_prev] + extra[a]
                P_p = xy[a - 1] + rotate_z(r[a - 1, s_prev], psi[a - 1])
                prev_xy = P_p - rotate_z(r[a, s_prev], prev_psi)
            else:
                rate = psi[a - 1] - psi[a - 2] if a > 1 else 0.0
                vel = xy[a - 1] - xy[a - 2] if a > 1 else np.zeros(2)
                prev_psi, prev_xy = psi[a - 1] + rate, xy[a - 1] + vel
        else:
            prev_psi, prev_xy = 0.0, np.zeros(2)
        if s < 0:  # airborne: constant velocity and yaw rate from take-off
            rate = (psi[a - 1] - psi[a - 2]) if a > 1 else 0.0
            vel = (xy[a - 1] - xy[a - 2]) if a > 1 else np.zeros(2)
            k = np.arange(b - a)
            psi[a:b] = prev_psi + rate * k
            xy[a:b] = prev_xy + vel * k[:, None]
            continue
        Psi = prev_psi + phi[a, s] - extra[a]
        P = prev_xy + rotate_z(r[a, s], prev_psi)
        psi[a:b] = Psi - phi[a:b, s] + extra[a:b]
        xy[a:b] = P - rotate_z(r[a:b, s], psi[a:b])

    root_pos = np.concatenate([xy, z[:, None]], axis=1)
    root_quat = quat_mul(quat_from_yaw(psi), q_rel)
    states = MotionStates(
        root_pos=root_pos, root_quat=root_quat, joint_pos=q, joint_vel=joint_velocities(q, fps), fps=fps
    )
    return Solved(features=features_from_states(states), stance=stance, states=states)


def keyframes(t: np.ndarray, times, values) -> np.ndarray:
    """Piecewise eased interpolation through keys: ``values[i]`` at ``times[i]``, held outside.

    Args:
        times: increasing key times [s], length k; values: shape (k,) or (k, d).
    Returns shape (n,) or (n, d).
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float)
    idx = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    t0, t1 = times[idx], times[idx + 1]
    s = ease((t - t0) / np.maximum(t1 - t0, 1e-6))
    if values.ndim == 1:
        return values[idx] + (values[idx + 1] - values[idx]) * s
    return values[idx] + (values[idx + 1] - values[idx]) * s[:, None]


def standing(t: np.ndarray, rng: np.random.Generator, leg: float | None = None) -> np.ndarray:
    """A neutral standing pose (n, 20) with a gentle, random breathing sway of the knees and arms."""
    n = t.shape[0]
    leg = float(rng.uniform(0.375, 0.392)) if leg is None else leg
    bob = 0.004 * osc(t, float(rng.uniform(0.15, 0.3)), float(rng.uniform(0, 6.3)))
    q = neutral_pose(n)
    q[:, :10] = leg_ik(standing_feet(n, leg + bob), np.zeros((n, 2)))
    return q
