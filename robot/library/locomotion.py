"""Locomotion families: a stepping gait with planted stance feet (walks, side steps, turns, marches).

The gait alternates single-support steps. Each foot's offset from its neutral place, in the
heading frame, is a vector (x, y, yaw). At step boundary k the foot that ends its stance sits at
-A_k / 2 and the foot that lands at +A_k / 2, where A_k is the per-step displacement (ramped up
from and down to 0 at the start and end). Within step k the stance foot moves linearly from
+A_{k-1}/2 to -A_k/2 (so the root advances A per step once ``finalize`` pins the stance foot in
the world), and the swing foot moves with an eased profile from -A_{k-1}/2 to +A_k/2, lifted by
h sin^2(pi s).
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.library.base import (
    HIP_Y,
    HIP_Z,
    L_SH_PITCH,
    R_SH_PITCH,
    STAND_LEG,
    Family,
    Spec,
    count_words,
    ease,
    leg_ik,
    neutral_pose,
    number_word,
    pick,
    ramp,
    register,
    side_words,
    speed_words,
    tempo_level,
    times_words,
    turn_words,
)

SPEEDS = {
    # level: (step time [s], stride per step [m])
    "slow": ((0.55, 0.65), (0.05, 0.08)),
    "normal": ((0.45, 0.55), (0.08, 0.11)),
    "fast": ((0.36, 0.44), (0.11, 0.14)),
}


def gait(
    t: np.ndarray,
    step: np.ndarray,
    step_time: float,
    height: float,
    leg: float = STAND_LEG,
    width: float = HIP_Y,
    lead: int = 0,
    arm_swing: float = 2.0,
    pre: float = 0.4,
    post: float = 0.4,
    drop: float = 0.0,
    sway: float = 0.02,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles (n, 20), stance foot (n,) and foot heights (n, 2) of a stepping gait.

    Args:
        step: displacement per step (x [m], y [m], yaw [rad]) of the body, shape (3,).
        step_time: duration of one step [s]; height: swing foot lift [m].
        leg: hip-to-ankle distance in stance [m]; width: lateral foot offset from the root [m].
        lead: first swing foot (0 left, 1 right); arm_swing: shoulder pitch per metre of foot offset.
        drop: extra foot slam: a fraction of the swing spent coming down (stomping), 0..0.6.
        sway: lateral weight shift over the stance foot at mid-step [m] (both feet move by
            -sway * sin(pi s) towards the other side, so the pelvis moves over the stance foot).
    """
    n = t.shape[0]
    duration = t[-1] + (t[1] - t[0] if n > 1 else 0.0)
    n_steps = max(int((duration - pre - post) / step_time), 0)
    ks = np.arange(n_steps + 1)
    # Per-boundary amplitudes: 0 at both ends, eased in over the first two steps.
    gain = np.clip(np.minimum(ks, n_steps - ks) / 1.5, 0.0, 1.0)
    amps = gain[:, None] * np.asarray(step, dtype=float)[None, :]
    offs = np.zeros((n, 2, 3))  # per-foot offset (x, y, yaw)
    lift = np.zeros((n, 2))
    shift = np.zeros(n)
    stance = np.zeros(n, dtype=np.int64)
    stance[:] = 1 - lead  # before the first step the non-lead foot carries the body
    k_of_t = np.floor((t - pre) / step_time).astype(int)
    s_of_t = (t - pre) / step_time - k_of_t
    for k in range(n_steps):
        m = k_of_t == k
        if not m.any():
            continue
        swing = lead if k % 2 == 0 else 1 - lead
        st = 1 - swing
        s = s_of_t[m]
        a0, a1 = amps[k], amps[k + 1]
        offs[m, st] = a0 / 2 + (-a1 / 2 - a0 / 2) * s[:, None]
        if drop > 0:  # stomp: rise slowly, come down fast
            up = np.clip(s / (1.0 - drop), 0.0, 1.0)
            lift[m, swing] = height * np.where(s < 1.0 - drop, np.sin(0.5 * np.pi * up) ** 2, 1.0)
            down = np.clip((s - (1.0 - drop)) / drop, 0.0, 1.0)
            lift[m, swing] *= 1.0 - ease(down)
            es = ease(np.clip(s / (1.0 - drop), 0.0, 1.0))
        else:
            lift[m, swing] = height * np.sin(np.pi * s) ** 2
            es = ease(s)
        offs[m, swing] = -a0 / 2 + (a1 / 2 + a0 / 2) * es[:, None]
        stance[m] = st
        shift[m] = (1.0 if st == 0 else -1.0) * sway * np.sin(np.pi * s) * min(1.0, k + 1, n_steps - k)
    after = k_of_t >= n_steps
    stance[after] = 1 - (lead if (n_steps - 1) % 2 == 0 else 1 - lead) if n_steps > 0 else 1 - lead

    feet = np.zeros((n, 2, 3))
    feet[:, 0, 1] = width
    feet[:, 1, 1] = -width
    feet[:, :, 0] = offs[:, :, 0]
    feet[:, :, 1] += offs[:, :, 1] - shift[:, None]
    feet[:, :, 2] = HIP_Z - leg + lift
    q = neutral_pose(n)
    q[:, :10] = leg_ik(feet, offs[:, :, 2])
    # Arms swing against the opposite leg (a forward arm is a negative shoulder pitch).
    q[:, L_SH_PITCH] = -arm_swing * offs[:, 1, 0]
    q[:, R_SH_PITCH] = -arm_swing * offs[:, 0, 0]
    return q, stance, lift


