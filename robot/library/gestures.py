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
    count_words,
    envelope,
    keyframes,
    mirror_joints,
    osc,
    pick,
    register,
    side_words,
    speed_words,
    standing,
    tempo_level,
    times_words,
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
                "{subj} stands still {dur}",
                "{subj} is standing idle, waiting{| {dur}}",
                "{subj} stands in place doing nothing",
                "{subj} waits quietly while standing{| {dur}}",
                "{subj} stands relaxed with {poss} arms at {poss} sides",
                "standing still {dur}, {subj} sways slightly",
                "{subj} idles on the spot, glancing around a little",
                "{subj} stands and breathes calmly{| {dur}}",
                "{subj} stays still{| {dur}}",
                "{subj} stands in place{| {dur}}",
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
        # Captions: the side and the duration only (frequency and amplitude differ between variants).
        words = side_words(side) | {"greet": ["hello", "goodbye", "hi", "to someone"]}
        return Spec(q, [], params, words=words, defects=defects, variant="fast" if defective else "ok")

    return generate


register(
    Family(
        "wave_one_hand",
        "gesture",
        _wave(False),
        {
            "default": [
                "{subj} waves with the {side} hand{| {dur}}",
                "{subj} waves {greet} using {poss} {side} arm",
                "{subj} raises {poss} {side} hand and waves{|, then lowers it}",
                "{subj} greets someone by waving the {side} hand",
                "waving {greet} with the {side} hand",
                "{subj} is waving {poss} {side} hand above {poss} shoulder",
                "{subj} lifts the {side} arm, waves {greet} {dur} and puts it down",
                "standing still, {subj} waves {poss} {side} hand{| cheerfully}",
                "{subj} waves{| {greet}}",
                "{subj} waves {greet} with one hand",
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
                "{subj} waves with both hands{| {dur}}",
                "{subj} waves both arms above {poss} head",
                "{subj} waves enthusiastically with two hands",
                "{subj} raises both hands and waves{|, then lowers them}",
                "{subj} is waving {greet} with both arms {dur}",
                "waving {greet} with both hands raised",
                "{subj} lifts both arms and waves them {dur}",
                "standing in place, {subj} waves with both hands{| cheerfully}",
                "{subj} waves {greet} with both hands",
                "{subj} waves two hands in the air{| {dur}}",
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
    words = {
        "style": {
            "forward": ["forward", "in front", "straight out in front"],
            "sideways": ["sideways", "out to the side" + ("s" if both else "")],
            "overhead": ["overhead", "above {poss} head", "up over {poss} head"],
        }[style],
        "arms": ["both arms", "both hands", "the two arms"] if both else [f"the {side} arm", f"{{poss}} {side} arm"],
        "them": "them" if both else "it",
        "side": side,
    }
    params = {"style": style, "both": both, "side": side}
    templates_key = "both" if both else "one"
    return Spec(q, [], params, words=words, defects=defects, variant=templates_key)


_RAISE = [
    "{subj} raises {arms} {style}",
    "{subj} lifts {arms} {style} and then lowers {them}",
    "{subj} puts {arms} up {style}{| {dur}}",
    "{subj} slowly raises {arms} {style} and holds",
    "{subj} is holding {arms} {style} {dur}",
    "raising {arms} {style}, then bringing {them} back down",
    "{subj} stretches {arms} {style} and holds {them} there {dur}",
    "{subj} lifts {arms} {style} before returning to a neutral stance",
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
    # Captions: the clapping rate and count (drawn alike in both variants).
    claps = max(1, int(freq * max(t_out - t_in - 2 * rise, 0.0)))
    words = speed_words(tempo_level(freq, 0.9, 1.4)) | {"times": times_words(claps)}
    return Spec(
        q, [], {"freq": freq, "claps": claps}, defects=defects, words=words, variant="through" if defective else "ok"
    )


register(
    Family(
        "clap",
        "gesture",
        _clap,
        {
            "default": [
                "{subj} claps {poss} hands {speed}",
                "{subj} applauds, clapping in front of the chest",
                "{subj} claps {times}",
                "{subj} is clapping hands together {speed}",
                "{subj} claps {poss} hands {times} at {pace}",
                "clapping {speed} {dur}",
                "{subj} brings {poss} hands together {times}, then lowers {poss} arms",
                "{subj} applauds {speed} {dur}",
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
        # Captions: the side only (strike time and count differ between variants).
        return Spec(q, [], params, words=side_words(side), defects=defects)

    return generate


register(
    Family(
        "jab",
        "gesture",
        _punch("jab"),
        {
            "default": [
                "{subj} throws a jab with the {side} hand",
                "{subj} punches straight forward with {poss} {side} fist",
                "{subj} boxes, jabbing with the {side} arm{| {dur}}",
                "{subj} punches ahead using the {side} hand",
                "{subj} is jabbing with {poss} {side} fist, the {other} fist up in guard",
                "from a boxing guard, {subj} jabs with the {side} hand",
                "jabbing forward with the {side} arm {dur}",
                "{subj} raises {poss} fists and throws {side} jabs{|, then relaxes}",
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
                "{subj} throws an uppercut with the {side} hand",
                "{subj} punches upward with {poss} {side} fist",
                "{subj} does {side} uppercuts{| {dur}}",
                "{subj} swings the {side} fist up in an uppercut",
                "{subj} is throwing uppercuts with the {side} arm, the {other} fist in guard",
                "from a boxing guard, {subj} punches up with the {side} hand",
                "throwing {side} uppercuts {dur}",
                "{subj} raises {poss} fists and uppercuts with the {side}{|, then relaxes}",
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
            phase = float(rng.choice([0.0, np.pi]))
            q[:, HEAD_YAW] = amp * env * osc(t, freq, phase)
            pitch = float(rng.uniform(-0.2, 0.2))
            q[:, NECK_PITCH] = pitch * env
            first = "left" if phase == 0.0 else "right"  # head yaw > 0 turns to the left
            words = {
                "first": first,
                "then": "right" if first == "left" else "left",
                "wide": ["widely", "far"] if amp > 0.9 else ["a little", "gently"],
                "glance": ["up", "upwards"] if pitch < -0.07 else (["down", "downwards"] if pitch > 0.07 else "ahead"),
                "speed": ["slowly", "calmly"] if freq < 0.17 else ["curiously", "attentively"],
            }
            return Spec(q, [], {"freq": freq, "amplitude": amp, "first": first, "pitch": pitch}, words=words)
        # Captions: the duration only (frequency and amplitude differ between variants).
        return Spec(q, [], {"freq": freq, "amplitude": amp}, defects=defects)

    return generate


register(
    Family(
        "nod",
        "gesture",
        _head("nod"),
        {
            "default": [
                "{subj} nods {poss} head{| {dur}}",
                "{subj} nods yes",
                "{subj} nods in agreement",
                "{subj} bobs the head up and down",
                "{subj} is nodding {poss} head {dur}",
                "standing still, {subj} nods{| several times}",
                "nodding the head up and down {dur}",
                "{subj} agrees by nodding, keeping {poss} arms at {poss} sides",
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
                "{subj} shakes {poss} head{| {dur}}",
                "{subj} shakes the head to say no",
                "{subj} turns {poss} head from side to side, disagreeing",
                "{subj} shakes {poss} head no",
                "{subj} is shaking {poss} head {dur}",
                "standing still, {subj} shakes {poss} head{| in disagreement}",
                "shaking the head from side to side {dur}",
                "{subj} refuses by shaking {poss} head, arms at {poss} sides",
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
                "{subj} looks around {speed}",
                "{subj} glances to the {first} and then to the {then}",
                "{subj} looks around{| {dur}}, turning {poss} head {wide}",
                "{subj} turns {poss} head to look around the room",
                "{subj} looks {first} first, then {then}, glancing {glance}",
                "looking around {speed}, first to the {first}",
                "{subj} is looking around {dur}, head turning {wide}",
                "standing still, {subj} scans the room from {first} to {then}",
                "{subj} looks over {poss} shoulders, {first} then {then}",
                "{subj} looks around in every direction{| {dur}}",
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
    # Captions: the stroke style only (the stroke rate differs between variants).
    words = {
        "stroke": ["front crawl", "crawl", "freestyle"] if style == "crawl" else ["breaststroke", "breast stroke"],
        "motion": (
            ["circling the arms one after the other", "alternating arm circles"]
            if style == "crawl"
            else ["sweeping both arms out and back", "pushing both arms forward and apart"]
        ),
    }
    return Spec(q, [], {"style": style, "freq": freq}, defects=defects, words=words)


register(
    Family(
        "swim_strokes",
        "gesture",
        _swim,
        {
            "default": [
                "{subj} makes {stroke} swimming strokes with the arms",
                "{subj} pretends to swim, {motion}",
                "{subj} mimes swimming {stroke} while standing",
                "{subj} does {stroke} motions with both arms{| {dur}}",
                "{subj} is miming {stroke} {dur}",
                "standing in place, {subj} swims {stroke} in the air with {poss} arms",
                "swimming motions with the arms, {motion}",
                "{subj} imitates a swimmer, {motion}",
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
        words = {"arms": ["both arms", "two arms"], "side": side, "hands": ["both hands", "two hands"]}
    else:
        q = _one_side(q, side)
        words = {"arms": [f"the {side} arm", f"{{poss}} {side} arm"], "side": side, "hands": f"the {side} hand"}
    # Captions: arms and repetitions (drawn alike in both variants).
    words |= {"times": times_words(count), "reps": count_words(count, "rep")}
    return Spec(q, [], {"both": both, "side": side, "reps": count}, words=words, defects=defects)


register(
    Family(
        "lift_dumbbell_overhead",
        "gesture",
        _dumbbell,
        {
            "default": [
                "{subj} lifts a dumbbell overhead with {hands}",
                "{subj} does overhead presses using {arms}",
                "{subj} pushes a weight above {poss} head with {hands}",
                "{subj} presses a dumbbell up over the head {times}",
                "{subj} does {reps} of overhead presses with {arms}",
                "{subj} is lifting a weight overhead with {hands} {dur}",
                "pressing a dumbbell overhead {times} with {arms}",
                "{subj} raises {hands} above {poss} head {times}, then lowers {poss} arms",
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
                "{subj} crosses {poss} arms",
                "{subj} folds both arms over the chest{| {dur}}",
                "{subj} stands with arms crossed {dur}",
                "{subj} crosses the arms in front of the body",
                "{subj} is standing with folded arms {dur}",
                "{subj} crosses {poss} arms and then lets them drop",
                "arms crossed over the chest, {subj} waits {dur}",
                "{subj} folds {poss} arms, holds them, then uncrosses them",
            ]
        },
        can_be_defective=True,
    )
)
