"""Motions -> CSV joint trajectories at a control rate (for robot playback or spreadsheets).

Columns: ``time_s``, then for every joint in the robot's joint order ``<joint>_pos_rad`` and
``<joint>_vel_rad_s``. Rows are sampled at t_k = k / rate over the motion's duration
((n - 1) / fps), every column linearly interpolated from the motion's frames.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from robotmdm.render.scene import as_states
from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write
from robotmdm.robot.motion import Motion, MotionStates

DEFAULT_RATE_HZ = 50.0
"""The policy's control rate [Hz] (ARCHITECTURE.md, "Rates")."""
MAX_RATE_HZ = 10_000.0
"""Highest sample rate [Hz] (ten times a 1 kHz servo loop); rows are written in blocks, never all held."""
ROWS_PER_BLOCK = 8192
"""Rows computed and written at a time."""


def csv_header(robot: RobotDescription) -> list[str]:
    cols = ["time_s"]
    for name in robot.joint_names:
        cols += [f"{name}_pos_rad", f"{name}_vel_rad_s"]
    return cols


def _check_rate(rate_hz: float) -> None:
    if not (np.isfinite(rate_hz) and 0 < rate_hz <= MAX_RATE_HZ):
        raise InputError(f"--rate: must be in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")


def _row_count(states: MotionStates, rate_hz: float) -> int:
    duration = (states.n_frames - 1) / states.fps
    return int(np.floor(duration * rate_hz + 1e-9)) + 1


def _rows(states: MotionStates, rate_hz: float, start: int, stop: int) -> np.ndarray:
    """Rows ``start:stop`` of :func:`joint_table`."""
    t_in = np.arange(states.n_frames) / states.fps
    t_out = np.arange(start, stop) / rate_hz
    j = states.joint_pos.shape[1]
    out = np.zeros((t_out.shape[0], 1 + 2 * j))
    out[:, 0] = t_out
    for k in range(j):
        out[:, 1 + 2 * k] = np.interp(t_out, t_in, states.joint_pos[:, k])
        out[:, 2 + 2 * k] = np.interp(t_out, t_in, states.joint_vel[:, k])
    return out


def joint_table(states: MotionStates, rate_hz: float = DEFAULT_RATE_HZ) -> np.ndarray:
    """(k, 1 + 2 j) rows: time [s], then (position [rad], velocity [rad/s]) per joint."""
    _check_rate(rate_hz)
    return _rows(states, rate_hz, 0, _row_count(states, rate_hz))


def export_csv(
    source: Motion | MotionStates,
    path: str | Path,
    rate_hz: float = DEFAULT_RATE_HZ,
    robot: RobotDescription | None = None,
) -> Path:
    """Write the joint trajectory of ``source`` (a motion or simulated states) as CSV, atomically,
    :data:`ROWS_PER_BLOCK` rows at a time."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise InputError(f"--out {path}: unknown extension {path.suffix or '(none)'!r}; use .csv")
    _check_rate(rate_hz)
    robot = robot or load_robot()
    states = as_states(source)
    total = _row_count(states, rate_hz)

    def write(f) -> None:
        f.write((",".join(csv_header(robot)) + "\n").encode())
        for start in range(0, total, ROWS_PER_BLOCK):
            buf = io.StringIO()
            np.savetxt(
                buf, _rows(states, rate_hz, start, min(total, start + ROWS_PER_BLOCK)), delimiter=",", fmt="%.6f"
            )
            f.write(buf.getvalue().encode())

    return atomic_write(path, write)