WALK_VERBS = {
    "slow": ["strolls", "ambles", "walks slowly", "walks leisurely"],
    "normal": ["walks", "walks steadily", "walks along"],
    "fast": ["walks briskly", "hurries", "strides quickly", "walks quickly"],
}


def _n_steps(t: np.ndarray, step_time: float, pre: float = 0.4, post: float = 0.4) -> int:
    """Number of steps :func:`gait` takes in the clip."""
    duration = t[-1] + (t[1] - t[0] if t.shape[0] > 1 else 0.0)
    return max(int((duration - pre - post) / step_time), 0)


def _travel(n_steps: int) -> float:
    """Body displacement of :func:`gait` in units of one full step (sum_k (g_k + g_{k+1}) / 2)."""
    ks = np.arange(n_steps + 1)
    gain = np.clip(np.minimum(ks, n_steps - ks) / 1.5, 0.0, 1.0)
    return float(0.5 * (gain[:-1] + gain[1:]).sum())


def _step_words(n_steps: int, lead: int) -> dict:
    """{nsteps} ("ten steps"), {times} and {lead} (the first swing foot)."""
    return {
        "nsteps": count_words(n_steps, "step"),
        "times": times_words(n_steps),
        "lead": "left" if lead == 0 else "right",
    }


def _distance_words(d: float) -> list[str]:
    if d < 0.5:
        return ["a short distance", "a little way"]
    if d < 1.5:
        return ["about a meter", "a meter or so", "a short way"]
    return ["a few meters", "some distance", f"about {number_word(int(round(d)))} meters"]


def _speed(rng, level):
    (t0, t1), (a0, a1) = SPEEDS[level]
    return float(rng.uniform(t0, t1)), float(rng.uniform(a0, a1))


