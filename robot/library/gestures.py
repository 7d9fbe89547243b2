"""Upper-body families, standing on both feet: waves, arm raises, claps, punches, head motions.

Arms are written for the right side and mirrored (``mirror_joints``) for the left. Clean variants
stay inside the joint ranges and under the arm servos' 4.8 rad/s; the defective variants of the
same captions move too fast, past the limits, or through the body.
"""

from __future__ import annotations

import numpy as np

from robotmdm.robot.library.base import (
    HEAD_YAW,
    L_ELBOW,
    L_SH_PITCH,
    L_SH_ROLL,
    L_SH_YAW,
    NECK_PITCH,
    R_ELBOW,
    R_SH_PITCH,
    R_SH_ROLL,
    R_SH_YAW,
    RIGHT_ARM,
    Family,
    Spec,
    envelope,
    keyframes,
    mirror_joints,
    osc,
    pick,
    register,
    side_words,
    standing,
)

REST_R = np.array([0.0, -0.12, 0.0, -0.3])
"""Right arm at rest (pitch, roll, yaw, elbow)."""


def _window(rng, t, rise=0.6):
    """Start and end of the gesture inside the clip, with rest before and after."""
    end = t[-1]
    t_in = float(rng.uniform(0.1, 0.4))
    t_out = end - float(rng.uniform(0.1, 0.4))
    return t_in, t_out, min(rise, 0.3 * (t_out - t_in))


ARM_SPEED = 3.6
"""Peak arm speed the clean variants plan for [rad/s] (the servos reach 4.8)."""


def _arm_sequence(t, t_in, t_out, rise, pose, rest=REST_R):
    """Right arm (n, 4): rest -> pose (eased over ``rise``) -> held -> rest.

    The rise is lengthened so that the quintic's peak speed 1.875 |delta| / rise stays under
    ARM_SPEED, and shortened if the window is too short (then the clip is simply faster).
    """
    need = 1.875 * float(np.abs(np.asarray(pose) - rest).max()) / ARM_SPEED
    rise = min(max(rise, need), 0.45 * (t_out - t_in))
    return keyframes(
        t, [0.0, t_in, t_in + rise, t_out - rise, t_out, t[-1] + 1.0], [rest, rest, pose, pose, rest, rest]
    )


def _one_side(q, side):
    return mirror_joints(q) if side == "left" else q


# ---------------------------------------------------------------------------------------------
def _idle(rng, t, defective):
    q = standing(t, rng)
    q[:, HEAD_YAW] = 0.15 * osc(t, float(rng.uniform(0.05, 0.15)), float(rng.uniform(0, 6.3)))
    sway = 0.05 * osc(t, float(rng.uniform(0.1, 0.25)))
    q[:, [L_SH_PITCH, R_SH_PITCH]] += sway[:, None]
    return Spec(q, [], {"style": "idle"})


register(
    Family(
        "stand_idle",
        "gesture",
        _idle,
        {
            "default": [
                "a person stands still",
                "someone is standing idle, waiting",
                "the character stands in place doing nothing",
                "a person waits quietly while standing",
            ]
        },
    )
)


def _wave(both: bool):
    def generate(rng, t, defective):
        side = pick(rng, ["left", "right"])
        q = standing(t, rng)
        t_in, t_out, rise = _window(rng, t)
        pose = np.array([float(rng.uniform(-2.6, -2.2)), float(rng.uniform(-0.45, -0.25)), 0.0, -0.6])
        arm = _arm_sequence(t, t_in, t_out, rise, pose)
        if defective:
            freq, amp = float(rng.uniform(3.0, 4.0)), float(rng.uniform(0.4, 0.5))
            defects = ["too_fast"]
        else:
            freq, amp = float(rng.uniform(0.7, 1.1)), float(rng.uniform(0.25, 0.35))
            defects = []
        need = 1.875 * 2.6 / ARM_SPEED
        rise = max(rise, min(need, 0.45 * (t_out - t_in)))
        env = envelope(t, t_in + rise, t_out - rise, min(0.3, rise))
        arm[:, 3] += amp * env * osc(t, freq)
        arm[:, 1] += 0.3 * amp * env * osc(t, freq)
        q[:, RIGHT_ARM] = arm
        if both:  # the other arm mirrors the first one
            q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = arm * np.array([1, -1, -1, 1])
        q = mirror_joints(q) if side == "left" else q
        params = {"side": side, "freq": freq, "amplitude": amp}
        return Spec(q, [], params, words=side_words(side), defects=defects, variant="fast" if defective else "ok")

    return generate


