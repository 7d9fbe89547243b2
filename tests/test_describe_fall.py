"""learn.rl.track.describe_fall: why a tracked motion ended, in words, with the numbers the criterion compared."""

import math

import numpy as np

from robotmdm.learn.rl.track import TrackResult, describe_fall
from robotmdm.robot.motion import FEATURE_DIM, ROOT_HEIGHT, ROOT_ROT, states_from_features


def _result(sim: np.ndarray, fall_s: float | None, causes: tuple[str, ...]) -> TrackResult:
    return TrackResult(states_from_features(sim, 30.0), sim, {}, fall_s is not None, fall_s, 0.0, causes)


def test_describe_fall_names_the_cause_and_the_tilts():
    n = 60
    ref, sim = np.zeros((n, FEATURE_DIM), np.float32), np.zeros((n, FEATURE_DIM), np.float32)
    ref[:, ROOT_HEIGHT], sim[:, ROOT_HEIGHT] = 0.30, 0.31
    ref[:, ROOT_ROT] = [0.0, 1.2, 0.0]  # bent 69 deg forward; the robot stays upright
    sim[:, ROOT_ROT] = [0.0, 0.2, 0.0]  # 11 deg
    text = describe_fall(_result(sim, 1.0, ("rotation_error",)), ref, 30.0)
    assert text.startswith(f"the root's tilt was more than {math.degrees(1.0):.0f} deg off the reference's"), text
    assert "robot: tilt 11 deg, root 0.31 m" in text and "reference, tilt 69 deg, root 0.30 m" in text
    assert "rotations without heading 57 deg apart" in text
    both = describe_fall(_result(sim, 1.0, ("nonfoot_contact", "height_error")), ref, 30.0)
    assert both.startswith("a body other than the feet touched the ground; the root was more than 0.25 m")
    assert describe_fall(_result(sim, None, ()), ref, 30.0) == ""


def test_describe_fall_past_the_reference_end_says_so():
    ref, sim = np.zeros((30, FEATURE_DIM), np.float32), np.zeros((90, FEATURE_DIM), np.float32)
    text = describe_fall(_result(sim, 2.5, ("height_error",)), ref, 30.0)
    assert "reference, its last frame, tilt 0 deg" in text
