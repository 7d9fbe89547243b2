"""The motion representation shared by every stage (DESIGN.md, "Motion representation").

A motion of n frames is an (n, 47) float32 matrix, each frame in the character's heading frame
(x along the facing direction projected on the ground, z up):

====  =========================================================================================
col   meaning
====  =========================================================================================
0     root height above the ground [m]
1:3   root linear velocity in the heading frame (x, y) [m/s]
3     root yaw rate [rad/s]
4:7   root orientation relative to the heading frame, as a rotation vector [rad]
7:27  joint positions [rad], in the robot's joint order
27:47 joint velocities [rad/s]
====  =========================================================================================

Root velocities use forward differences (frame i holds the displacement from frame i to i+1,
the last frame repeats the one before), so that integrating them (``states_from_features``)
rebuilds the root trajectory exactly. Joint velocities are given or taken as central
differences. Nothing in a frame depends on where the robot stands or faces (heading invariance).

Motion files (``.npz``) hold ``format_version``, ``features`` (n, 47) float32, ``fps``,
``joint_names``, ``texts`` (captions or the prompt) and ``meta`` (a JSON object).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_save_npz
from robotmdm.robot.rotations import (
    quat_conj,
    quat_from_rotvec,
    quat_from_yaw,
    quat_mul,
    quat_normalize,
    quat_to_rotvec,
    rotate_z,
    tilt_rad,
    yaw_from_quat,
)

NUM_JOINTS = 20
FEATURE_DIM = 7 + 2 * NUM_JOINTS
MOTION_FPS = 30.0
"""Frame rate of the procedural library and of generated motions [Hz]."""
FORMAT_VERSION = 1

ROOT_HEIGHT = 0
ROOT_VEL_XY = slice(1, 3)
ROOT_YAW_RATE = 3
ROOT_ROT = slice(4, 7)
JOINT_POS = slice(7, 7 + NUM_JOINTS)
JOINT_VEL = slice(7 + NUM_JOINTS, 7 + 2 * NUM_JOINTS)
FEATURE_COLUMN_GROUPS = ("all", "lower", "upper")
"""Names of the feature-column groups of :func:`feature_columns`."""


def root_tilt_deg(features: np.ndarray) -> np.ndarray:
    """(n,) angle of the root from upright [deg] of (n, 47) motion features: the angle between the root's up axis and
    the world's (robot.rotations.tilt_rad) of its heading-free rotation ROOT_ROT (the heading leaves the up axis's
    tilt as it is). Not the norm of ROOT_ROT: in a deep bend the heading of the pitched body's x axis leaves a twist
    in the heading-free rotation, and its norm read the held-out CMU subjects' 74-76-deg bends as 80-83 deg (session
    33)."""
    return np.degrees(tilt_rad(quat_from_rotvec(np.asarray(features, dtype=np.float64)[:, ROOT_ROT])))


def feature_columns(group: str) -> np.ndarray:
    """Bool (FEATURE_DIM,) mask of a group of feature columns: 'all'; 'lower', the root block (ROOT_HEIGHT,
    ROOT_VEL_XY, ROOT_YAW_RATE, ROOT_ROT) and the leg DoFs' JOINT_POS and JOINT_VEL columns (the robot's
    ``lower_body_dofs``); 'upper', the rest: the arm and neck DoFs' JOINT_POS and JOINT_VEL columns."""
    if group not in FEATURE_COLUMN_GROUPS:
        raise InputError(f"feature columns must be one of {', '.join(FEATURE_COLUMN_GROUPS)}, got {group!r}")
    if group == "all":
        return np.ones(FEATURE_DIM, dtype=bool)
    from robotmdm.robot.description import load_robot

    legs = load_robot().lower_body_dofs
    lower = np.zeros(FEATURE_DIM, dtype=bool)
    lower[: JOINT_POS.start] = True
    lower[JOINT_POS.start + legs] = True
    lower[JOINT_VEL.start + legs] = True
    return lower if group == "lower" else ~lower


