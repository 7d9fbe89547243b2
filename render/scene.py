"""What the renderer draws: the robot's collision shapes and their world transforms per frame.

A :class:`Scene` holds, for every frame, the world frame and colour of every shape: the robot's
own shapes first, then (optionally) those of a translucent "ghost" reference motion. Body frames
come from the numpy FK in ``robot/kinematics.py``. Anything that yields world states can be
drawn: a :class:`~robotmdm.robot.motion.Motion` (integrated from its start pose) or a
:class:`~robotmdm.robot.motion.MotionStates` (e.g. a simulated trajectory).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotmdm.robot.description import GEOM_CAPSULE, GEOM_SPHERE, RobotDescription
from robotmdm.robot.kinematics import forward_kinematics, shape_frames
from robotmdm.robot.motion import Motion, MotionStates
from robotmdm.robot.rotations import quat_to_matrix

HIGHLIGHT_RGB = (0.90, 0.10, 0.08)
"""Colour of self-colliding bodies (paper Fig. 5)."""


def as_states(source: Motion | MotionStates) -> MotionStates:
    """World states of a motion (integrated from the origin, facing +x) or the states themselves."""
    if isinstance(source, MotionStates):
        return source
    if isinstance(source, Motion):
        return source.states()
    raise TypeError(f"expected Motion or MotionStates, got {type(source).__name__}")


@dataclass
class Scene:
    """Per-frame shapes to ray cast. Lengths [m]; colours linear RGB in [0, 1] with alpha."""

    shape_type: np.ndarray
    """GEOM_SPHERE / GEOM_CAPSULE / GEOM_BOX, shape (S,), int."""
    shape_size: np.ndarray
    """Sphere (r, 0, 0), capsule (r, half length, 0), box half extents [m], shape (S, 3)."""
    shape_pos: np.ndarray
    """Shape centre in the world [m], shape (n, S, 3)."""
    shape_rot: np.ndarray
    """Shape orientation (columns = local axes in the world), shape (n, S, 3, 3)."""
    shape_rgba: np.ndarray
    """Colour and opacity per frame, shape (n, S, 4); alpha < 1 is drawn translucent, no shadow."""
    shape_body: np.ndarray
    """Body of each shape, shape (S,), int."""
    shape_owner: np.ndarray
    """0 for the character, 1 for the ghost, shape (S,), int."""
    root_pos: np.ndarray
    """Root of the character (what the camera follows) [m], shape (n, 3)."""
    fps: float
    """Frame rate [Hz]."""

    @property
    def n_frames(self) -> int:
        return int(self.shape_pos.shape[0])

    @property
    def shape_count(self) -> int:
        return int(self.shape_type.shape[0])

    def frames(self, idx) -> Scene:
        """The scene restricted to frames ``idx`` (an index array or slice)."""
        import dataclasses

        pick = lambda a: a[idx] if isinstance(idx, slice) else a[np.atleast_1d(idx)]
        return dataclasses.replace(
            self,
            shape_pos=pick(self.shape_pos),
            shape_rot=pick(self.shape_rot),
            shape_rgba=pick(self.shape_rgba),
            root_pos=pick(self.root_pos),
        )

    def bounding_radius(self) -> np.ndarray:
        """Radius of a sphere about each shape's centre that contains it [m], shape (S,)."""
        s = self.shape_size
        return np.where(
            self.shape_type == GEOM_SPHERE,
            s[:, 0],
            np.where(self.shape_type == GEOM_CAPSULE, s[:, 0] + s[:, 1], np.linalg.norm(s, axis=-1)),
        )


def body_frames(robot: RobotDescription, states: MotionStates) -> tuple[np.ndarray, np.ndarray]:
    """World body frames (n, B, 3), (n, B, 4) of every frame of ``states``."""
    return forward_kinematics(robot, states.root_pos, states.root_quat, states.joint_pos)


def shape_colors(robot: RobotDescription, body_rgb: np.ndarray | dict | None = None) -> np.ndarray:
    """Shape colours (S, 4): ``shape_rgba`` unless ``body_rgb`` gives an RGB per body, either as an
    array (B, 3) or a {body name: (r, g, b)} dict (other bodies keep their MJCF colour)."""
    rgba = np.array(robot.shape_rgba, dtype=np.float64)
    rgba[:, 3] = 1.0
    if body_rgb is None:
        return rgba
    if isinstance(body_rgb, dict):
        for name, rgb in body_rgb.items():
            rgba[robot.shape_body == robot.body_index(name), :3] = rgb
        return rgba
    body_rgb = np.asarray(body_rgb, dtype=np.float64)
    if body_rgb.shape != (robot.body_count, 3):
        raise ValueError(f"body colours: expected shape ({robot.body_count}, 3), got {body_rgb.shape}")
    rgba[:, :3] = body_rgb[robot.shape_body]
    return rgba


def _pad_frames(x: np.ndarray, n: int) -> np.ndarray:
    if x.shape[0] >= n:
        return x[:n]
    return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)], axis=0)


