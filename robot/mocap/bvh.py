"""BVH reader and forward kinematics for any skeleton.

A BVH file has a HIERARCHY (``ROOT``/``JOINT`` name, ``OFFSET x y z``, ``CHANNELS n ...``,
``End Site``) and a MOTION block (``Frames: n``, ``Frame Time: dt``, one line of n_channels floats
per frame). Rotation channels are Euler angles in degrees, applied in the order they are listed
(intrinsic): R_local = R_c1(a1) R_c2(a2) R_c3(a3). A joint's local translation is its position
channels when it has them (3 or 6 channel joints alike), else its OFFSET. World frames:
    R_j = R_parent R_local_j,   x_j = x_parent + R_parent t_j.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError

_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass
class BvhSkeleton:
    """The hierarchy of a BVH file."""

    names: list[str]
    """Joint names (End Sites excluded), parents first, shape (J,)."""
    parents: np.ndarray
    """Parent joint index, -1 for the root, shape (J,), int."""
    offsets: np.ndarray
    """OFFSET in the parent's frame [file units], shape (J, 3)."""
    channels: list[list[str]]
    """Channel names per joint, e.g. ['Xposition', ..., 'Zrotation', 'Yrotation', 'Xrotation']."""


@dataclass
class BvhMotion:
    skeleton: BvhSkeleton
    frames: np.ndarray
    """Channel values, shape (T, total channels)."""
    frame_time: float
    """Seconds per frame."""
    path: Path

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


def _rot(axis: int, deg: np.ndarray) -> np.ndarray:
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = (axis + 1) % 3, (axis + 2) % 3
    r[..., axis, axis] = 1.0
    r[..., i, i] = c
    r[..., j, j] = c
    r[..., i, j] = -s
    r[..., j, i] = s
    return r


