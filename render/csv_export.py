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
from robotmdm.robot.fileio import atomic_write_bytes, atomic_write_json
from robotmdm.robot.motion import Motion, MotionStates

DEFAULT_RATE_HZ = 50.0
"""The policy's control rate [Hz] (ARCHITECTURE.md, "Rates")."""


def csv_header(robot: RobotDescription) -> list[str]:
    cols = ["time_s"]
    for name in robot.joint_names:
        cols += [f"{name}_pos_rad", f"{name}_vel_rad_s"]
    return cols


def joint_table(states: MotionStates, rate_hz: float = DEFAULT_RATE_HZ) -> np.ndarray:
    """(k, 1 + 2 j) rows: time [s], then (position [rad], velocity [rad/s]) per joint."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"--rate: must be a positive number of Hz, got {rate_hz}")
    n = states.n_frames
    t_in = np.arange(n) / states.fps
    duration = (n - 1) / states.fps
    t_out = np.arange(int(np.floor(duration * rate_hz + 1e-9)) + 1) / rate_hz
    j = states.joint_pos.shape[1]
    out = np.zeros((t_out.shape[0], 1 + 2 * j))
    out[:, 0] = t_out
    for k in range(j):
        out[:, 1 + 2 * k] = np.interp(t_out, t_in, states.joint_pos[:, k])
        out[:, 2 + 2 * k] = np.interp(t_out, t_in, states.joint_vel[:, k])
    return out


def export_csv(
    source: Motion | MotionStates,
    path: str | Path,
    rate_hz: float = DEFAULT_RATE_HZ,
    robot: RobotDescription | None = None,
) -> Path:
    """Write the joint trajectory of ``source`` (a motion or simulated states) as CSV, atomically.

    A motion with metadata (prompt, generation settings, a ``--verify`` certificate) also gets
    ``<path>.json`` beside the CSV: ``{"texts": [...], "meta": {...}}`` (a CSV has no place for it).
    """
    path = Path(path)
    if path.suffix.lower() != ".csv":
        raise InputError(f"--out {path}: unknown extension {path.suffix or '(none)'!r}; use .csv")
    robot = robot or load_robot()
    table = joint_table(as_states(source), rate_hz)
    buf = io.StringIO()
    np.savetxt(buf, table, delimiter=",", fmt="%.6f", header=",".join(csv_header(robot)), comments="")
    out = atomic_write_bytes(path, buf.getvalue().encode())
    if isinstance(source, Motion) and source.meta:
        atomic_write_json(str(path) + ".json", {"texts": list(source.texts), "meta": source.meta})
    return out
