"""Whole-body families: kicks, squats, sitting, bows, leans, one-leg balance, jumps, dancing.

Leg poses come from ``leg_ik`` with ankle targets in the heading frame, so the feet stay where
they are put while the torso tilts. Infeasible variants share the captions: kicks too high or too
fast, sitting on a chair that is not there, leaning past balance, jumps beyond the actuators.
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.library.base import (
    HIP_Z,
    L_ELBOW,
    L_SH_PITCH,
    L_SH_ROLL,
    R_ELBOW,
    R_SH_PITCH,
    R_SH_ROLL,
    STAND_LEG,
    Family,
    Spec,
    bump,
    count_words,
    envelope,
    keyframes,
    leg_ik,
    mirror_joints,
    neutral_pose,
    osc,
    pick,
    register,
    side_words,
    speed_words,
    standing_feet,
    tempo_level,
    times_words,
)

G = 9.81


def _window(rng, t):
    return float(rng.uniform(0.2, 0.5)), t[-1] - float(rng.uniform(0.2, 0.5))


def _kick(rng, t, defective):
    """Right-leg kick (mirrored for the left): chamber, extend, retract; the left foot stands."""
    side = pick(rng, ["left", "right"])
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    # Weight shift over the standing (left) foot first: both feet move +y relative to the root.
    shift = keyframes(t, [0, t_in, t_in + 0.6, t_out - 0.6, t_out], [0, 0, 1, 1, 0])
    feet = standing_feet(n, STAND_LEG - 0.01)
    feet[:, :, 1] += (0.055 * shift)[:, None]
    q = neutral_pose(n)
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)))
    height = float(rng.uniform(0.8, 1.3))
    dur = float(rng.uniform(0.7, 1.0))
    defects = []
    if defective:
        if rng.random() < 0.5:
            height, defects = float(rng.uniform(2.2, 2.6)), ["joint_limit"]
        else:
            # A snap kick in a tenth of a second: about 50x the clean peak acceleration.
            height, dur, defects = float(rng.uniform(1.2, 1.45)), float(rng.uniform(0.1, 0.13)), ["too_fast"]
    count = max(1, int((t_out - t_in - 1.4) / (dur + 0.5)))
    kick = np.zeros(n)
    chamber = np.zeros(n)
    a = t_in + 0.7
    for _ in range(count):
        kick = np.maximum(kick, bump(t, a, a + dur))
        chamber = np.maximum(chamber, bump(t, a - 0.15, a + 0.35 * dur) * (1 - bump(t, a, a + dur)))
        a += dur + 0.5
    lift = keyframes(t, [0, t_in + 0.5, t_in + 0.7, t_out - 0.7, t_out - 0.5], [0, 0, 1, 1, 0])
    q[:, 7] += -height * kick - 0.4 * lift
    q[:, 8] = np.maximum(q[:, 8], 0.0) + 0.8 * lift + 0.8 * chamber
    q[:, 9] += 0.2 * lift
    q[:, [L_SH_ROLL, R_SH_ROLL]] = np.array([0.4, -0.4]) * lift[:, None]  # arms out for balance
    stance = np.zeros(n, dtype=np.int64)
    q = mirror_joints(q) if side == "left" else q
    if side == "left":
        stance[:] = 1
    params = {"side": side, "height": height, "duration": dur, "count": count}
    # Captions: the side only (height, speed and count differ between variants).
    words = side_words(side) | {"leg": ["leg", "foot"]}
    return Spec(q, [], params, stance, words=words, defects=defects)


register(
    Family(
        "kick_forward",
        "whole_body",
        _kick,
        {
            "default": [
                "{subj} kicks forward with the {side} {leg}",
                "{subj} does a front kick using {poss} {side} foot",
                "{subj} kicks ahead with {poss} {side} leg{| {dur}}",
                "{subj} kicks the air in front with the {side} foot",
                "{subj} shifts {poss} weight to the {other} foot and kicks with the {side}",
                "standing on the {other} leg, {subj} kicks forward with the {side}",
                "kicking forward with the {side} {leg}, arms out for balance",
                "{subj} is doing front kicks with the {side} leg {dur}",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)


def _squat(rng, t, defective):
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    depth = float(rng.uniform(0.1, 0.17))
    rep = float(rng.uniform(1.6, 2.4))
    count = max(1, int((t_out - t_in) / rep))
    down = np.zeros(n)
    for k in range(count):
        down = np.maximum(down, bump(t, t_in + k * rep, t_in + (k + 1) * rep))
    leg = STAND_LEG - depth * down
    feet = standing_feet(n, leg)
    feet[:, :, 0] = 0.04 * down[:, None]
    tilt = np.zeros((n, 3))
    tilt[:, 1] = 0.35 * down
    q = neutral_pose(n)
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)), tilt)
    q[:, [L_SH_PITCH, R_SH_PITCH]] = (-1.4 * down)[:, None]
    words = {
        "times": times_words(count),
        "reps": count_words(count, "squat"),
        "deep": ["shallow", "half", "small"] if depth < 0.125 else (["deep", "low", "full"] if depth > 0.145 else ""),
        "tempo": speed_words(tempo_level(rep, 1.6, 2.4, inverse=True))["speed"],
    }
    return Spec(q, [], {"depth": depth, "reps": count, "rep_time": rep}, tilt=tilt, words=words)


register(
    Family(
        "squat",
        "whole_body",
        _squat,
        {
            "default": [
                "{subj} does {reps}",
                "{subj} squats down and stands back up {times}",
                "{subj} bends {poss} knees into a {deep} squat and rises",
                "{subj} performs {deep} squats {tempo} with arms forward",
                "{subj} is doing {reps} {tempo}",
                "squatting {times} with {poss} arms stretched forward",
                "{subj} lowers {refl} into a {deep} squat {times}",
                "{subj} does {deep} squats {tempo}, arms out in front",
            ]
        },
        min_duration=2.5,
    )
)


def _sit(rng, t, defective):
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    t_down = t_in + float(rng.uniform(1.0, 1.5))
    stand_up = rng.random() < 0.5 and t_out - t_down > 2.5
    keys_t = [0, t_in, t_down] + ([t_out - 1.2, t_out] if stand_up else [t[-1] + 1])
    keys_v = [0, 0, 1] + ([1, 0] if stand_up else [1])
    s = keyframes(t, keys_t, keys_v)
    feet = standing_feet(n)
    tilt = np.zeros((n, 3))
    q = neutral_pose(n)
    defects = []
    if defective:
        # Chair sitting with no chair: thighs level, shanks vertical, torso upright; the pelvis hangs
        # behind the feet with nothing under it.
        target_x, target_leg, lean = float(rng.uniform(0.17, 0.2)), float(rng.uniform(0.13, 0.16)), 0.05
        defects = ["sit_midair"]
        q[:, [L_SH_PITCH, R_SH_PITCH]] = (-0.5 * s)[:, None]
        q[:, [L_ELBOW, R_ELBOW]] = (-0.3 - 1.0 * s)[:, None]
    else:
        # A deep squat-sit with the weight over the feet.
        target_x, target_leg, lean = 0.05, float(rng.uniform(0.2, 0.23)), float(rng.uniform(0.5, 0.65))
        q[:, [L_SH_PITCH, R_SH_PITCH]] = (-1.3 * s)[:, None]
    feet[:, :, 0] = (target_x * s)[:, None]
    feet[:, :, 2] = (HIP_Z - (STAND_LEG + (target_leg - STAND_LEG) * s))[:, None]
    tilt[:, 1] = lean * s
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)), tilt)
    variant = "midair" if defective else "squat"
    # Captions: whether it stands up again (drawn alike in both variants).
    words = {
        "after": (
            ["and then stands back up", "before getting up again", "and rises again"]
            if stand_up
            else ["and stays seated", "and remains sitting", "and stays down"]
        ),
        "then": ["then stands back up", "then gets up again"] if stand_up else ["then stays seated", "then stays down"],
        "then_ing": ["then standing back up", "then getting up again"] if stand_up else ["then staying seated"],
    }
    return Spec(
        q, [], {"stand_up": stand_up, "leg": target_leg}, tilt=tilt, defects=defects, words=words, variant=variant
    )


register(
    Family(
        "sit_down",
        "whole_body",
        _sit,
        {
            "default": [
                "{subj} sits down {after}",
                "{subj} lowers {refl} into a seated position{| {after}}",
                "{subj} sits down slowly",
                "{subj} takes a seat {after}",
                "{subj} bends {poss} knees and sits, {then}",
                "sitting down from a standing position, {then_ing}",
                "{subj} is sitting down{| with {poss} arms forward}",
                "{subj} squats down to sit {after}",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)


def _tilted(rng, t, kind, defective):
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    hold = float(rng.uniform(0.5, 1.5))
    rise = min(1.0, 0.3 * (t_out - t_in))
    count = max(1, int((t_out - t_in) / (2 * rise + hold)))
    s = np.zeros(n)
    slot = (t_out - t_in) / count
    for k in range(count):
        a = t_in + k * slot
        s = np.maximum(s, envelope(t, a, a + slot, rise))
    feet = standing_feet(n)
    tilt = np.zeros((n, 3))
    q = neutral_pose(n)
    defects = []
    if kind == "bow":
        angle = float(rng.uniform(0.4, 0.8))
        tilt[:, 1] = angle * s
        feet[:, :, 0] = (0.05 * angle * s)[:, None]  # hips back
        q[:, [L_SH_PITCH, R_SH_PITCH]] = (0.15 * s)[:, None]
        params = {"angle": angle}
        words = {"deep": ["slightly", "a little"] if angle < 0.53 else (["deeply", "low"] if angle > 0.67 else "")}
    else:  # lean back
        if defective:
            angle, shift = float(rng.uniform(0.85, 1.1)), float(rng.uniform(0.06, 0.09))
            defects = ["off_balance"]
        else:
            angle, shift = float(rng.uniform(0.15, 0.3)), -0.02
        tilt[:, 1] = -angle * s
        feet[:, :, 0] = (shift * s)[:, None]  # feet forward puts the pelvis behind them
        q[:, [L_SH_ROLL, R_SH_ROLL]] = np.array([0.12, -0.12]) + np.array([0.3, -0.3]) * s[:, None]
        params = {"angle": angle, "shift": shift}
        words = {}  # captions: the count only (the angle differs between variants)
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)), tilt)
    words |= {"times": times_words(count), "count": count_words(count, "time")}
    params["count"] = count
    return Spec(q, [], params, tilt=tilt, defects=defects, words=words)


register(
    Family(
        "bow",
        "whole_body",
        lambda rng, t, d: _tilted(rng, t, "bow", d),
        {
            "default": [
                "{subj} bows {deep}",
                "{subj} bows forward politely {times}",
                "{subj} bends {deep} at the waist in a bow",
                "{subj} takes a bow{| and straightens up}",
                "{subj} bows {deep} {times}, then stands up straight",
                "bowing {deep} {times}",
                "{subj} is bowing politely{| to someone}",
                "{subj} leans forward {deep} in a bow and returns to standing",
                "{subj} bends forward at the waist{| {times}} and comes back up",
            ]
        },
        min_duration=2.5,
    )
)
register(
    Family(
        "lean_back",
        "whole_body",
        lambda rng, t, d: _tilted(rng, t, "lean", d),
        {
            "default": [
                "{subj} leans back{| {times}}",
                "{subj} leans backwards and comes back up {times}",
                "{subj} tilts {poss} upper body back",
                "{subj} bends backward {times}",
                "{subj} is leaning back {dur}",
                "leaning backwards {times} with {poss} arms slightly out",
                "{subj} arches {poss} back {times}, then straightens up",
                "{subj} stretches by leaning back{| {dur}}",
                "{subj} leans backward{| {times}}, then straightens up",
            ]
        },
        can_be_defective=True,
        min_duration=2.5,
    )
)


def _balance(rng, t, defective):
    side = pick(rng, ["left", "right"])  # the foot that is lifted
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    shift = keyframes(t, [0, t_in, t_in + 0.8, t_out - 0.8, t_out], [0, 0, 1, 1, 0])
    lift = keyframes(t, [0, t_in + 0.8, t_in + 1.4, t_out - 1.4, t_out - 0.8], [0, 0, 1, 1, 0])
    height = float(rng.uniform(0.08, 0.15))
    feet = standing_feet(n)
    defects = []
    if not defective:  # move the pelvis over the standing (left, before mirroring) foot
        feet[:, :, 1] -= (0.06 * shift)[:, None]
    else:
        defects = ["off_balance"]
    feet[:, 1, 2] += height * lift
    feet[:, 1, 1] -= 0.02 * lift
    q = neutral_pose(n)
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)))
    q[:, [L_SH_ROLL, R_SH_ROLL]] = np.array([0.12, -0.12]) + np.array([0.9, -0.9]) * lift[:, None]
    stance = np.zeros(n, dtype=np.int64)
    if side == "left":  # mirror: the right foot stands, the left is lifted
        q = mirror_joints(q)
        stance[:] = 1
    # Captions: the lifted foot and its height (drawn alike in both variants).
    words = side_words(side) | {
        "high": ["slightly", "a little"] if height < 0.105 else (["high", "well up"] if height > 0.125 else "")
    }
    return Spec(q, [], {"side": side, "height": height}, stance, words=words, defects=defects)


register(
    Family(
        "balance_one_leg",
        "whole_body",
        _balance,
        {
            "default": [
                "{subj} balances on one leg, lifting the {side} foot {high}",
                "{subj} stands on one foot with the {side} leg raised{| {dur}}",
                "{subj} lifts {poss} {side} leg {high} and balances",
                "{subj} holds a one-legged stance, {side} knee up",
                "{subj} is balancing on the {other} foot {dur}",
                "standing on the {other} leg, {subj} raises the {side} foot {high}",
                "balancing on the {other} foot with arms out {dur}",
                "{subj} raises the {side} knee {high}, arms spread, then puts the foot down",
            ]
        },
        can_be_defective=True,
        min_duration=3.5,
    )
)


def _jumps(jacks: bool):
    def generate(rng, t, defective):
        n = t.shape[0]
        t_in, t_out = _window(rng, t)
        defects = []
        height = float(rng.uniform(0.02, 0.05)) if jacks else float(rng.uniform(0.04, 0.09))
        if defective:
            height, defects = float(rng.uniform(0.3, 0.5)), ["jump_too_high"]
        flight = 2.0 * np.sqrt(2.0 * height / G)  # T = 2 v0 / g, H = v0^2 / 2g
        cycle = max(flight + (0.45 if jacks else 0.9), 0.7)
        count = max(1, int((t_out - t_in) / cycle))
        leg = np.full(n, STAND_LEG)
        air = np.zeros(n, dtype=bool)
        z = np.zeros(n)
        for k in range(count):
            a = t_in + k * cycle
            crouch = 0.6 * (cycle - flight)
            leg -= 0.06 * bump(t, a, a + crouch) + 0.06 * bump(t, a + crouch + flight, a + cycle)
            m = (t >= a + crouch) & (t < a + crouch + flight)
            air |= m
            s = (t[m] - a - crouch) / flight
            z[m] = 4.0 * height * s * (1.0 - s)
        q = neutral_pose(n)
        feet = standing_feet(n, leg)
        if jacks:
            # Feet apart and arms up on even hops, back together on odd hops; arms move sinusoidally.
            phase = np.clip((t - t_in) / (2 * cycle), 0, None)
            open_ = (0.5 - 0.5 * np.cos(2 * np.pi * phase)) * envelope(t, t_in, t_out, 0.5)
            feet[:, 0, 1] += 0.05 * open_
            feet[:, 1, 1] -= 0.05 * open_
            q[:, L_SH_ROLL] = 0.12 + 1.1 * open_
            q[:, R_SH_ROLL] = -0.12 - 1.1 * open_
        q[:, :10] = leg_ik(feet, np.zeros((n, 2)))
        stance = np.where(air, -1, 0).astype(np.int64)
        words = {}  # captions: the duration only (height and count differ between variants)
        params = {"height": height, "count": count, "flight_time": flight}
        return Spec(q, [], params, stance, flight_height=z, words=words, defects=defects)

    return generate


register(
    Family(
        "jumping_jacks",
        "whole_body",
        _jumps(True),
        {
            "default": [
                "{subj} does jumping jacks{| {dur}}",
                "{subj} jumps while spreading arms and legs",
                "{subj} performs star jumps",
                "{subj} hops, opening and closing arms and legs",
                "{subj} is doing jumping jacks {dur}",
                "jumping jacks, arms going up and down {dur}",
                "{subj} jumps, swinging {poss} arms up and {poss} feet apart",
                "{subj} exercises with jumping jacks{|, then stops}",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)
register(
    Family(
        "jump_up",
        "whole_body",
        _jumps(False),
        {
            "default": [
                "{subj} jumps up in place{| {dur}}",
                "{subj} hops straight up",
                "{subj} jumps on the spot",
                "{subj} jumps into the air with both feet",
                "{subj} is jumping up and down {dur}",
                "{subj} bends {poss} knees and jumps straight up{|, then lands}",
                "jumping in place with both feet {dur}",
                "{subj} crouches, jumps and lands on the same spot",
                "{subj} jumps up and down on the spot{| {dur}}",
            ]
        },
        can_be_defective=True,
    )
)


def _dance(rng, t, defective):
    n = t.shape[0]
    t_in, t_out = _window(rng, t)
    env = envelope(t, t_in, t_out, min(1.0, 0.45 * (t_out - t_in)))
    freq = float(rng.uniform(0.4, 0.6))
    feet = standing_feet(n, STAND_LEG - 0.02 - 0.02 * env * (0.5 + 0.5 * osc(t, 2 * freq)))
    # Hip sway: the pelvis moves side to side over planted feet, the torso rolls against it.
    feet[:, :, 1] += (0.03 * env * osc(t, freq))[:, None]
    tilt = np.zeros((n, 3))
    tilt[:, 0] = 0.08 * env * osc(t, freq)
    q = neutral_pose(n)
    q[:, :10] = leg_ik(feet, np.zeros((n, 2)), tilt)
    arm_freq = freq if not defective else float(rng.uniform(2.5, 3.5))
    q[:, R_SH_PITCH] = env * (-1.2 - 0.5 * osc(t, arm_freq))
    q[:, L_SH_PITCH] = env * (-1.2 + 0.5 * osc(t, arm_freq))
    q[:, [R_ELBOW, L_ELBOW]] = (-0.3 - 0.8 * env)[:, None]
    q[:, 19] = 0.3 * env * osc(t, freq)
    style = pick(rng, ["sway", "groove"])
    # Captions: the hip-sway tempo and the style (drawn alike in both variants).
    words = speed_words(tempo_level(freq, 0.4, 0.6))
    words["style"] = ["sways", "sways gently"] if style == "sway" else ["grooves", "bops"]
    return Spec(
        q,
        [],
        {"freq": freq, "arm_freq": arm_freq, "style": style},
        tilt=tilt,
        words=words,
        defects=["too_fast"] if defective else [],
    )


register(
    Family(
        "sway_dance",
        "whole_body",
        _dance,
        {
            "default": [
                "{subj} dances, swaying the hips {speed}",
                "{subj} {style} from side to side to music",
                "{subj} {style} in place, moving {poss} arms",
                "{subj} does a little dance on the spot{| {dur}}",
                "{subj} is dancing {speed} {dur}",
                "dancing in place, hips swaying at {pace}",
                "{subj} {style} to a {adj} beat, arms held up",
                "{subj} dances {speed}, turning {poss} head with the rhythm",
            ]
        },
        can_be_defective=True,
        min_duration=3.0,
    )
)