def _walk(direction: float):
    def generate(rng, t, defective):
        level = pick(rng, ["slow", "normal", "fast"])
        step_time, stride = _speed(rng, level)
        lead = int(rng.integers(2))
        height = float(rng.uniform(0.03, 0.06))
        q, stance, _ = gait(t, np.array([direction * stride, 0.0, 0.0]), step_time, height, lead=lead)
        tilt = np.zeros((t.shape[0], 3))
        tilt[:, 1] = 0.08 * direction * stride / 0.14 * ramp(t, 0.3, 1.0)  # lean into the walk
        q[:, :10] = leg_ik(_feet_from(q), q[:, [0, 5]], tilt)
        n_steps = _n_steps(t, step_time)
        dist = stride * _travel(n_steps)
        words = speed_words(level) | _step_words(n_steps, lead)
        words |= {"walkverb": WALK_VERBS[level], "dist": _distance_words(dist)}
        words["dir"] = ["forward", "forwards", "ahead"] if direction > 0 else ["backward", "backwards", "in reverse"]
        params = {"speed": level, "step_time": step_time, "stride": stride, "lead": lead, "distance": dist}
        return Spec(q, [], params, stance, tilt, words=words)

    return generate


def _feet_from(q: np.ndarray) -> np.ndarray:
    """Ankle positions (n, 2, 3) in the root frame implied by leg angles (sagittal chain)."""
    from robotmdm.robot.library.base import SHANK, THIGH

    n = q.shape[0]
    feet = np.zeros((n, 2, 3))
    for side, sign in ((0, 1.0), (1, -1.0)):
        yaw, roll, hip, knee = (q[:, 5 * side + i] for i in range(4))
        x = -THIGH * np.sin(hip) - SHANK * np.sin(hip + knee)
        zp = -THIGH * np.cos(hip) - SHANK * np.cos(hip + knee)
        y = -zp * np.sin(roll)
        z = zp * np.cos(roll)
        feet[:, side, 0] = np.cos(yaw) * x - np.sin(yaw) * y
        feet[:, side, 1] = np.sin(yaw) * x + np.cos(yaw) * y + sign * HIP_Y
        feet[:, side, 2] = z + HIP_Z
    return feet


register(
    Family(
        "walk_forward",
        "locomotion",
        _walk(1.0),
        {
            "default": [
                "{subj} walks {dir} {speed}{| and then stops| before coming to a stop}",
                "{subj} walks straight ahead at {pace}{| {dur}}",
                "{subj} takes {nsteps} {dir} {speed}",
                "{subj} is walking {dir} {speed} {dur}",
                "{subj} {walkverb} {dir}, starting with the {lead} foot",
                "{subj} {walkverb} {dir} {dist}{|, swinging {poss} arms}",
                "walking {dir} {speed}{| for {nsteps}}",
                "with {adj} steps, {subj} walks {dir} {dist}{| and stops}",
            ]
        },
        min_duration=2.5,
    )
)
register(
    Family(
        "walk_backward",
        "locomotion",
        _walk(-1.0),
        {
            "default": [
                "{subj} walks {dir} {speed}{| and then stops| before coming to a stop}",
                "{subj} steps backwards at {pace}{| {dur}}",
                "{subj} retreats with {nsteps}, moving {speed}",
                "{subj} is walking {dir} {speed} {dur}",
                "{subj} {walkverb} {dir}, starting with the {lead} foot",
                "{subj} backs up {dist} {speed}",
                "walking {dir} with {adj} steps{|, arms swinging}",
                "{subj} {walkverb} {dir} {dist}{| and then stands still}",
            ]
        },
        min_duration=2.5,
    )
)