register(
    Family(
        "wave_one_hand",
        "gesture",
        _wave(False),
        {
            "default": [
                "a person waves with the {side} hand",
                "someone waves hello using their {side} arm",
                "the character raises its {side} hand and waves",
                "a person greets someone by waving the {side} hand",
                "waving goodbye with the {side} hand",
            ]
        },
        can_be_defective=True,
        min_duration=4.0,
    )
)
register(
    Family(
        "wave_both_hands",
        "gesture",
        _wave(True),
        {
            "default": [
                "a person waves with both hands",
                "someone waves both arms above their head",
                "the character waves enthusiastically with two hands",
                "a person raises both hands and waves",
            ]
        },
        can_be_defective=True,
        min_duration=4.0,
    )
)


def _raise_arms(rng, t, defective):
    style = pick(rng, ["forward", "sideways", "overhead"])
    both = bool(rng.integers(2))
    side = pick(rng, ["left", "right"])
    q = standing(t, rng)
    t_in, t_out, rise = _window(rng, t, rise=0.9)
    if style == "forward":
        pose = np.array([float(rng.uniform(-1.7, -1.4)), -0.1, 0.0, -0.15])
    elif style == "sideways":
        pose = np.array([0.0, float(rng.uniform(-1.7, -1.4)), 0.0, -0.15])
    else:
        pose = np.array([float(rng.uniform(-3.0, -2.8)), -0.15, 0.0, -0.2])
    defects = []
    if defective:  # past the shoulder range
        if style == "sideways":
            pose[1] = float(rng.uniform(-3.4, -3.1))
        else:
            pose[0] = float(rng.uniform(-3.7, -3.35))
        defects = ["joint_limit"]
    arm = _arm_sequence(t, t_in, t_out, rise, pose)
    q[:, RIGHT_ARM] = arm
    if both:
        q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = arm * np.array([1, -1, -1, 1])
    else:
        q = _one_side(q, side)
    words = {"style": style, "arms": "both arms" if both else f"the {side} arm", "side": side}
    params = {"style": style, "both": both, "side": side}
    templates_key = "both" if both else "one"
    return Spec(q, [], params, words=words, defects=defects, variant=templates_key)


_RAISE = [
    "a person raises {arms} {style}",
    "someone lifts {arms} {style} and then lowers them",
    "the character puts {arms} up {style}",
    "a person slowly raises {arms} {style} and holds",
]
register(Family("raise_arms", "gesture", _raise_arms, {"default": _RAISE}, can_be_defective=True, min_duration=4.0))


def _clap(rng, t, defective):
    q = standing(t, rng)
    t_in, t_out, rise = _window(rng, t)
    e = float(rng.uniform(-1.0, -0.85))
    open_pose = np.array([-1.0, -0.2, -0.2, e])
    closed_yaw = float(rng.uniform(-0.8, -0.75))
    arm_r = _arm_sequence(t, t_in, t_out, rise, open_pose * np.array([1, -1, -1, 1]))
    freq = float(rng.uniform(0.9, 1.4))
    env = envelope(t, t_in + rise, t_out - rise, min(0.3, rise))
    close = 0.5 - 0.5 * np.cos(2 * np.pi * freq * (t - t_in - rise))
    yaw_span = (closed_yaw + 0.2) if not defective else -1.0
    elbow_span = 0.0 if not defective else -0.5
    q[:, RIGHT_ARM] = arm_r
    q[:, R_SH_YAW] -= yaw_span * env * close
    q[:, R_ELBOW] += elbow_span * env * close
    q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = q[:, RIGHT_ARM] * np.array([1, -1, -1, 1])
    defects = ["self_collision"] if defective else []
    return Spec(q, [], {"freq": freq}, defects=defects, variant="through" if defective else "ok")


register(
    Family(
        "clap",
        "gesture",
        _clap,
        {
            "default": [
                "a person claps their hands",
                "someone applauds, clapping in front of the chest",
                "the character claps a few times",
                "a person is clapping hands together",
            ]
        },
        can_be_defective=True,
    )
)


