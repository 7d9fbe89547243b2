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
    ease,
    leg_ik,
    neutral_pose,
    pick,
    ramp,
    register,
    side_words,
    speed_words,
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
        words = speed_words(level)
        return Spec(q, [], {"speed": level, "step_time": step_time, "stride": stride}, stance, tilt, words=words)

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
                "a person walks forward {speed}",
                "someone walks straight ahead at {pace}",
                "the character takes a few {adj} steps forward",
                "a person is walking forwards {speed}",
                "walking ahead {speed}",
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
                "a person walks backward {speed}",
                "someone steps backwards at {pace}",
                "the character retreats with {adj} steps back",
                "a person is walking in reverse {speed}",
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
        return Spec(q, [], params, stance, tilt, words=side_words(side))

    return generate


register(
    Family(
        "side_step",
        "locomotion",
        _side_step(False),
        {
            "default": [
                "a person side steps to the {side}",
                "someone shuffles sideways towards the {side}",
                "the character steps laterally to its {side}",
                "a person moves to the {side} with side steps",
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
                "a person sneakily crouches while moving laterally to the {side}",
                "someone sneaks sideways to the {side} in a crouch",
                "crouching low, a person creeps to the {side}",
                "the character moves sideways to the {side} with bent knees, sneaking",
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
    return Spec(q, [], {"side": side, "yaw_per_step": per_step}, stance, words=side_words(side))


register(
    Family(
        "turn_in_place",
        "locomotion",
        _turn,
        {
            "default": [
                "a person turns to the {side} on the spot",
                "someone turns around towards their {side}",
                "standing in place, a person rotates to the {side}",
                "the character turns {side} in place with small steps",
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
    params = {"side": side, "stride": stride, "radius": radius}
    words = side_words(side) | {"dir": "counterclockwise" if sgn > 0 else "clockwise"}
    return Spec(q, [], params, stance, words=words)


register(
    Family(
        "walk_circle",
        "locomotion",
        _circle,
        {
            "default": [
                "a person walks in a circle to the {side}",
                "someone walks around in a {dir} circle",
                "the character circles {dir}, turning {side} as it walks",
                "a person walks along a curved path bending to the {side}",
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
            lead=int(rng.integers(2)),
            arm_swing=0.0,
            drop=0.35 if stomp else 0.0,
            sway=0.05,
        )
        # Arms pump with the knees.
        lift = q[:, 3] - q[:, 8]
        q[:, L_SH_PITCH] = 0.25 * lift
        q[:, R_SH_PITCH] = -0.25 * lift
        return Spec(q, [], {"step_time": step_time, "height": height}, stance, defects=defects)

    return generate


register(
    Family(
        "march_in_place",
        "locomotion",
        _march(False),
        {
            "default": [
                "a person marches in place",
                "someone marches on the spot lifting their knees",
                "the character stomps its knees up and down without moving",
                "a person is marching in place with high knees",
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
                "a person stomps their feet",
                "someone angrily stamps their feet on the ground",
                "the character stomps in place",
                "a person stamps the ground hard, one foot after the other",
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
            words=side_words(side),
            defects=["too_fast_spin"],
            variant="pirouette",
        )
    step_time = float(rng.uniform(0.4, 0.5))
    per_step = float(rng.uniform(0.4, 0.5))
    q, stance, _ = gait(
        t, np.array([0.0, 0.0, sgn * per_step]), step_time, 0.04, lead=0 if sgn > 0 else 1, arm_swing=0.0
    )
    q[:, [11, 15]] = np.array([0.5, -0.5]) * ramp(t, 0.0, 0.5)[:, None]  # arms out
    return Spec(q, [], {"side": side, "yaw_per_step": per_step}, stance, words=side_words(side))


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
                "a person spins around to the {side}",
                "someone spins in a full circle turning {side}",
                "the character twirls around on the spot",
                "a person does a spin towards the {side}",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)