def _side_step(crouch: bool):
    def generate(rng, t, defective):
        side = pick(rng, ["left", "right"])
        sgn = 1.0 if side == "left" else -1.0
        step_time = float(rng.uniform(0.45, 0.65))
        stride = float(rng.uniform(0.04, 0.07))
        leg = float(rng.uniform(0.27, 0.31)) if crouch else float(rng.uniform(0.37, 0.39))
        q, stance, _ = gait(
            t,
            np.array([0.0, sgn * stride, 0.0]),
            step_time,
            float(rng.uniform(0.03, 0.05)),
            leg=leg,
            width=0.095,
            lead=0 if sgn > 0 else 1,
            arm_swing=0.0,
        )
        tilt = None
        if crouch:  # hunch forward, arms in front
            tilt = np.zeros((t.shape[0], 3))
            tilt[:, 1] = float(rng.uniform(0.25, 0.4)) * ramp(t, 0.0, 0.4)
            q[:, :10] = leg_ik(_feet_from(q), q[:, [0, 5]], tilt)
            q[:, [L_SH_PITCH, R_SH_PITCH]] = -0.6
            q[:, [13, 17]] = -1.2
        params = {"side": side, "step_time": step_time, "stride": stride, "leg": leg}
        words = side_words(side) | speed_words(tempo_level(step_time, 0.45, 0.65, inverse=True))
        words |= _step_words(_n_steps(t, step_time), 0 if sgn > 0 else 1)
        words["size"] = ["small", "short", "little"] if stride < 0.05 else (["wide", "big"] if stride > 0.06 else "")
        deep = leg < 0.285
        words["depth"] = ["deep", "very low"] if deep else ["low", "half"]
        words["low"] = ["very low", "deeply"] if deep else ["low", "slightly"]
        return Spec(q, [], params, stance, tilt, words=words)

    return generate


register(
    Family(
        "side_step",
        "locomotion",
        _side_step(False),
        {
            "default": [
                "{subj} side steps to the {side} {speed}",
                "{subj} shuffles sideways towards the {side}{| {dur}}",
                "{subj} steps laterally to {poss} {side} with {size} {adj} steps",
                "{subj} moves to the {side}, taking {nsteps} sideways",
                "{subj} is stepping sideways to the {side} {speed}",
                "sidestepping to the {side} {speed}{| and then stopping}",
                "{subj} takes {size} steps to the {side}, keeping {poss} arms at {poss} sides",
                "facing forward, {subj} shuffles {speed} to the {side}",
                "{subj} steps sideways to the {side} without turning",
                "still facing forward, {subj} moves sideways to the {side}",
            ]
        },
        min_duration=2.5,
    )
)
register(
    Family(
        "crouch_walk_sideways",
        "locomotion",
        _side_step(True),
        {
            "default": [
                "{subj} sneakily crouches while moving laterally to the {side}",
                "{subj} sneaks sideways to the {side} in a {depth} crouch",
                "crouching {low}, {subj} creeps {speed} to the {side}",
                "{subj} moves sideways to the {side} with bent knees, sneaking {speed}",
                "{subj} is creeping to the {side} in a crouch, arms held in front",
                "{subj} hunches over and shuffles to {poss} {side} {dur}",
                "bent {low}, {subj} takes {nsteps} sideways to the {side}",
                "{subj} sneaks {speed} to the {side}, crouched with {poss} hands forward",
                "{subj} crab-walks to the {side} in a crouch",
                "staying low, {subj} moves sideways to the {side}",
            ]
        },
        min_duration=2.5,
    )
)


def _turn(rng, t, defective):
    side = pick(rng, ["left", "right"])
    sgn = 1.0 if side == "left" else -1.0
    step_time = float(rng.uniform(0.45, 0.6))
    per_step = float(rng.uniform(0.25, 0.45))
    q, stance, _ = gait(
        t, np.array([0.0, 0.0, sgn * per_step]), step_time, 0.035, lead=0 if sgn > 0 else 1, arm_swing=0.0
    )
    n_steps = _n_steps(t, step_time)
    total = per_step * _travel(n_steps)
    words = side_words(side) | speed_words(tempo_level(step_time, 0.45, 0.6, inverse=True))
    words |= _step_words(n_steps, 0 if sgn > 0 else 1) | {"turn": turn_words(total)}
    words["rot"] = "counterclockwise" if sgn > 0 else "clockwise"
    params = {"side": side, "yaw_per_step": per_step, "step_time": step_time, "total_yaw": total}
    return Spec(q, [], params, stance, words=words)