def parse_bvh(path: str | Path) -> BvhMotion:
    """Read a BVH file; any problem is an :class:`InputError` naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")  # utf-8-sig: a UTF-8 BOM is dropped
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read BVH ({err})") from None
    lines = text.splitlines()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []  # joint index per open brace, -2 for End Site
    pending: int | None = None
    i = 0
    n_lines = len(lines)

    def fail(msg: str, line: int):
        raise InputError(f"{path}: line {line + 1}: {msg}")

    while i < n_lines and not lines[i].strip():
        i += 1
    if i >= n_lines or lines[i].strip().upper() != "HIERARCHY":
        raise InputError(f"{path}: not a BVH file (no HIERARCHY header)")
    i += 1
    while i < n_lines:
        tok = lines[i].split()
        if not tok:
            i += 1
            continue
        key = tok[0].upper()
        if key in ("ROOT", "JOINT"):
            if len(tok) < 2:
                fail(f"{tok[0]} without a name", i)
            if key == "ROOT" and names:
                fail("only one ROOT is supported", i)
            parent = next((s for s in reversed(stack) if s >= 0), -1)
            if key == "JOINT" and parent < 0:
                fail("JOINT outside ROOT", i)
            names.append(" ".join(tok[1:]))
            parents.append(parent)
            offsets.append([0.0, 0.0, 0.0])
            channels.append([])
            pending = len(names) - 1
        elif key == "END":
            pending = -2
        elif key == "{":
            if pending is None:
                fail("unexpected '{'", i)
            stack.append(pending)
            pending = None
        elif key == "}":
            if not stack:
                fail("unbalanced '}'", i)
            stack.pop()
        elif key == "OFFSET":
            try:
                off = [float(v) for v in tok[1:4]]
            except ValueError:
                fail("OFFSET needs three numbers", i)
            if len(off) != 3:
                fail("OFFSET needs three numbers", i)
            if stack and stack[-1] >= 0:
                offsets[stack[-1]] = off
        elif key == "CHANNELS":
            if not stack or stack[-1] < 0:
                fail("CHANNELS outside a joint", i)
            try:
                n = int(tok[1])
            except (IndexError, ValueError):
                fail("CHANNELS needs a count", i)
            ch = tok[2 : 2 + n]
            if len(ch) != n:
                fail(f"CHANNELS declares {n} channels, lists {len(ch)}", i)
            for c in ch:
                if len(c) != 9 or c[0].lower() not in _AXES or c[1:].lower() not in ("position", "rotation"):
                    fail(f"unknown channel {c!r}", i)
            channels[stack[-1]] = ch
        elif key == "MOTION":
            break
        else:
            fail(f"unexpected {tok[0]!r} in HIERARCHY", i)
        i += 1
    if not names:
        raise InputError(f"{path}: no ROOT joint")
    if stack:
        raise InputError(f"{path}: truncated HIERARCHY (unclosed '{{')")
    if i >= n_lines:
        raise InputError(f"{path}: truncated: no MOTION section")
    i += 1
    n_frames = frame_time = None
    while i < n_lines and (n_frames is None or frame_time is None):
        s = lines[i].strip()
        if s.lower().startswith("frames:"):
            try:
                n_frames = int(s.split(":", 1)[1])
            except ValueError:
                fail("bad Frames: count", i)
        elif s.lower().startswith("frame time:"):
            try:
                frame_time = float(s.split(":", 1)[1])
            except ValueError:
                fail("bad Frame Time", i)
        elif s:
            fail("expected 'Frames:' and 'Frame Time:'", i)
        i += 1
    if n_frames is None or frame_time is None:
        raise InputError(f"{path}: truncated: MOTION lacks 'Frames:' or 'Frame Time:'")
    if not frame_time > 0:
        raise InputError(f"{path}: Frame Time must be positive, got {frame_time}")
    n_ch = sum(len(c) for c in channels)
    rows = [ln for ln in lines[i:] if ln.strip()]
    if len(rows) < n_frames:
        raise InputError(f"{path}: truncated: declares {n_frames} frames, has {len(rows)}")
    split_rows = [r.split() for r in rows[:n_frames]]
    bad = [k for k, r in enumerate(split_rows) if len(r) != n_ch]
    if bad:
        widths = sorted({len(split_rows[k]) for k in bad})
        raise InputError(
            f"{path}: truncated or malformed frames: expected {n_ch} values per frame, "
            f"frame {bad[0] + 1} has {widths[0]} ({len(bad)} bad frames)"
        )
    try:
        data = np.array(split_rows, dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: non-numeric values in MOTION data") from None
    skel = BvhSkeleton(names, np.array(parents, dtype=np.int64), np.array(offsets), channels)
    return BvhMotion(skel, data.reshape(n_frames, n_ch), float(frame_time), path)


def bvh_forward_kinematics(motion: BvhMotion) -> np.ndarray:
    """World joint positions [file units], shape (T, J, 3)."""
    sk = motion.skeleton
    t = motion.frames.shape[0]
    pos = np.zeros((t, len(sk.names), 3))
    rot = np.zeros((t, len(sk.names), 3, 3))
    col = 0
    for j, chans in enumerate(sk.channels):
        local_t = np.broadcast_to(sk.offsets[j], (t, 3)).copy()
        local_r = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()
        has_pos = False
        for c in chans:
            axis = _AXES[c[0].lower()]
            v = motion.frames[:, col]
            col += 1
            if c[1:].lower() == "position":
                if not has_pos:
                    local_t[:] = 0.0
                    has_pos = True
                local_t[:, axis] = v
            else:
                local_r = local_r @ _rot(axis, v)
        p = sk.parents[j]
        if p < 0:
            pos[:, j] = local_t
            rot[:, j] = local_r
        else:
            pos[:, j] = pos[:, p] + np.einsum("tij,tj->ti", rot[:, p], local_t)
            rot[:, j] = rot[:, p] @ local_r
    return pos


def write_bvh(
    path: str | Path,
    names: list[str],
    parents: list[int],
    offsets: np.ndarray,
    channels: list[list[str]],
    frames: np.ndarray,
    frame_time: float,
) -> Path:
    """Write a BVH file (used by tests and benches to make synthetic sources)."""
    path = Path(path)
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(p, []).append(j)
    out = ["HIERARCHY"]

    def emit(j: int, depth: int):
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}")
        out.append(f"{ind}\tCHANNELS {len(channels[j])} {' '.join(channels[j])}")
        kids = children.get(j, [])
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            out.append(f"{ind}\tEnd Site\n{ind}\t{{\n{ind}\t\tOFFSET 0 0 0\n{ind}\t}}")
        out.append(f"{ind}}}")

    emit(children[-1][0], 0)
    out += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time:.7f}"]
    out += [" ".join(f"{v:.5f}" for v in row) for row in frames]
    path.write_text("\n".join(out) + "\n")
    return path


def bvh_keypoints(
    motion: BvhMotion,
    mapping: dict[str, str] | None = None,
    units: str | float | None = "auto",
    up: str | None = "auto",
    fps_out: float | None = None,
) -> tuple[np.ndarray, dict]:
    """Canonical keypoints of a BVH motion: (T', K, 3) metres, z up, resampled to ``fps_out``.

    Returns the keypoints and an info dict (mapping name, units, source fps and frame count).
    """
    from robotmdm.robot.mocap.keypoints import (
        check_finite,
        check_plausible,
        resample_keypoints,
        resolve_mapping,
        to_canonical,
    )
    from robotmdm.robot.motion import MOTION_FPS

    idx, mapping_name = resolve_mapping(motion.skeleton.names, mapping, str(motion.path))
    pos = bvh_forward_kinematics(motion)[:, idx]
    check_finite(pos, str(motion.path))
    kp, info = to_canonical(pos, units, up, str(motion.path))
    info["warnings"] = check_plausible(kp, str(motion.path), motion.fps)
    fps_out = MOTION_FPS if fps_out is None else fps_out
    kp = resample_keypoints(kp, motion.fps, fps_out)
    info.update(mapping=mapping_name, source_fps=motion.fps, source_frames=int(motion.frames.shape[0]))
    return kp, info
