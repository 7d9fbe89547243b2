"""Ground contact: every collision shape against the plane z = 0, compliant normal force and
anchored Coulomb friction, accumulated as per-body wrenches (one Warp module).

Contact points (body frame, built once from the description by :func:`contact_points`):
sphere -> its centre with radius r; capsule -> the two end-sphere centres (centre +- h * local z)
with radius r; box -> its 8 corners with radius 0. A point touches when its depth
``d = r - z_centre > 0``; the force acts at the sphere's lowest point ``c = p - r e_z``.

Normal (spring-damper on penetration, one per point, clamped so the ground never pulls):
    f_n = max(0, k_n d - c_n v_z)
With k_n = 1e4 N/m and 8 sole corners carrying m g = 159 N, the standing robot sinks
159 / 8e4 = 2.0 mm (< 5 mm). Stability at dt = 4 ms: for the whole robot on 8 corners
omega dt = sqrt(8e4 / 16.2) * 0.004 = 0.28; for the foot pitching about the ankle (armature
0.012 kg m^2, corner levers 0.06 / 0.10 m) omega dt = 0.57, c dt / I = 0.8, both < 2 (the limit of
symplectic Euler), so the contact needs no implicit treatment.

Friction (anchored, "spring to the sticking point"): each touching point keeps a world anchor a,
set where it first touched. The tangential force is a spring-damper to the anchor,
    f_t = -k_t (c - a)_xy - c_t v_xy,
projected on the Coulomb disc |f_t| <= mu f_n. When it slips (|f_t| > mu f_n) the force is clamped
and the anchor is dragged along, a = c + f_t / k_t, so the spring always holds exactly the force it
exerts. At rest the spring returns the point to its anchor: no creep (a regularised
f_t = -mu f_n v / |v| law would drift at rate ~ g / (k slope)) and no sign-flip jitter. While sliding
the force is mu f_n opposing the velocity, so a sliding body decelerates at mu g.

Conventions (match kernels/sim_model.py): body_q is the body frame's world transform; the
velocity of the body frame origin is ``v`` and the angular velocity ``w`` (both world frame), read
from body_qd as (linear, angular); wrenches are (force, torque about the body frame origin) in
the world frame. The helpers ``_body_origin_velocity`` and ``_make_wrench`` are the only places
that know these conventions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import launch
from robotmdm.robot.description import GEOM_BOX, GEOM_CAPSULE, GEOM_SPHERE, RobotDescription


@dataclass(frozen=True)
class ContactParams:
    """Ground contact parameters (per contact point)."""

    stiffness: float = 1.0e4
    """Normal stiffness k_n [N/m]."""
    damping: float = 100.0
    """Normal damping c_n [N s/m]."""
    friction_stiffness: float = 1.0e4
    """Tangential anchor stiffness k_t [N/m]."""
    friction_damping: float = 60.0
    """Tangential damping c_t [N s/m]."""
    margin: float = 0.0
    """Contact flags are set for depth > -margin [m] (forces only for depth > 0)."""


@dataclass(frozen=True)
class ContactPoints:
    """Contact points of all shapes, on the host (numpy) and as Warp arrays."""

    shape_start: np.ndarray
    """First point of each shape, shape (shape_count + 1,), int32 (CSR layout)."""
    point_body: np.ndarray
    """Body of each point, shape (point_count,), int32."""
    point_local: np.ndarray
    """Point (sphere centre or box corner) in the body frame [m], shape (point_count, 3)."""
    point_radius: np.ndarray
    """Radius around the point [m] (0 for box corners), shape (point_count,)."""

    @property
    def point_count(self) -> int:
        return len(self.point_body)


def _quat_rotate_np(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by the (w, x, y, z) quaternion q (numpy, single vector)."""
    w, u = q[0], np.asarray(q[1:])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def contact_points(robot: RobotDescription) -> ContactPoints:
    """Contact points of every collision shape, in the frame of the shape's body."""
    start, body, local, radius = [0], [], [], []
    for s in range(robot.shape_count):
        t, size = int(robot.shape_type[s]), robot.shape_size[s]
        pos, quat = robot.shape_pos[s], robot.shape_quat[s]
        if t == GEOM_SPHERE:
            pts, r = [np.zeros(3)], float(size[0])
        elif t == GEOM_CAPSULE:
            pts, r = [np.array([0.0, 0.0, -size[1]]), np.array([0.0, 0.0, size[1]])], float(size[0])
        elif t == GEOM_BOX:
            signs = [(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
            pts, r = [np.array(sg, dtype=np.float64) * size for sg in signs], 0.0
        else:  # pragma: no cover - description.py admits only these
            raise ValueError(f"shape type {t}")
        for p in pts:
            body.append(int(robot.shape_body[s]))
            local.append(pos + _quat_rotate_np(quat, p))
            radius.append(r)
        start.append(len(body))
    return ContactPoints(
        shape_start=np.array(start, dtype=np.int32),
        point_body=np.array(body, dtype=np.int32),
        point_local=np.array(local, dtype=np.float32),
        point_radius=np.array(radius, dtype=np.float32),
    )


# ----------------------------------------------------------------------------------------------
# conventions
# ----------------------------------------------------------------------------------------------
@wp.func
def _body_origin_velocity(qd: wp.spatial_vector):
    """(v, w): linear velocity of the body frame origin and angular velocity, world frame."""
    return wp.spatial_top(qd), wp.spatial_bottom(qd)


@wp.func
def _make_wrench(force: wp.vec3, torque: wp.vec3):
    """Wrench (force, torque about the body frame origin), world frame."""
    return wp.spatial_vector(force, torque)


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------
@wp.func
def ground_contact_shape(
    worldid: int,
    shapeid: int,
    # Model:
    shape_start: wp.array(dtype=wp.int32),
    point_body: wp.array(dtype=wp.int32),
    point_local: wp.array(dtype=wp.vec3),
    point_radius: wp.array(dtype=wp.float32),
    shape_is_foot: wp.array(dtype=wp.int32),
    shape_friction: wp.array2d(dtype=wp.float32),
    stiffness: float,
    damping: float,
    friction_stiffness: float,
    friction_damping: float,
    margin: float,
    # State in:
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    # State in/out (friction anchors, one per world and point):
    anchor_io: wp.array2d(dtype=wp.vec3),
    anchor_active_io: wp.array2d(dtype=wp.int32),
    # Outputs:
    body_f_ext_out: wp.array2d(dtype=wp.spatial_vector),
    shape_contact_out: wp.array2d(dtype=wp.int32),
    nonfoot_contact_out: wp.array(dtype=wp.int32),
    penetration_out: wp.array(dtype=wp.float32),
):
    """Forces of the contact points of shape ``shapeid`` of world ``worldid`` (added into
    body_f_ext_out), its contact flag, the world's non-foot flag and deepest penetration."""
    mu = shape_friction[worldid % shape_friction.shape[0], shapeid]
    touching = int(0)
    for pointid in range(shape_start[shapeid], shape_start[shapeid + 1]):
        bodyid = point_body[pointid]
        X = body_q_in[worldid, bodyid]
        centre = wp.transform_point(X, point_local[pointid])
        depth = point_radius[pointid] - centre[2]
        if depth > -margin:
            touching = 1
        if depth <= 0.0:
            anchor_active_io[worldid, pointid] = 0
            continue
        wp.atomic_max(penetration_out, worldid, depth)
        # Contact point: the lowest point of the sphere (the corner itself for a box).
        c = centre - wp.vec3(0.0, 0.0, point_radius[pointid])
        v0, w = _body_origin_velocity(body_qd_in[worldid, bodyid])
        vc = v0 + wp.cross(w, c - wp.transform_get_translation(X))
        # Normal: f_n = max(0, k d - c_n v_z).
        fn = wp.max(stiffness * depth - damping * vc[2], 0.0)
        # Friction: spring-damper to the anchor, projected on the Coulomb disc.
        if anchor_active_io[worldid, pointid] == 0:
            anchor_io[worldid, pointid] = c
            anchor_active_io[worldid, pointid] = 1
        a = anchor_io[worldid, pointid]
        ft = wp.vec3(
            -friction_stiffness * (c[0] - a[0]) - friction_damping * vc[0],
            -friction_stiffness * (c[1] - a[1]) - friction_damping * vc[1],
            0.0,
        )
        ft_norm = wp.length(ft)
        ft_max = mu * fn
        if ft_norm > ft_max:
            # Slipping: clamp, drag the anchor so that the spring holds the clamped force.
            ft = ft * (ft_max / wp.max(ft_norm, 1.0e-12))
            anchor_io[worldid, pointid] = wp.vec3(
                c[0] + ft[0] / friction_stiffness, c[1] + ft[1] / friction_stiffness, 0.0
            )
        f = ft + wp.vec3(0.0, 0.0, fn)
        torque = wp.cross(c - wp.transform_get_translation(X), f)
        wp.atomic_add(body_f_ext_out, worldid, bodyid, _make_wrench(f, torque))
    shape_contact_out[worldid, shapeid] = touching
    if touching != 0 and shape_is_foot[shapeid] == 0:
        nonfoot_contact_out[worldid] = 1


@wp.kernel
def ground_contact_kernel(
    # Model:
    shape_start: wp.array(dtype=wp.int32),
    point_body: wp.array(dtype=wp.int32),
    point_local: wp.array(dtype=wp.vec3),
    point_radius: wp.array(dtype=wp.float32),
    shape_is_foot: wp.array(dtype=wp.int32),
    shape_friction: wp.array2d(dtype=wp.float32),
    stiffness: float,
    damping: float,
    friction_stiffness: float,
    friction_damping: float,
    margin: float,
    # State in:
    body_q_in: wp.array2d(dtype=wp.transform),
    body_qd_in: wp.array2d(dtype=wp.spatial_vector),
    # State in/out (friction anchors, one per world and point):
    anchor_io: wp.array2d(dtype=wp.vec3),
    anchor_active_io: wp.array2d(dtype=wp.int32),
    # Outputs:
    body_f_ext_out: wp.array2d(dtype=wp.spatial_vector),
    shape_contact_out: wp.array2d(dtype=wp.int32),
    nonfoot_contact_out: wp.array(dtype=wp.int32),
    penetration_out: wp.array(dtype=wp.float32),
):
    """One thread per (world, shape): forces of the shape's contact points, contact flag.

    nonfoot_contact_out and penetration_out (max depth per world) must be zeroed before launch.
    """
    worldid, shapeid = wp.tid()
    ground_contact_shape(
        worldid, shapeid, shape_start, point_body, point_local, point_radius, shape_is_foot, shape_friction, stiffness,
        damping, friction_stiffness, friction_damping, margin, body_q_in, body_qd_in, anchor_io, anchor_active_io,
        body_f_ext_out, shape_contact_out, nonfoot_contact_out, penetration_out,
    )  # fmt: skip


def _foot_bodies(robot: RobotDescription) -> np.ndarray:
    """The feet, or none for a description without 'left_foot'/'right_foot' (test bodies)."""
    if "left_foot" in robot.body_names and "right_foot" in robot.body_names:
        return robot.foot_bodies
    return np.zeros(0, dtype=np.int64)


class GroundContact:
    """Ground contact for ``world_count`` worlds of one robot: buffers and the launch.

    Usage, once per physics step, after body_f_ext has been zeroed and body_q / body_qd are
    current::

        contact.apply(body_q, body_qd, body_f_ext, friction)
    """

    def __init__(
        self,
        robot: RobotDescription,
        world_count: int,
        device=None,
        params: ContactParams | None = None,
    ):
        self.robot = robot
        self.world_count = int(world_count)
        self.device = wp.get_device(device)
        self.params = params or ContactParams()
        pts = contact_points(robot)
        self.points = pts
        feet = set(int(b) for b in _foot_bodies(robot))
        is_foot = np.array([int(int(b) in feet) for b in robot.shape_body], dtype=np.int32)
        d = self.device
        W, S, P = self.world_count, robot.shape_count, pts.point_count
        # Model:
        self.shape_start = wp.array(pts.shape_start, dtype=wp.int32, device=d)
        self.point_body = wp.array(pts.point_body, dtype=wp.int32, device=d)
        self.point_local = wp.array(pts.point_local, dtype=wp.vec3, device=d)
        self.point_radius = wp.array(pts.point_radius, dtype=wp.float32, device=d)
        self.shape_is_foot = wp.array(is_foot, dtype=wp.int32, device=d)
        self.default_friction = wp.array(
            np.asarray(robot.shape_friction, dtype=np.float32)[None], dtype=wp.float32, device=d
        )
        # State:
        self.anchor = wp.zeros((W, P), dtype=wp.vec3, device=d)
        """Friction anchors [m], shape (world_count, point_count)."""
        self.anchor_active = wp.zeros((W, P), dtype=wp.int32, device=d)
        """1 where the point touched at the previous step, shape (world_count, point_count)."""
        # Outputs:
        self.shape_contact = wp.zeros((W, S), dtype=wp.int32, device=d)
        """1 where a shape touches the ground, shape (world_count, shape_count)."""
        self.nonfoot_contact = wp.zeros(W, dtype=wp.int32, device=d)
        """1 where any shape not on a foot touches the ground, shape (world_count,)."""
        self.penetration = wp.zeros(W, dtype=wp.float32, device=d)
        """Deepest penetration at the last step [m], shape (world_count,)."""

    def apply(self, body_q, body_qd, body_f_ext, friction=None) -> None:
        """Accumulate contact wrenches into body_f_ext (W, B) and refresh the contact flags.

        friction: Coulomb coefficient per world and shape, shape (world_count, shape_count) or
        (1, shape_count) (``model.shape_friction``); default: the MJCF's shape friction.
        """
        p = self.params
        self.nonfoot_contact.zero_()
        self.penetration.zero_()
        launch(
            ground_contact_kernel,
            dim=(self.world_count, self.robot.shape_count),
            inputs=[
                self.shape_start,
                self.point_body,
                self.point_local,
                self.point_radius,
                self.shape_is_foot,
                friction if friction is not None else self.default_friction,
                p.stiffness,
                p.damping,
                p.friction_stiffness,
                p.friction_damping,
                p.margin,
                body_q,
                body_qd,
                self.anchor,
                self.anchor_active,
            ],
            outputs=[body_f_ext, self.shape_contact, self.nonfoot_contact, self.penetration],
            device=self.device,
        )

    def reset_worlds(self, world_mask) -> None:
        """Forget the friction anchors of the worlds where world_mask (W,) int32 is non-zero."""
        launch(
            _reset_anchor_kernel,
            dim=(self.world_count, self.points.point_count),
            inputs=[world_mask],
            outputs=[self.anchor_active, self.shape_contact],
            device=self.device,
        )


@wp.kernel
def _reset_anchor_kernel(
    # Inputs:
    world_mask: wp.array(dtype=wp.int32),
    # Outputs:
    anchor_active_out: wp.array2d(dtype=wp.int32),
    shape_contact_out: wp.array2d(dtype=wp.int32),
):
    worldid, pointid = wp.tid()
    if world_mask[worldid] == 0:
        return
    anchor_active_out[worldid, pointid] = 0
    if pointid < shape_contact_out.shape[1]:
        shape_contact_out[worldid, pointid] = 0