register(
    Family(
        "turn_in_place",
        "locomotion",
        _turn,
        {
            "default": [
                "{subj} turns to the {side} on the spot",
                "{subj} turns {turn} to the {side} on the spot",
                "standing in place, {subj} rotates {turn} to the {side}",
                "{subj} turns {side} in place with {nsteps}",
                "{subj} is turning to {poss} {side} {speed}",
                "{subj} pivots {turn} towards the {side} with small steps",
                "turning {turn} to the {side} while stepping in place",
                "{subj} turns {rot} on the spot {speed}",
            ]
        },
        min_duration=2.5,
    )
)


def _circle(rng, t, defective):
    side = pick(rng, ["left", "right"])
    sgn = 1.0 if side == "left" else -1.0
    step_time = float(rng.uniform(0.45, 0.6))
    stride = float(rng.uniform(0.07, 0.11))
    radius = float(rng.uniform(0.4, 1.2))
    q, stance, _ = gait(t, np.array([stride, 0.0, sgn * stride / radius]), step_time, 0.045, lead=0 if sgn > 0 else 1)
    arc = stride / radius * _travel(_n_steps(t, step_time))
    params = {"side": side, "stride": stride, "radius": radius, "step_time": step_time, "arc": arc}
    words = side_words(side) | speed_words(tempo_level(step_time, 0.45, 0.6, inverse=True))
    words["rot"] = "counterclockwise" if sgn > 0 else "clockwise"
    words["size"] = ["small", "tight"] if radius < 0.7 else (["wide", "large", "big"] if radius > 0.95 else "")
    words["arc"] = _arc_words(arc)
    return Spec(q, [], params, stance, words=words)


def _arc_words(angle: float) -> list[str]:
    deg = float(np.degrees(angle))
    if deg < 135:
        return ["a short arc", "a gentle curve", "a curved path"]
    if deg < 225:
        return ["half a circle", "a semicircle"]
    if deg < 315:
        return ["most of a circle", "three quarters of a circle"]
    if deg < 450:
        return ["a full circle", "one complete circle"]
    return ["more than a full circle", "over one full circle"]


register(
    Family(
        "walk_circle",
        "locomotion",
        _circle,
        {
            "default": [
                "{subj} walks in a {size} circle to the {side}",
                "{subj} walks around in a {rot} circle",
                "{subj} circles {rot}, turning {side} while walking",
                "{subj} walks along {arc}, bending to the {side}",
                "{subj} follows a {size} curved path to the {side} {speed}",
                "{subj} is walking {rot} along {arc}",
                "walking {speed} in a {size} {rot} loop",
                "{subj} walks {rot}, tracing {arc} to {poss} {side}",
            ]
        },
        min_duration=4.0,
    )
)


def _march(stomp: bool):
    def generate(rng, t, defective):
        step_time = float(rng.uniform(0.45, 0.7))
        if defective and not stomp:
            height = float(rng.uniform(0.26, 0.32))  # knees past their range
            defects = ["joint_limit"]
        else:
            height = float(rng.uniform(0.06, 0.14))
            defects = []
        q, stance, _ = gait(
            t,
            np.zeros(3),
            step_time,
            height,
            lead=(lead := int(rng.integers(2))),
            arm_swing=0.0,
            drop=0.35 if stomp else 0.0,
            sway=0.05,
        )
        # Arms pump with the knees.
        lift = q[:, 3] - q[:, 8]
        q[:, L_SH_PITCH] = 0.25 * lift
        q[:, R_SH_PITCH] = -0.25 * lift
        # Captions: only the step time, the lead foot and the count (drawn alike in both variants).
        n_steps = _n_steps(t, step_time)
        words = speed_words(tempo_level(step_time, 0.45, 0.7, inverse=True)) | _step_words(n_steps, lead)
        if stomp:
            words["lift"] = (
                ["a little", "slightly"] if height < 0.09 else (["high", "well up"] if height > 0.11 else "")
            )
        params = {"step_time": step_time, "height": height, "lead": lead}
        return Spec(q, [], params, stance, defects=defects, words=words)

    return generate