def _punch(kind: str):
    def generate(rng, t, defective):
        side = pick(rng, ["left", "right"])
        q = standing(t, rng)
        t_in, t_out, rise = _window(rng, t)
        guard = np.array([-0.7, -0.1, 0.0, -1.7])
        if kind == "jab":
            hit = np.array([float(rng.uniform(-1.65, -1.45)), -0.1, 0.0, -0.15])
        else:
            hit = np.array([float(rng.uniform(-2.0, -1.8)), -0.15, 0.3, -1.7])
        defects = []
        strike = float(rng.uniform(0.6, 0.8))
        if defective:
            if kind == "uppercut" and rng.random() < 0.5:
                hit = np.array([-2.0, 0.3, 0.6, -2.0])  # the fist goes through the head
                defects = ["self_collision"]
            else:
                strike = float(rng.uniform(0.12, 0.25))
                defects = ["too_fast"]
        count = max(1, int((t_out - t_in - 2 * rise) / (2 * strike + 0.3)))
        times, values = [0.0, t_in, t_in + rise], [REST_R, REST_R, guard]
        for _ in range(count):
            a = times[-1] + 0.15
            times += [a, a + strike, a + 2 * strike]
            values += [guard, hit, guard]
        times += [times[-1] + rise, times[-1] + rise + 1.0]
        values += [REST_R, REST_R]
        q[:, RIGHT_ARM] = keyframes(t, times, values)
        q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = keyframes(
            t, [0.0, t_in, t_in + rise, times[-2], times[-1]], [REST_R, REST_R, guard, guard, REST_R]
        ) * np.array([1, -1, -1, 1])
        q = _one_side(q, side)
        params = {"side": side, "strike_time": strike, "count": count}
        return Spec(q, [], params, words=side_words(side), defects=defects)

    return generate


register(
    Family(
        "jab",
        "gesture",
        _punch("jab"),
        {
            "default": [
                "a person throws a jab with the {side} hand",
                "someone punches straight forward with their {side} fist",
                "the character boxes, jabbing with the {side} arm",
                "a person punches ahead using the {side} hand",
            ]
        },
        can_be_defective=True,
        min_duration=3.5,
    )
)
register(
    Family(
        "uppercut",
        "gesture",
        _punch("uppercut"),
        {
            "default": [
                "a person throws an uppercut with the {side} hand",
                "someone punches upward with their {side} fist",
                "the character does a {side} uppercut",
                "a person swings the {side} fist up in an uppercut",
            ]
        },
        can_be_defective=True,
        min_duration=3.5,
    )
)


def _head(kind: str):
    def generate(rng, t, defective):
        q = standing(t, rng)
        t_in, t_out, rise = _window(rng, t, rise=0.4)
        env = envelope(t, t_in, t_out, rise)
        defects = []
        if kind == "nod":
            freq, amp = float(rng.uniform(0.8, 1.4)), float(rng.uniform(0.15, 0.3))
            if defective:
                freq, amp, defects = float(rng.uniform(4.0, 5.0)), 0.55, ["too_fast"]
            q[:, NECK_PITCH] = amp * env * (0.5 - 0.5 * np.cos(2 * np.pi * freq * (t - t_in)))
        elif kind == "shake":
            freq, amp = float(rng.uniform(0.6, 1.0)), float(rng.uniform(0.3, 0.6))
            if defective:
                amp, defects = float(rng.uniform(1.8, 2.2)), ["joint_limit"]
                freq = 0.3
            q[:, HEAD_YAW] = amp * env * osc(t, freq)
        else:  # look around: slow scans left and right, a glance up or down
            freq, amp = float(rng.uniform(0.12, 0.22)), float(rng.uniform(0.7, 1.1))
            env = envelope(t, t_in, t_out, min(1.2, 0.45 * (t_out - t_in)))
            q[:, HEAD_YAW] = amp * env * osc(t, freq, float(rng.choice([0.0, np.pi])))
            q[:, NECK_PITCH] = float(rng.uniform(-0.2, 0.2)) * env
        return Spec(q, [], {"freq": freq, "amplitude": amp}, defects=defects)

    return generate


register(
    Family(
        "nod",
        "gesture",
        _head("nod"),
        {
            "default": [
                "a person nods their head",
                "someone nods yes",
                "the character nods in agreement",
                "a person bobs the head up and down",
            ]
        },
        can_be_defective=True,
    )
)
register(
    Family(
        "shake_head",
        "gesture",
        _head("shake"),
        {
            "default": [
                "a person shakes their head",
                "someone shakes the head to say no",
                "the character turns its head from side to side, disagreeing",
                "a person shakes their head no",
            ]
        },
        can_be_defective=True,
    )
)
register(
    Family(
        "look_around",
        "gesture",
        _head("look"),
        {
            "default": [
                "a person looks around",
                "someone glances to the left and to the right",
                "the character looks around curiously",
                "a person turns their head to look around the room",
            ]
        },
        min_duration=3.0,
    )
)


