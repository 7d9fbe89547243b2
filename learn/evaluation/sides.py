"""Which side a motion does it with: left or right, read off the motion features (issue 18: text-following below the
family level; "a person kicks with the left foot" should kick with the left foot).

The retrieval metrics (Table 2, the paraphrase test) ask whether a motion is a kick; they barely see the side, since
the evaluator's embeddings of a left and a right kick are close. This module reads the side from the (n, 47)
features (robot/motion.py) by a rule per library family, chosen from how robot/library builds the family's sides:

* one arm (jab, uppercut, wave_one_hand, raise_arms and lift_dumbbell_overhead with one arm): the arm whose joints
  move more, sum over its shoulder pitch / roll / yaw and elbow of the range (max - min) of the joint position;
* one leg (kick_forward: the kicking leg; balance_one_leg: the lifted leg): the same over hip pitch and knee;
* turning (spin, turn_in_place, walk_circle; left = counterclockwise seen from above, z up): the sign of the summed
  root yaw rate (column 3);
* stepping sideways (side_step, crouch_walk_sideways): the sign of the summed lateral root velocity in the heading
  frame (column 2; +y is the character's left).

Each rule is checked against the library's own parameters (tests/test_sides.py: every side of every family, and a
mirrored motion reads as the other side).
"""

from __future__ import annotations

import re

import numpy as np

from robotmdm.robot.library.base import L_HIP_PITCH, L_KNEE, LEFT_ARM, R_HIP_PITCH, R_KNEE, RIGHT_ARM
from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS, ROOT_VEL_XY, ROOT_YAW_RATE

ARM_JOINTS = {"left": LEFT_ARM, "right": RIGHT_ARM}
"""Shoulder pitch / roll / yaw and elbow of each arm (joint indices of robot/library/base.py)."""
LEG_JOINTS = {"left": [L_HIP_PITCH, L_KNEE], "right": [R_HIP_PITCH, R_KNEE]}
"""Hip pitch and knee of each leg."""
RULES = {
    **dict.fromkeys(("jab", "uppercut", "wave_one_hand", "raise_arms", "lift_dumbbell_overhead"), "arm"),
    **dict.fromkeys(("kick_forward", "balance_one_leg"), "leg"),
    **dict.fromkeys(("spin", "turn_in_place", "walk_circle"), "turn"),
    **dict.fromkeys(("side_step", "crouch_walk_sideways"), "lateral"),
}
"""Library family -> the rule that reads its side."""

_LEFT_WORDS = re.compile(r"\b(left|counter-?clockwise|anti-?clockwise)\b")
_RIGHT_WORDS = re.compile(r"\b(right|clockwise)\b")


def side_of_motion(features: np.ndarray, family: str) -> str:
    """'left' or 'right': the side the motion (features (n, 47)) does ``family`` with (module docstring)."""
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or f.shape[1] != FEATURE_DIM or len(f) < 2:
        raise ValueError(f"features: expected shape (n >= 2, {FEATURE_DIM}), got {f.shape}")
    rule = RULES.get(family)
    if rule is None:
        raise ValueError(f"family {family!r} has no side rule (families: {', '.join(sorted(RULES))})")
    if rule == "turn":
        return "left" if f[:, ROOT_YAW_RATE].sum() > 0 else "right"
    if rule == "lateral":
        return "left" if f[:, ROOT_VEL_XY.start + 1].sum() > 0 else "right"
    q = f[:, JOINT_POS]
    limb = ARM_JOINTS if rule == "arm" else LEG_JOINTS
    span = {s: float(np.ptp(q[:, limb[s]], axis=0).sum()) for s in ("left", "right")}
    return "left" if span["left"] > span["right"] else "right"


def side_named_in(text: str) -> str | None:
    """The side a caption or prompt names: 'left' ("left", "counterclockwise"), 'right' ("right", "clockwise"), or
    None when it names none or both."""
    t = text.lower()
    left = bool(_LEFT_WORDS.search(t))
    right = bool(_RIGHT_WORDS.search(_LEFT_WORDS.sub(" ", t)))  # "counterclockwise" is not "clockwise"
    return "left" if left and not right else ("right" if right and not left else None)