register(
    Family(
        "march_in_place",
        "locomotion",
        _march(False),
        {
            "default": [
                "{subj} marches in place{| {speed}}",
                "{subj} marches on the spot lifting {poss} knees",
                "{subj} lifts {poss} knees up and down {speed} without moving",
                "{subj} is marching in place with high knees",
                "{subj} marches {speed} on the spot, starting with the {lead} leg",
                "{subj} takes {nsteps} in place, pumping {poss} arms",
                "marching on the spot {dur}",
                "{subj} raises {poss} knees one after the other at {pace}",
                "{subj} does high knees on the spot{| {dur}}",
                "{subj} steps in place, lifting {poss} knees high",
            ]
        },
        can_be_defective=True,
    )
)
register(
    Family(
        "stomp",
        "locomotion",
        _march(True),
        {
            "default": [
                "{subj} stomps {poss} feet{| {speed}}",
                "{subj} angrily stamps {poss} feet on the ground",
                "{subj} stomps in place {dur}",
                "{subj} stamps the ground hard, one foot after the other",
                "{subj} stamps {poss} feet {times}, starting with the {lead} foot",
                "{subj} is stomping {speed} on the spot, lifting {poss} feet {lift}",
                "stomping {poss} feet {speed}",
                "{subj} throws a tantrum, stamping {poss} feet {times}",
            ]
        },
    )
)


def _spin(rng, t, defective):
    side = pick(rng, ["left", "right"])
    sgn = 1.0 if side == "left" else -1.0
    n = t.shape[0]
    if defective:
        # A pirouette far beyond the actuators: the whole body pivots on its feet.
        q = neutral_pose(n)
        q[:, :10] = leg_ik(_feet_stand(n), np.zeros((n, 2)))
        turns = float(rng.uniform(1.0, 2.0))
        t0 = float(rng.uniform(0.3, max(0.4, t[-1] - 1.5)))
        t_spin = float(rng.uniform(0.4, 0.8)) * turns
        extra = sgn * 2.0 * np.pi * turns * ease((t - t0) / t_spin)
        params = {"side": side, "turns": turns, "spin_time": t_spin}
        return Spec(
            q,
            [],
            params,
            np.zeros(n, dtype=np.int64),
            extra_yaw=extra,
            words=_spin_words(side),
            defects=["too_fast_spin"],
            variant="pirouette",
        )
    step_time = float(rng.uniform(0.4, 0.5))
    per_step = float(rng.uniform(0.4, 0.5))
    q, stance, _ = gait(
        t, np.array([0.0, 0.0, sgn * per_step]), step_time, 0.04, lead=0 if sgn > 0 else 1, arm_swing=0.0
    )
    q[:, [11, 15]] = np.array([0.5, -0.5]) * ramp(t, 0.0, 0.5)[:, None]  # arms out
    return Spec(q, [], {"side": side, "yaw_per_step": per_step}, stance, words=_spin_words(side))


def _spin_words(side: str) -> dict:
    """Captions of both spin variants: only the side (and the clip duration)."""
    return side_words(side) | {"rot": "counterclockwise" if side == "left" else "clockwise"}


def _feet_stand(n):
    from robotmdm.robot.library.base import standing_feet

    return standing_feet(n)


register(
    Family(
        "spin",
        "locomotion",
        _spin,
        {
            "default": [
                "{subj} spins around to the {side}",
                "{subj} spins around, turning {side}",
                "{subj} twirls around on the spot{| {dur}}",
                "{subj} does a spin towards the {side}",
                "{subj} stands and spins {rot}{| on the spot}",
                "{subj} is spinning to {poss} {side}",
                "spinning around {rot}{| in place}",
                "{subj} pirouettes to the {side}",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)