@dataclass
class MotionStates:
    """Full kinematic states of a motion, world frame. Quaternions (w, x, y, z)."""

    root_pos: np.ndarray
    """Root position [m], shape (n, 3)."""
    root_quat: np.ndarray
    """Root orientation, shape (n, 4)."""
    joint_pos: np.ndarray
    """Joint positions [rad], shape (n, j)."""
    joint_vel: np.ndarray
    """Joint velocities [rad/s], shape (n, j)."""
    fps: float
    """Frame rate [Hz]."""

    @property
    def n_frames(self) -> int:
        return int(self.root_pos.shape[0])

    def root_lin_vel(self) -> np.ndarray:
        """World root linear velocity by forward differences [m/s], shape (n, 3)."""
        return _forward_diff(self.root_pos, self.fps)

    def root_ang_vel(self) -> np.ndarray:
        """World root angular velocity by forward differences of orientation [rad/s], shape (n, 3).

        omega_i = rotvec(q_{i+1} q_i^-1) * fps, the last frame repeating the one before.
        """
        n = self.n_frames
        if n < 2:
            return np.zeros((n, 3))
        dq = quat_mul(self.root_quat[1:], quat_conj(self.root_quat[:-1]))
        w = quat_to_rotvec(dq) * self.fps
        return np.concatenate([w, w[-1:]], axis=0)


def _forward_diff(x: np.ndarray, fps: float) -> np.ndarray:
    if x.shape[0] < 2:
        return np.zeros_like(x, dtype=np.float64)
    d = np.diff(x, axis=0) * fps
    return np.concatenate([d, d[-1:]], axis=0)


