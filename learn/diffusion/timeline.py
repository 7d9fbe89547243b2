"""Long multi-prompt timelines and constrained generation: ``robotmdm generate --timeline/--keyframe/
--root-path/--keep-body``.

A timeline is a list of contiguous segments ``start-end: text`` (seconds), given inline
(``"0-4: a person walks forward; 4-7: a person waves"``), as JSON (``{"segments": [{"start_s": 0,
"end_s": 4, "text": "..."}, ...]}`` or the bare list) or as CSV (header ``start_s,end_s,text``). The
whole timeline is one motion of any length: each segment is split into windows the denoiser can
take (at most ``max_frames``), and neighbouring windows overlap by ``transition_s`` and are joined by
``learn.diffusion.editing`` (``blend``: averaged at every reverse step with crossfade weights;
``continue``: each window inpaints its first frames from the previous one). The motion format is
heading-frame relative (``robot/motion.py``), so the heading and the root position carry over from
one segment to the next by themselves: the joined features are integrated once, from the start.

Constraints (``learn.diffusion.editing.Constraints``): keyframes (``TIME=motion.npz[:FRAME]``,
``TIME=pose.json`` or a ``keyframes.json`` list), a fixed upper or lower body taken from another
motion, and a root path of waypoints ``t, x, y`` (JSON ``{"waypoints": [[t, x, y], ...]}``, CSV
``t,x,y`` or inline ``"2:1.0,0; 4:1.5,1.0"``) in the start frame (the motion starts at (0, 0) facing +x).
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from robotmdm.learn.diffusion.editing import (
    METHODS,
    ConstraintReport,
    Constraints,
    Keyframe,
    RootPath,
    Window,
    WindowPlan,
    sample_plan,
)
from robotmdm.learn.diffusion.generate import (
    fast_matmul,
    finish_motions,
    resolve_guidance_interval,
    resolve_project_limits,
    sampling_generator,
)
from robotmdm.learn.diffusion.scheduler import check_guidance_interval
from robotmdm.learn.diffusion.text_encoder import TextEmbedder, check_texts
from robotmdm.learn.diffusion.train_mdm import load_mdm
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import (
    FEATURE_DIM,
    JOINT_POS,
    JOINT_VEL,
    NUM_JOINTS,
    ROOT_HEIGHT,
    ROOT_ROT,
    ROOT_VEL_XY,
    ROOT_YAW_RATE,
    Motion,
    resample_features,
)

BODY_PARTS = ("upper", "lower")

DEFAULT_TRANSITION_S = 4.0
"""Default overlap of neighbouring windows [s] (docs/RESULTS.md, issue 20: the 4-s blend, seams projected)."""


@dataclass
class Segment:
    """One prompt of a timeline."""

    start_s: float
    """Start time [s]."""
    end_s: float
    """End time [s] (exclusive)."""
    text: str
    """Prompt."""


# ------------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------------
_INLINE = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*-\s*([0-9]*\.?[0-9]+)\s*:\s*(.*?)\s*$", re.S)


def _segments_from_rows(rows: list, where: str) -> list[Segment]:
    out = []
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            raise InputError(f"{where}: segment {i} must be an object with start_s, end_s, text")
        try:
            start = float(r.get("start_s", r.get("start")))
            end = float(r.get("end_s", r.get("end")))
        except (TypeError, ValueError):
            raise InputError(f"{where}: segment {i} needs numeric start_s and end_s") from None
        out.append(Segment(start, end, str(r.get("text", ""))))
    return out


def parse_timeline(spec: str) -> list[Segment]:
    """Segments from an inline spec, a .json or a .csv file (module docstring); validated."""
    path = Path(spec) if len(spec) < 4096 and "\n" not in spec else None
    where = "--timeline"
    if path is not None and path.suffix.lower() in (".json", ".csv"):
        if not path.is_file():
            raise InputError(f"--timeline {spec}: file not found")
        where = f"--timeline {path}"
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".json":
            try:
                doc = json.loads(text)
            except json.JSONDecodeError as err:
                raise InputError(f"{where}: not valid JSON ({err.msg})") from None
            rows = doc.get("segments") if isinstance(doc, dict) else doc
            if not isinstance(rows, list):
                raise InputError(f"{where}: expected a list of segments or {{'segments': [...]}}")
            segs = _segments_from_rows(rows, where)
        else:
            segs = _segments_from_rows(list(csv.DictReader(io.StringIO(text))), where)
    else:
        segs = []
        for item in (p for p in re.split(r"[;\n]", spec) if p.strip()):
            m = _INLINE.match(item)
            if not m:
                raise InputError(f"--timeline: {item.strip()!r} is not 'START-END: text' (seconds)")
            segs.append(Segment(float(m.group(1)), float(m.group(2)), m.group(3)))
    validate_segments(segs, where)
    return segs


def validate_segments(segs: list[Segment], where: str = "--timeline") -> None:
    if not segs:
        raise InputError(f"{where}: no segments")
    check_texts([s.text for s in segs], f"{where} segment")
    if abs(segs[0].start_s) > 1e-6:
        raise InputError(f"{where}: the first segment must start at 0 s, got {segs[0].start_s:g}")
    for i, s in enumerate(segs):
        if not (math.isfinite(s.start_s) and math.isfinite(s.end_s)) or s.end_s <= s.start_s:
            raise InputError(f"{where}: segment {i} ends ({s.end_s:g} s) before it starts ({s.start_s:g} s)")
        if i and abs(s.start_s - segs[i - 1].end_s) > 1e-6:
            raise InputError(
                f"{where}: segment {i} starts at {s.start_s:g} s, the previous one ends at {segs[i - 1].end_s:g} s"
            )


def segment_frames(segs: list[Segment], fps: float) -> list[tuple[int, int]]:
    """Frame ranges [a, b) of the segments (boundaries rounded to frames, each at least one frame)."""
    bounds = [0]
    for s in segs:
        bounds.append(max(int(round(s.end_s * fps)), bounds[-1] + 1))
    return list(zip(bounds[:-1], bounds[1:]))


# ------------------------------------------------------------------------------------------------
# Windows
# ------------------------------------------------------------------------------------------------
def plan_windows(
    ranges: list[tuple[int, int]],
    texts: list[int],
    max_frames: int,
    transition: int,
    method: str = "blend",
    timeline: int = 0,
) -> list[Window]:
    """Windows over contiguous frame ranges [a_i, b_i) with text rows ``texts[i]``.

    Each range is split into pieces that fit the denoiser with their margins. 'blend': piece [a, b)
    gets the window [a - h_a, b + h_b) (clipped to the motion) with crossfade weights that ramp over
    [a - h_a, a + h_a) and [b - h_b, b + h_b) where a neighbour is, so that neighbouring weights sum to
    one; at each boundary h = min(transition // 2, half of each neighbouring piece less a frame), so that
    a short segment still reaches weight 1 in its middle instead of being crossfaded through. 'continue': piece k
    gets the window [a - c, b) with c = transition context frames.
    """
    if method not in METHODS:
        raise InputError(f"--transition-method must be one of {METHODS}, got {method!r}")
    h = transition // 2 if method == "blend" else transition
    margin = 2 * h if method == "blend" else h
    core_max = max_frames - margin
    if core_max < 1:
        raise InputError(f"--transition: {transition} frames leave no room in the model's {max_frames}-frame window")
    pieces: list[tuple[int, int, int]] = []
    for (a, b), text in zip(ranges, texts):
        k = -(-(b - a) // core_max)
        edges = np.linspace(a, b, k + 1).round().astype(int)
        pieces += [(int(lo), int(hi), text) for lo, hi in zip(edges[:-1], edges[1:])]
    # Half-overlap at each boundary between piece k - 1 and piece k (index k = 1 .. len - 1).
    size = [b - a for a, b, _ in pieces]
    half = [0] + [max(min(h, size[k - 1] // 2 - 1, size[k] // 2 - 1), 0) for k in range(1, len(pieces))] + [0]
    windows = []
    for order, (a, b, text) in enumerate(pieces):
        if method == "continue":
            c = min(h, a)
            windows.append(Window(timeline, a - c, b - a + c, text, np.ones(b - a + c), context=c, order=order))
            continue
        ha, hb = half[order], half[order + 1]
        s, e = a - ha, b + hb
        f = np.arange(s, e) + 0.5
        w = np.ones(e - s)
        if ha > 0:
            w *= np.clip((f - (a - ha)) / (2 * ha), 0.0, 1.0)
        if hb > 0:
            w *= np.clip(((b + hb) - f) / (2 * hb), 0.0, 1.0)
        windows.append(Window(timeline, s, e - s, text, w, order=order))
    return windows


# ------------------------------------------------------------------------------------------------
# Seams within the joint speed limits
# ------------------------------------------------------------------------------------------------
@dataclass
class SeamLimitConfig:
    """The speed-limited transition at each seam of a timeline (:func:`limit_seams`)."""

    speed_fraction: float = 0.9
    """Joint speeds at a seam are kept under this fraction of the actuator's top speed (0: off)."""
    accel_fraction: float = 0.5
    """... and joint accelerations under this fraction of tau_max / (M_jj + armature)
    (``robot.mocap.feasibility.joint_limits``)."""
    half_width_s: float = 1.0
    """Frames within this of a seam are projected [s]; the correction fades out over the outer fifth."""


def limit_seams(
    features: np.ndarray, seams: list[int], fps: float, config: SeamLimitConfig | None = None
) -> tuple[np.ndarray, list[float]]:
    """The joint positions of the region [c - w, c + w) around each seam c projected onto the robot's joint
    speed and acceleration limits: the closest trajectory y to x (least squares) with
    |y(t + 1) - y(t)| fps <= f_v vmax_j and |y(t + 1) - 2 y(t) + y(t - 1)| fps^2 <= f_a amax_j, the
    projection of imported mocap (``robot.mocap.feasibility.project_trajectories``, ADMM); where two
    prompts meet, the denoiser switches pose faster than the arm servos can (up to 18 rad/s against
    4.8, ``bench/timeline.py``), and this is the fastest transition the robot can follow. Frames where
    x already holds the limits stay as they are; the correction d = y - x is faded to 0 over the outer
    fifth of each region (smoothstep), and the joint-velocity columns take the new positions' central
    differences (held within the speed bound) where d acts. ``features`` (N, 47); returns the new
    features and, per seam, the largest joint correction [rad]."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d

    from robotmdm.robot.description import load_robot
    from robotmdm.robot.mocap.feasibility import FeasibilityConfig, joint_limits, project_trajectories

    cfg = config or SeamLimitConfig()
    out = np.asarray(features, dtype=np.float64).copy()
    n = out.shape[0]
    if cfg.speed_fraction <= 0 or not seams or n < 4:
        return out.astype(features.dtype), [0.0] * len(seams)
    lim = joint_limits(
        load_robot(), FeasibilityConfig(speed_fraction=cfg.speed_fraction, accel_fraction=max(cfg.accel_fraction, 1e-9))
    )
    half = max(int(round(cfg.half_width_s * fps)), 2)
    moved = []
    for c in seams:
        lo, hi = max(int(c) - half, 0), min(int(c) + half, n)
        x = out[lo:hi, JOINT_POS]
        y = project_trajectories(x, fps, vmax=lim["vmax"], amax=lim["amax"] if cfg.accel_fraction > 0 else None)
        d = y - x
        k = max((hi - lo) // 5, 1)
        r = (np.arange(k) + 0.5) / k
        fade = np.ones(hi - lo)
        fade[:k] = r * r * (3 - 2 * r)
        fade[-k:] = fade[:k][::-1]
        d *= fade[:, None]
        moved.append(float(np.abs(d).max()))
        out[lo:hi, JOINT_POS] = x + d
        # Velocity columns: the new positions' central differences where the correction acts (a mask
        # dilated by 3 frames and softened), the sampled columns elsewhere.
        act = maximum_filter1d((np.abs(d) > 1e-4).astype(np.float64), 7, axis=0)
        m = np.clip(2.0 * gaussian_filter1d(act, 1.5, axis=0), 0.0, 1.0)
        q = out[max(lo - 1, 0) : min(hi + 1, n), JOINT_POS]
        first = 1 if lo > 0 else 0
        g = np.gradient(q, 1.0 / fps, axis=0)[first : first + hi - lo]
        # Where the fade hands back to the sampled motion the positions may still be too fast: the rewritten
        # columns hold the limit (the policy reads them as its reference speed).
        g = np.clip(g, -lim["vmax"], lim["vmax"])
        out[lo:hi, JOINT_VEL] = m * g + (1.0 - m) * out[lo:hi, JOINT_VEL]
    return out.astype(features.dtype), moved


# ------------------------------------------------------------------------------------------------
# Constraints from files
# ------------------------------------------------------------------------------------------------
def _pose_keyframe(doc: dict, frame: int, where: str, joint_names: list[str]) -> Keyframe:
    values = np.zeros(FEATURE_DIM, dtype=np.float64)
    cols = np.zeros(FEATURE_DIM, dtype=bool)
    joints = doc.get("joints", doc.get("joint_pos"))
    if isinstance(joints, dict):
        for name, v in joints.items():
            if name not in joint_names:
                raise InputError(f"{where}: unknown joint {name!r} (joints: {', '.join(joint_names)})")
            values[JOINT_POS.start + joint_names.index(name)] = float(v)
            cols[JOINT_POS.start + joint_names.index(name)] = True
    elif isinstance(joints, list) and len(joints) == NUM_JOINTS:
        values[JOINT_POS] = np.asarray(joints, dtype=np.float64)
        cols[JOINT_POS] = True
    else:
        raise InputError(f"{where}: 'joints' must map joint names to angles [rad] or list {NUM_JOINTS} angles")
    if "root_height" in doc:
        values[ROOT_HEIGHT], cols[ROOT_HEIGHT] = float(doc["root_height"]), True
    if not np.all(np.isfinite(values)):
        raise InputError(f"{where}: angles must be finite")
    return Keyframe(frame, values, cols)


def _motion_keyframe(path: Path, index: int, frame: int, where: str) -> Keyframe:
    m = Motion.load(path)
    if not -m.n_frames <= index < m.n_frames:
        raise InputError(f"{where}: frame {index} outside the motion's {m.n_frames} frames")
    cols = np.zeros(FEATURE_DIM, dtype=bool)
    cols[JOINT_POS] = True
    cols[ROOT_HEIGHT] = True
    cols[ROOT_ROT] = True
    return Keyframe(frame, m.features[index].astype(np.float64), cols)


def _time_frame(t: float, fps: float, n_frames: int, where: str) -> int:
    f = int(round(t * fps))
    if not math.isfinite(t) or not 0 <= f < n_frames:
        raise InputError(f"{where}: time {t:g} s outside the motion (0 to {(n_frames - 1) / fps:g} s)")
    return f


def parse_keyframes(specs: list[str], fps: float, n_frames: int) -> list[Keyframe]:
    """Keyframes from ``TIME=motion.npz[:FRAME]``, ``TIME=pose.json`` or ``keyframes.json`` specs.

    A keyframes.json holds ``{"keyframes": [{"time_s": t, "joints": {...} | [20], "root_height": z},
    {"time_s": t, "motion": "a.npz", "frame": i}, ...]}``; angles in radians.
    """
    from robotmdm.robot.description import load_robot

    names = list(load_robot().joint_names)
    out: list[Keyframe] = []
    for spec in specs:
        where = f"--keyframe {spec}"
        t_text, sep, src = spec.partition("=")
        if not sep:
            path = Path(spec)
            if path.suffix.lower() != ".json" or not path.is_file():
                raise InputError(f"{where}: expected TIME=FILE[:FRAME] or an existing keyframes .json")
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as err:
                raise InputError(f"{where}: not valid JSON ({err.msg})") from None
            rows = doc.get("keyframes") if isinstance(doc, dict) else None
            if not isinstance(rows, list):
                raise InputError(f"{where}: expected {{'keyframes': [...]}}")
            for i, r in enumerate(rows):
                w = f"{where} keyframe {i}"
                if not isinstance(r, dict) or "time_s" not in r:
                    raise InputError(f"{w}: needs time_s")
                frame = _time_frame(float(r["time_s"]), fps, n_frames, w)
                if "motion" in r:
                    mp = Path(r["motion"])
                    mp = mp if mp.is_absolute() else path.parent / mp
                    out.append(_motion_keyframe(mp, int(r.get("frame", 0)), frame, w))
                else:
                    out.append(_pose_keyframe(r, frame, w, names))
            continue
        try:
            t = float(t_text)
        except ValueError:
            raise InputError(f"{where}: {t_text!r} is not a time in seconds") from None
        frame = _time_frame(t, fps, n_frames, where)
        index = 0
        head, colon, tail = src.rpartition(":")
        if colon and re.fullmatch(r"-?\d+", tail):
            src, index = head, int(tail)
        path = Path(src)
        if not path.is_file():
            raise InputError(f"{where}: {src} not found")
        if path.suffix.lower() == ".json":
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as err:
                raise InputError(f"{where}: not valid JSON ({err.msg})") from None
            if not isinstance(doc, dict):
                raise InputError(f"{where}: expected a JSON object with 'joints'")
            out.append(_pose_keyframe(doc, frame, where, names))
        else:
            out.append(_motion_keyframe(path, index, frame, where))
    return out


def parse_root_path(spec: str, fps: float, n_frames: int) -> RootPath:
    """Waypoints from JSON ``{"waypoints": [[t, x, y], ...]}``, CSV ``t,x,y`` or inline ``"t:x,y; ..."``."""
    path = Path(spec) if len(spec) < 4096 else None
    where = f"--root-path {spec}"
    if path is not None and path.suffix.lower() in (".json", ".csv"):
        if not path.is_file():
            raise InputError(f"{where}: file not found")
        text = path.read_text(encoding="utf-8")
        try:
            if path.suffix.lower() == ".json":
                doc = json.loads(text)
                rows = doc.get("waypoints") if isinstance(doc, dict) else doc
                pts = [[float(v) for v in r] for r in rows]
            else:
                rd = csv.DictReader(io.StringIO(text))
                pts = [[float(r["t"]), float(r["x"]), float(r["y"])] for r in rd]
        except (json.JSONDecodeError, TypeError, ValueError, KeyError, AttributeError):
            raise InputError(f"{where}: expected waypoints [t, x, y] (JSON list or CSV with t,x,y)") from None
    else:
        pts = []
        for item in (p for p in spec.split(";") if p.strip()):
            m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*:\s*([-+0-9.eE]+)\s*,\s*([-+0-9.eE]+)\s*", item)
            if not m:
                raise InputError(f"--root-path: {item.strip()!r} is not 'TIME:X,Y'")
            pts.append([float(m.group(k)) for k in (1, 2, 3)])
    arr = np.asarray(pts, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1 or not np.all(np.isfinite(arr)):
        raise InputError(f"{where}: expected at least one finite waypoint [t, x, y]")
    frames = np.array([_time_frame(t, fps, n_frames, where) for t in arr[:, 0]])
    at_start = frames == 0
    if np.any(np.linalg.norm(arr[at_start, 1:], axis=1) > 1e-6):
        raise InputError(f"{where}: the motion starts at (0, 0); a waypoint at t = 0 must be there")
    keep = ~at_start
    if len(set(frames[keep].tolist())) != int(keep.sum()):
        raise InputError(f"{where}: two waypoints at the same frame")
    if not keep.any():
        raise InputError(f"{where}: no waypoint after t = 0")
    return RootPath(frames[keep], arr[keep, 1:])


def body_columns(part: str) -> np.ndarray:
    """Bool (47,): the columns a fixed upper body (arm and neck DoFs) or lower body (leg DoFs and the root) holds."""
    from robotmdm.robot.description import load_robot

    robot = load_robot()
    if part not in BODY_PARTS:
        raise InputError(f"--keep-body must be one of {BODY_PARTS}, got {part!r}")
    dofs = robot.upper_body_dofs if part == "upper" else robot.lower_body_dofs
    cols = np.zeros(FEATURE_DIM, dtype=bool)
    cols[JOINT_POS.start + dofs] = True
    cols[JOINT_VEL.start + dofs] = True
    if part == "lower":
        cols[[ROOT_HEIGHT, ROOT_YAW_RATE]] = True
        cols[ROOT_VEL_XY] = True
        cols[ROOT_ROT] = True
    return cols


# ------------------------------------------------------------------------------------------------
# Entry point
# ------------------------------------------------------------------------------------------------
@dataclass
class ComposeConfig:
    """``robotmdm generate`` with a timeline and/or constraints."""

    checkpoint: str = ""
    """MDM or RobotMDM checkpoint (.pt with its card)."""
    timeline: str | None = None
    """Inline segments, or a .json / .csv file of segments (module docstring); None: ``prompts``."""
    prompts: list[str] = field(default_factory=list)
    """Without a timeline: one motion of ``seconds`` per prompt."""
    seconds: float = 10.0
    """Length of each prompt's motion without a timeline [s] (any length)."""
    samples: int = 1
    """Motions per prompt (or per timeline)."""
    seed: int = 0
    """Seed of the sampling noise."""
    guidance: float = 2.5
    """Classifier-free guidance scale s."""
    guidance_interval: tuple[float, float] | None = None
    """Noise fractions (lo, hi] where the guidance applies (learn/diffusion/scheduler.py ``guidance_at``; None: the
    model card's recommendation, else every step)."""
    steps: int | None = None
    """Sampling steps (None: all diffusion steps)."""
    sampler: str | None = None
    """'ddpm' or 'ddim' (None: the model's)."""
    transition_s: float = DEFAULT_TRANSITION_S
    """Overlap of neighbouring windows [s] ('continue': context frames taken from the previous window); at
    most half of the model's window, and at a short segment the blend's overlap shrinks to fit
    (:func:`plan_windows`)."""
    method: str = "blend"
    """How windows join: 'blend' or 'continue' (learn/diffusion/editing.py)."""
    raw_seams: bool = False
    """Keep the seams as sampled (no :func:`limit_seams` projection onto the joint speed limits)."""
    plant_feet: bool = False
    """Re-derive each motion's root path from its planted feet (robot/plant_feet.py; not with a root path)."""
    project_limits: bool | None = None
    """Project each motion onto the robot's joint ranges, speeds and accelerations after sampling (generate's
    ``project_limits``; a keyframed or kept joint may move by the projection); None: the model card's
    recommendation, else off."""
    keyframes: list[str] = field(default_factory=list)
    """Keyframe specs (:func:`parse_keyframes`)."""
    root_path: str | None = None
    """Waypoints (:func:`parse_root_path`)."""
    body_from: str | None = None
    """Motion file whose upper or lower body (``keep_body``) the motion keeps."""
    keep_body: str | None = None
    """'upper' or 'lower'."""
    keyframe_sigma_s: float = 0.3
    """Width of the keyframe correction [s]."""
    path_sigma_s: float = 0.5
    """Width of the root-path correction kernel [s]."""
    device: str = "cpu"
    """Torch device."""
    text_cache: str | None = None
    """Embedding cache (default: <checkpoint>.texts.npz)."""
    allow_encoder: bool = True
    """Load the sentence encoder for texts missing from the cache."""
    use_ema: bool = True
    """EMA weights (the ones generation uses)."""
    batch_size: int = 64
    """Windows per denoiser call."""


def build_constraints(config: ComposeConfig, n_frames: int, fps: float) -> Constraints | None:
    """The :class:`Constraints` of ``config`` for motions of ``n_frames`` (None when there are none)."""
    c = Constraints(keyframe_sigma_s=config.keyframe_sigma_s, path_sigma_s=config.path_sigma_s)
    if config.keyframes:
        c.keyframes = parse_keyframes(config.keyframes, fps, n_frames)
    if config.root_path:
        c.root_path = parse_root_path(config.root_path, fps, n_frames)
    if (config.body_from is None) != (config.keep_body is None):
        raise InputError("--keep-body and --body-from go together")
    if config.body_from is not None:
        src = Motion.load(config.body_from)
        feats = resample_features(src.features, src.fps, fps) if src.fps != fps else src.features
        cols = body_columns(config.keep_body)
        n = min(n_frames, feats.shape[0])
        c.fixed = np.zeros((n_frames, FEATURE_DIM), dtype=np.float32)
        c.fixed[:n] = feats[:n]
        c.fixed_mask = np.zeros((n_frames, FEATURE_DIM), dtype=bool)
        c.fixed_mask[:n] = cols
    return None if c.empty() else c


def _timeline_frames(timelines: list[list[Segment]], fps: float) -> int:
    n = {segment_frames(segs, fps)[-1][1] for segs in timelines}
    if len(n) != 1:
        raise InputError("every timeline of one batch needs the same length")
    return n.pop()


def usable_transition(transition_s: float, fps: float, max_frames: int) -> int:
    """The overlap in frames: ``transition_s`` rounded to frames, at most half of the model's window (the
    default 4 s does not fit a small model's window)."""
    return min(int(round(transition_s * fps)), max_frames // 2)


def holds_joints(constraint: Constraints | None) -> bool:
    """Whether a constraint fixes joint positions (keyframes, a fixed body): :func:`limit_seams` is skipped."""
    return constraint is not None and bool(constraint.keyframes or constraint.fixed_mask is not None)


def sample_timelines(
    model,
    scheduler,
    timelines: list[list[Segment]],
    embedder: TextEmbedder,
    *,
    guidance: float = 2.5,
    generator: torch.Generator | None = None,
    steps: int | None = None,
    sampler: str | None = None,
    transition_s: float = DEFAULT_TRANSITION_S,
    method: str = "blend",
    constraint: Constraints | None = None,
    batch_size: int = 64,
    reports: list[ConstraintReport] | None = None,
    seam_limit: SeamLimitConfig | None = None,
    guidance_interval: tuple[float, float] | None = None,
) -> tuple[torch.Tensor, list[list[tuple[int, int]]]]:
    """One motion per timeline (all of one length), in one batch of windows; each with ``constraint``.
    The seams between segments are then kept within the joint speed limits (:func:`limit_seams` with
    ``seam_limit``, default :class:`SeamLimitConfig`; ``SeamLimitConfig(speed_fraction=0)``: raw), unless
    a constraint holds joint positions (keyframes, a fixed body), which the projection would move.
    ``guidance_interval``: (lo, hi) noise fractions where ``guidance`` applies (None: every step).

    Returns the de-normalised features (B, N, 47) and each timeline's segment frame ranges.
    """
    fps = model.config.fps
    n_frames = _timeline_frames(timelines, fps)
    ranges = [segment_frames(segs, fps) for segs in timelines]
    texts = list(dict.fromkeys(s.text for segs in timelines for s in segs))
    row = {t: i for i, t in enumerate(texts)}
    transition = usable_transition(transition_s, fps, model.config.max_frames)
    windows = []
    for b, (segs, rg) in enumerate(zip(timelines, ranges)):
        windows += plan_windows(rg, [row[s.text] for s in segs], model.config.max_frames, transition, method, b)
    plan = WindowPlan(n_frames, len(timelines), windows, method)
    dev = next(model.parameters()).device
    emb = torch.from_numpy(embedder.embed(texts, "prompt")).to(dev)
    with fast_matmul(dev):
        feats = sample_plan(
            model, scheduler, plan, emb, guidance, generator, steps, sampler,
            constraints=[constraint] * len(timelines) if constraint is not None else None,
            batch_size=batch_size, reports=reports, guidance_interval=guidance_interval,
        )  # fmt: skip
    if not holds_joints(constraint) and any(len(rg) > 1 for rg in ranges):
        out = feats.float().cpu().numpy()
        for b, rg in enumerate(ranges):
            out[b], _ = limit_seams(out[b], [a for a, _ in rg[1:]], fps, seam_limit)
        feats = torch.from_numpy(out).to(feats.device)
    return feats, ranges


def generate_composed(config: ComposeConfig) -> list[Motion]:
    """Motions for a timeline (``samples`` of them) or for ``prompts`` (``samples`` each), with the
    constraints of ``config``; each Motion's meta holds the segments, seams, settings and checks."""
    cfg = config
    if cfg.samples < 1:
        raise InputError(f"--samples must be >= 1, got {cfg.samples}")
    if not math.isfinite(cfg.guidance):
        raise InputError(f"--guidance must be finite, got {cfg.guidance}")
    check_guidance_interval(cfg.guidance_interval, "--guidance-interval")  # refused before the model loads
    if not cfg.transition_s >= 0:
        raise InputError(f"--transition must be >= 0 s, got {cfg.transition_s}")
    model, scheduler, card = load_mdm(cfg.checkpoint, cfg.device, use_ema=cfg.use_ema)
    interval, interval_from = resolve_guidance_interval(
        cfg.guidance_interval, card, cfg.checkpoint, "--guidance-interval"
    )
    project, project_from = resolve_project_limits(cfg.project_limits, card, cfg.checkpoint)
    fps = model.config.fps
    if cfg.timeline is not None:
        timelines = [parse_timeline(cfg.timeline)] * cfg.samples
    else:
        prompts = check_texts(cfg.prompts, "prompt")
        if not prompts:
            raise InputError("generate: give --prompt or --timeline")
        if not cfg.seconds > 0 or int(round(cfg.seconds * fps)) < 1:
            raise InputError(f"--seconds must be positive, got {cfg.seconds}")
        timelines = [[Segment(0.0, cfg.seconds, p)] for p in prompts for _ in range(cfg.samples)]
    if cfg.plant_feet and cfg.root_path:
        raise InputError("--plant-feet: the root follows --root-path there; leave one of them out")
    constraint = build_constraints(cfg, _timeline_frames(timelines, fps), fps)
    cache = cfg.text_cache if cfg.text_cache is not None else str(cfg.checkpoint) + ".texts.npz"
    embedder = TextEmbedder(cache, allow_encoder=cfg.allow_encoder)
    g = sampling_generator(cfg.seed, cfg.device)
    reports: list[ConstraintReport] = []
    feats, ranges = sample_timelines(
        model, scheduler, timelines, embedder, guidance=cfg.guidance, generator=g, steps=cfg.steps,
        sampler=cfg.sampler, transition_s=cfg.transition_s, method=cfg.method, constraint=constraint,
        batch_size=cfg.batch_size, reports=reports,
        seam_limit=SeamLimitConfig(speed_fraction=0.0) if cfg.raw_seams else None, guidance_interval=interval,
    )  # fmt: skip
    transition = usable_transition(cfg.transition_s, fps, model.config.max_frames)
    feats = feats.float().cpu().numpy()
    motions = []
    finished_all = finish_motions(list(feats), fps, project, cfg.plant_feet)
    for b, (segs, rg) in enumerate(zip(timelines, ranges)):
        f, finished = finished_all[b]
        prompt = segs[0].text if len(segs) == 1 else " | ".join(s.text for s in segs)
        meta = {
            "prompt": prompt,
            "sample": b % cfg.samples,
            "seed": cfg.seed,
            "guidance": cfg.guidance,
            "guidance_interval": list(interval) if interval is not None else None,
            "guidance_interval_from": interval_from,
            "project_limits": project,
            "project_limits_from": project_from,
            "steps": int(len(scheduler.timesteps)),
            "sampler": cfg.sampler or scheduler.config.sampler,
            "checkpoint": str(cfg.checkpoint),
            "checkpoint_steps": card.get("steps"),
            **finished,
            "timeline": [{"start_s": a / fps, "end_s": e / fps, "text": s.text} for s, (a, e) in zip(segs, rg)],
            "transition_s": transition / fps,
            "transition_method": cfg.method,
            "seams_speed_limited": len(segs) > 1 and not cfg.raw_seams and not holds_joints(constraint),
        }
        if constraint is not None:
            meta["constraints"] = {
                "keyframes": cfg.keyframes,
                "root_path": cfg.root_path,
                "body_from": cfg.body_from,
                "keep_body": cfg.keep_body,
                "model_before_last_correction": asdict(reports[b]) if reports else None,
            }
        motions.append(Motion(features=f, fps=fps, texts=[s.text for s in segs], meta=meta))
    return motions