def build_scene(
    robot: RobotDescription,
    source: Motion | MotionStates,
    body_rgb: np.ndarray | dict | None = None,
    highlight: np.ndarray | None = None,
    ghost: Motion | MotionStates | None = None,
    ghost_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ghost_rgba: tuple[float, float, float, float] = (0.35, 0.75, 1.0, 0.35),
) -> Scene:
    """Shapes and their world frames for every frame of ``source``.

    Args:
        body_rgb: per-body colours, see :func:`shape_colors`.
        highlight: bodies drawn in :data:`HIGHLIGHT_RGB` per frame, shape (n, B), bool
            (e.g. :func:`self_colliding_bodies`).
        ghost: a second (reference) motion drawn translucent, frames padded with its last one.
        ghost_offset: world shift of the ghost [m] ((0, 0.6, 0) puts it beside the character).
        ghost_rgba: the ghost's colour and opacity.
    """
    states = as_states(source)
    n = states.n_frames
    bpos, bquat = body_frames(robot, states)
    spos, squat = shape_frames(robot, bpos, bquat)
    rgba = np.broadcast_to(shape_colors(robot, body_rgb), (n, robot.shape_count, 4)).copy()
    if highlight is not None:
        highlight = np.asarray(highlight, dtype=bool)
        if highlight.shape != (n, robot.body_count):
            raise ValueError(f"highlight: expected shape ({n}, {robot.body_count}), got {highlight.shape}")
        hit = highlight[:, robot.shape_body]
        rgba[hit, :3] = HIGHLIGHT_RGB
    pos, rot, colors = [spos], [quat_to_matrix(squat)], [rgba]
    types, sizes = [robot.shape_type], [robot.shape_size]
    bodies, owner = [robot.shape_body], [np.zeros(robot.shape_count, dtype=np.int64)]
    if ghost is not None:
        gstates = as_states(ghost)
        gpos, gquat = body_frames(robot, gstates)
        gsp, gsq = shape_frames(robot, gpos, gquat)
        pos.append(_pad_frames(gsp, n) + np.asarray(ghost_offset, dtype=np.float64))
        rot.append(quat_to_matrix(_pad_frames(gsq, n)))
        colors.append(np.broadcast_to(np.asarray(ghost_rgba, dtype=np.float64), (n, robot.shape_count, 4)))
        types.append(robot.shape_type)
        sizes.append(robot.shape_size)
        bodies.append(robot.shape_body)
        owner.append(np.ones(robot.shape_count, dtype=np.int64))
    return Scene(
        shape_type=np.concatenate(types).astype(np.int32),
        shape_size=np.concatenate(sizes).astype(np.float64),
        shape_pos=np.concatenate(pos, axis=1),
        shape_rot=np.concatenate(rot, axis=1),
        shape_rgba=np.concatenate(colors, axis=1),
        shape_body=np.concatenate(bodies),
        shape_owner=np.concatenate(owner),
        root_pos=np.asarray(states.root_pos, dtype=np.float64),
        fps=float(states.fps),
    )


# ----------------------------------------------------------------------------------------------
# Self-collision for the highlight
# ----------------------------------------------------------------------------------------------
def self_colliding_bodies(robot: RobotDescription, source: Motion | MotionStates) -> np.ndarray:
    """Bodies in contact with a body they may not touch, per frame: shape (n, B), bool.

    Uses the exact Warp test ``robotmdm.kernels.self_collision.colliding_bodies`` (on the CPU),
    else the sampled fallback :func:`self_colliding_bodies_numpy`.
    """
    states = as_states(source)
    bpos, bquat = body_frames(robot, states)
    try:
        from robotmdm.kernels.self_collision import colliding_bodies
    except ImportError:  # the Warp collision module is optional for rendering
        return self_colliding_bodies_numpy(robot, bpos, bquat)
    return np.asarray(colliding_bodies(robot, bpos, bquat), dtype=bool)


def _core_samples(shape_type: int, size: np.ndarray) -> tuple[np.ndarray, float]:
    """Sample points (k, 3) of a shape's core in its local frame and the core's inflation radius."""
    if shape_type == GEOM_SPHERE:
        return np.zeros((1, 3)), float(size[0])
    if shape_type == GEOM_CAPSULE:
        z = np.linspace(-size[1], size[1], 9)
        return np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=-1), float(size[0])
    g = np.linspace(-1.0, 1.0, 5)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid * size, 0.0


def _sdf(shape_type: int, size: np.ndarray, p_local: np.ndarray) -> np.ndarray:
    """Signed distance of local points (..., 3) to a shape [m]."""
    if shape_type == GEOM_SPHERE:
        return np.linalg.norm(p_local, axis=-1) - size[0]
    if shape_type == GEOM_CAPSULE:
        axis_pt = np.zeros_like(p_local)
        axis_pt[..., 2] = np.clip(p_local[..., 2], -size[1], size[1])
        return np.linalg.norm(p_local - axis_pt, axis=-1) - size[0]
    q = np.abs(p_local) - size
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)


def self_colliding_bodies_numpy(
    robot: RobotDescription, body_pos: np.ndarray, body_quat: np.ndarray, margin: float = 0.0
) -> np.ndarray:
    """Fallback self-collision test (render-quality, not physics): shape A touches shape B when a
    sample of A's core (its centre, 9 points on a capsule's axis, a 5x5x5 grid in a box) lies
    within A's radius of B (signed distance sdf_B(p) < r_A + margin), tested both ways.

    Args:
        body_pos: (n, B, 3); body_quat: (n, B, 4). Returns (n, B) bool.
    """
    spos, squat = shape_frames(robot, body_pos, body_quat)
    rot = quat_to_matrix(squat)
    n = body_pos.shape[0]
    out = np.zeros((n, robot.body_count), dtype=bool)

    def touches(a: int, b: int) -> np.ndarray:
        pts, r = _core_samples(int(robot.shape_type[a]), robot.shape_size[a])
        world = spos[:, a, None, :] + np.einsum("nij,kj->nki", rot[:, a], pts)
        local = np.einsum("nji,nkj->nki", rot[:, b], world - spos[:, b, None, :])
        return (_sdf(int(robot.shape_type[b]), robot.shape_size[b], local) < r + margin).any(axis=-1)

    for a, b in robot.self_collision_pairs():
        ba, bb = int(robot.shape_body[a]), int(robot.shape_body[b])
        hit = touches(a, b) | touches(b, a)
        out[:, ba] |= hit
        out[:, bb] |= hit
    return out