def _swim(rng, t, defective):
    q = standing(t, rng)
    t_in, t_out, _ = _window(rng, t)
    env = envelope(t, t_in, t_out, min(2.0, 0.45 * (t_out - t_in)))
    freq = float(rng.uniform(0.16, 0.22)) if not defective else float(rng.uniform(1.2, 1.6))
    style = pick(rng, ["crawl", "breaststroke"])
    if style == "crawl":
        # Alternating arm circles (shoulder pitch sweeps between hanging and overhead).
        for j, ph in ((R_SH_PITCH, 0.0), (L_SH_PITCH, np.pi)):
            q[:, j] = env * (-1.4 - 1.35 * np.cos(2 * np.pi * freq * (t - t_in) + ph)) * np.minimum(1, env * 3)
    else:
        # Arms forward, sweep outwards and back in.
        sweep = 0.5 - 0.5 * np.cos(2 * np.pi * freq * (t - t_in))
        q[:, R_SH_PITCH] = -1.5 * env
        q[:, L_SH_PITCH] = -1.5 * env
        q[:, R_SH_ROLL] = -0.12 - 1.2 * env * sweep
        q[:, L_SH_ROLL] = 0.12 + 1.2 * env * sweep
        q[:, [R_ELBOW, L_ELBOW]] = (-0.3 - 0.6 * env * sweep)[:, None]
    defects = ["too_fast"] if defective else []
    return Spec(q, [], {"style": style, "freq": freq}, defects=defects)


register(
    Family(
        "swim_strokes",
        "gesture",
        _swim,
        {
            "default": [
                "a person makes swimming strokes with the arms",
                "someone pretends to swim, moving the arms in circles",
                "the character mimes swimming while standing",
                "a person does swimming motions with both arms",
            ]
        },
        can_be_defective=True,
        min_duration=5.0,
    )
)


def _dumbbell(rng, t, defective):
    q = standing(t, rng)
    t_in, t_out, rise = _window(rng, t, rise=0.8)
    low = np.array([-0.3, -0.9, 0.0, -2.2])  # hands at the shoulders, elbows out
    high = np.array([float(rng.uniform(-3.05, -2.9)), -0.2, 0.0, -0.15])
    defects = []
    if defective:
        high[0] = float(rng.uniform(-3.8, -3.4))
        defects = ["joint_limit"]
    rep = float(rng.uniform(2.8, 3.4))
    count = max(1, int((t_out - t_in - 2 * rise) / rep))
    rise = max(rise, 1.875 * 2.0 / ARM_SPEED)
    times, values = [0.0, t_in, t_in + rise], [REST_R, REST_R, low]
    for _ in range(count):
        a = times[-1]
        times += [a + 0.5 * rep, a + rep]
        values += [high, low]
    times += [times[-1] + rise, times[-1] + rise + 1.0]
    values += [REST_R, REST_R]
    arm = keyframes(t, times, values)
    both = bool(rng.integers(2))
    side = pick(rng, ["left", "right"])
    q[:, RIGHT_ARM] = arm
    if both:
        q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = arm * np.array([1, -1, -1, 1])
        words = {"arms": "both arms", "side": side, "hands": "both hands"}
    else:
        q = _one_side(q, side)
        words = {"arms": f"the {side} arm", "side": side, "hands": f"the {side} hand"}
    return Spec(q, [], {"both": both, "side": side, "reps": count}, words=words, defects=defects)


register(
    Family(
        "lift_dumbbell_overhead",
        "gesture",
        _dumbbell,
        {
            "default": [
                "a person lifts a dumbbell overhead with {hands}",
                "someone does overhead presses using {arms}",
                "the character pushes a weight above its head with {hands}",
                "a person presses a dumbbell up over the head",
            ]
        },
        can_be_defective=True,
        min_duration=5.0,
    )
)


def _cross_arms(rng, t, defective):
    q = standing(t, rng)
    t_in, t_out, rise = _window(rng, t, rise=0.8)
    pose = np.array([-0.95, 0.15, float(rng.uniform(0.8, 0.95)), -1.9])
    defects = []
    if defective:
        pose = np.array([-0.5, 0.3, 1.5, -1.9])  # forearms pass through the chest
        defects = ["self_collision"]
    arm = _arm_sequence(t, t_in, t_out, rise, pose)
    q[:, RIGHT_ARM] = arm
    other = arm * np.array([1, -1, -1, 1])
    other[:, 0] += 0.15  # the left arm sits a little lower
    q[:, [L_SH_PITCH, L_SH_ROLL, L_SH_YAW, L_ELBOW]] = other
    return Spec(q, [], {"yaw": float(pose[2])}, defects=defects)


register(
    Family(
        "cross_arms",
        "gesture",
        _cross_arms,
        {
            "default": [
                "a person crosses their arms",
                "someone folds both arms over the chest",
                "the character stands with arms crossed",
                "a person crosses the arms in front of the body",
            ]
        },
        can_be_defective=True,
    )
)