def heading_decompose(root_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split q = q_yaw(psi) * q_rel. Returns heading psi [rad] (n,) and q_rel (n, 4)."""
    psi = yaw_from_quat(root_quat)
    q_rel = quat_mul(quat_from_yaw(-psi), root_quat)
    return psi, q_rel


def features_from_states(states: MotionStates) -> np.ndarray:
    """Full states -> (n, 47) float32 features in the heading frame."""
    n = states.n_frames
    if states.joint_pos.shape != (n, NUM_JOINTS) or states.root_quat.shape != (n, 4):
        raise InputError(
            f"states: expected root_quat (n, 4) and joint_pos (n, {NUM_JOINTS}), got "
            f"{states.root_quat.shape} and {states.joint_pos.shape}"
        )
    psi, q_rel = heading_decompose(quat_normalize(states.root_quat))
    psi = np.unwrap(psi)
    v_world = _forward_diff(states.root_pos, states.fps)
    out = np.zeros((n, FEATURE_DIM), dtype=np.float64)
    out[:, ROOT_HEIGHT] = states.root_pos[:, 2]
    out[:, ROOT_VEL_XY] = rotate_z(v_world[:, :2], -psi)
    out[:, ROOT_YAW_RATE] = _forward_diff(psi[:, None], states.fps)[:, 0]
    out[:, ROOT_ROT] = quat_to_rotvec(q_rel)
    out[:, JOINT_POS] = states.joint_pos
    out[:, JOINT_VEL] = states.joint_vel
    return out.astype(np.float32)


def states_from_features(
    features: np.ndarray,
    fps: float = MOTION_FPS,
    start_xy: tuple[float, float] = (0.0, 0.0),
    start_yaw: float = 0.0,
) -> MotionStates:
    """(n, 47) features -> full world states, integrating the root trajectory from the start pose.

    psi_{i+1} = psi_i + yaw_rate_i / fps;  p_{i+1} = p_i + R_z(psi_i) v_i / fps;  z_i = height_i.
    """
    f = np.asarray(features, dtype=np.float64)
    validate_features(f, "features")
    dt = 1.0 / fps
    psi = start_yaw + np.concatenate([[0.0], np.cumsum(f[:-1, ROOT_YAW_RATE]) * dt])
    step_world = rotate_z(f[:-1, ROOT_VEL_XY], psi[:-1]) * dt
    xy = np.asarray(start_xy, dtype=np.float64) + np.concatenate([np.zeros((1, 2)), np.cumsum(step_world, axis=0)])
    root_pos = np.concatenate([xy, f[:, ROOT_HEIGHT : ROOT_HEIGHT + 1]], axis=1)
    root_quat = quat_mul(quat_from_yaw(psi), quat_from_rotvec(f[:, ROOT_ROT]))
    return MotionStates(
        root_pos=root_pos,
        root_quat=quat_normalize(root_quat),
        joint_pos=f[:, JOINT_POS].copy(),
        joint_vel=f[:, JOINT_VEL].copy(),
        fps=float(fps),
    )


def runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(a, b), ...]: the runs a <= t < b of True frames of ``mask`` (n,) bool, in order (contact phases, swings)."""
    d = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def joint_velocities(joint_pos: np.ndarray, fps: float) -> np.ndarray:
    """Central-difference joint velocities [rad/s] (one-sided at the ends), shape like joint_pos."""
    if joint_pos.shape[0] < 2:
        return np.zeros_like(joint_pos, dtype=np.float64)
    return np.gradient(joint_pos, 1.0 / fps, axis=0)


def validate_features(features: np.ndarray, what: str) -> None:
    if features.ndim != 2 or features.shape[1] != FEATURE_DIM:
        raise InputError(f"{what}: expected shape (n, {FEATURE_DIM}), got {tuple(features.shape)}")
    if features.shape[0] < 1:
        raise InputError(f"{what}: motion has no frames")
    if not np.all(np.isfinite(features)):
        raise InputError(f"{what}: contains NaN or Inf")


def pad_motions(motions: list[np.ndarray], max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Zero-pad (n_i, 47) motions to (batch, max_frames, 47) float32 and a (batch, max_frames) mask.

    Motions longer than ``max_frames`` are truncated. mask[b, t] is True on valid frames.
    """
    t_max = max_frames if max_frames is not None else max(m.shape[0] for m in motions)
    out = np.zeros((len(motions), t_max, FEATURE_DIM), dtype=np.float32)
    mask = np.zeros((len(motions), t_max), dtype=bool)
    for b, m in enumerate(motions):
        n = min(m.shape[0], t_max)
        out[b, :n] = m[:n]
        mask[b, :n] = True
    return out, mask


def resample_features(features: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling of every column to a new frame rate, keeping the duration."""
    n = features.shape[0]
    if n < 2 or fps_in == fps_out:
        return np.array(features, dtype=np.float32, copy=True)
    duration = (n - 1) / fps_in
    t_out = np.arange(int(np.floor(duration * fps_out + 1e-9)) + 1) / fps_out
    t_in = np.arange(n) / fps_in
    cols = [np.interp(t_out, t_in, features[:, c]) for c in range(features.shape[1])]
    return np.stack(cols, axis=1).astype(np.float32)


def resample_states(states: MotionStates, fps: float) -> MotionStates:
    """Linear resampling of positions and joints to ``fps`` (quaternions by normalised lerp)."""
    if fps == states.fps or states.n_frames < 2:
        return states
    n = states.n_frames
    t_in = np.arange(n) / states.fps
    t_out = np.arange(int(np.floor((n - 1) / states.fps * fps + 1e-9)) + 1) / fps
    i0 = np.clip(np.searchsorted(t_in, t_out, side="right") - 1, 0, n - 2)
    w = ((t_out - t_in[i0]) * states.fps)[:, None]

    def lerp(x):
        return (1 - w) * x[i0] + w * x[i0 + 1]

    q0, q1 = states.root_quat[i0], states.root_quat[i0 + 1]
    q1 = np.where(np.sum(q0 * q1, axis=-1, keepdims=True) < 0, -q1, q1)
    q = (1 - w) * q0 + w * q1
    return MotionStates(
        root_pos=lerp(states.root_pos),
        root_quat=q / np.linalg.norm(q, axis=-1, keepdims=True),
        joint_pos=lerp(states.joint_pos),
        joint_vel=lerp(states.joint_vel),
        fps=float(fps),
    )


@dataclass
class Motion:
    """One motion clip with its captions and metadata."""

    features: np.ndarray
    """(n, 47) float32, see the module docstring."""
    fps: float = MOTION_FPS
    texts: list[str] = field(default_factory=list)
    meta: dict[str, Any] = field(default_factory=dict)
    joint_names: list[str] | None = None

    @property
    def n_frames(self) -> int:
        return int(self.features.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.fps

    def states(self, start_xy: tuple[float, float] = (0.0, 0.0), start_yaw: float = 0.0) -> MotionStates:
        return states_from_features(self.features, self.fps, start_xy, start_yaw)

    @classmethod
    def from_states(cls, states: MotionStates, **kwargs: Any) -> Motion:
        return cls(features=features_from_states(states), fps=states.fps, **kwargs)

    def save(self, path: str | Path) -> Path:
        """Write the motion atomically to ``path`` (.npz)."""
        validate_features(np.asarray(self.features), str(path))
        names = self.joint_names if self.joint_names is not None else _default_joint_names()
        return atomic_save_npz(
            path,
            format_version=np.int64(FORMAT_VERSION),
            features=np.asarray(self.features, dtype=np.float32),
            fps=np.float64(self.fps),
            joint_names=np.array(names, dtype=str),
            texts=np.array(self.texts, dtype=str),
            meta=np.array(json.dumps(self.meta, default=_json_scalar)),
        )

    @classmethod
    def load(cls, path: str | Path) -> Motion:
        """Read and validate a motion file; any problem is an :class:`InputError` naming the file."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: motion file not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError, zlib.error, KeyError, NotImplementedError) as err:
            raise InputError(f"{path}: not a readable .npz motion file ({type(err).__name__}: {err})") from None
        missing = {"format_version", "features", "fps", "joint_names"} - data.keys()
        if missing:
            raise InputError(f"{path}: not a motion file, missing {', '.join(sorted(missing))}")
        version = _scalar(data["format_version"], int, path, "format_version")
        if version > FORMAT_VERSION:
            raise InputError(f"{path}: format_version {version} is newer than supported ({FORMAT_VERSION})")
        feats = data["features"]
        if feats.dtype.kind != "f":
            raise InputError(f"{path}: features must be floating point, got {feats.dtype}")
        validate_features(feats, str(path))
        if data["joint_names"].ndim != 1:
            raise InputError(f"{path}: joint_names must be a list of names, got shape {data['joint_names'].shape}")
        names = [str(s) for s in data["joint_names"]]
        expected = _default_joint_names()
        if names != expected:
            raise InputError(f"{path}: joint names do not match the robot ({len(names)} joints in file)")
        fps = _scalar(data["fps"], float, path, "fps")
        if not np.isfinite(fps) or fps <= 0:
            raise InputError(f"{path}: fps must be positive, got {fps}")
        try:
            meta = json.loads(str(data["meta"])) if "meta" in data else {}
        except json.JSONDecodeError:
            raise InputError(f"{path}: meta is not valid JSON") from None
        if not isinstance(meta, dict):
            raise InputError(f"{path}: meta must be a JSON object, got {type(meta).__name__}")
        texts_arr = data.get("texts", np.array([], dtype=str))
        if texts_arr.ndim != 1 or texts_arr.dtype.kind not in "US":
            raise InputError(
                f"{path}: texts must be a list of strings, got {texts_arr.dtype} of shape {texts_arr.shape}"
            )
        texts = [str(s) for s in texts_arr]
        return cls(features=feats.astype(np.float32), fps=fps, texts=texts, meta=meta, joint_names=names)


def _scalar(value: np.ndarray, kind: type, path: Path, field: str):
    """A one-number field of a motion file as ``kind``; InputError for anything else."""
    if value.shape != () or value.dtype.kind not in "biuf":
        raise InputError(f"{path}: {field} must be one number, got {value.dtype} of shape {value.shape}")
    try:
        return kind(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{path}: {field} is not a valid number ({value})") from None


def _default_joint_names() -> list[str]:
    from robotmdm.robot.description import load_robot

    return list(load_robot().joint_names)


def _json_scalar(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def load_motion_folder(folder: str | Path) -> tuple[list[np.ndarray], float]:
    """Features (n_i, 47) of every ``*.npz`` motion in ``folder`` (sorted by name) and their common fps."""
    files = sorted(Path(folder).glob("*.npz"))
    if not files:
        raise InputError(f"{folder}: no .npz motion files")
    ms = [Motion.load(f) for f in files]
    fps = {m.fps for m in ms}
    if len(fps) != 1:
        raise InputError(f"{folder}: motions have several frame rates {sorted(fps)}")
    return [m.features for m in ms], fps.pop()
