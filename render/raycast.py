"""Warp ray caster for the robot's analytic collision shapes (CPU and CUDA).

One thread per (frame, pixel). Each thread casts a primary ray, intersects it exactly with every
shape (sphere, capsule, box; each in its local frame) and with the ground plane z = 0, and shades
the nearest opaque hit with Lambert + ambient under one directional light; a shadow ray towards
the light decides whether the light is visible. The nearest translucent shape (a ghost, alpha < 1)
in front of it is alpha-blended over: c = a c_ghost + (1 - a) c_behind.

Early outs: a ray that misses the bounding sphere of the whole frame's scene skips the shape
loop (most ground and sky pixels); inside it, each shape's own bounding sphere is tested first,
and shapes whose bounding sphere starts behind the nearest hit so far are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import resolve_device
from robotmdm.render.camera import Cameras
from robotmdm.render.scene import Scene

_BIG = 1.0e30


@wp.func
def _ray_sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float) -> float:
    """Nearest entry t > 0 of a unit-direction ray into a sphere, or -1."""
    oc = o - c
    b = wp.dot(oc, d)
    cc = wp.dot(oc, oc) - r * r
    h = b * b - cc
    if h < 0.0:
        return -1.0
    t = -b - wp.sqrt(h)
    if t > 1.0e-6:
        return t
    return -1.0


@wp.func
def _bound_enter(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float) -> float:
    """Entry t of a ray into a bounding sphere (clamped to 0 when the origin is inside), or BIG."""
    oc = o - c
    b = wp.dot(oc, d)
    cc = wp.dot(oc, oc) - r * r
    if cc > 0.0 and b > 0.0:
        return 1.0e30
    h = b * b - cc
    if h < 0.0:
        return 1.0e30
    return wp.max(-b - wp.sqrt(h), 0.0)


@wp.func
def _ray_shape(shape_type: int, size: wp.vec3, o: wp.vec3, d: wp.vec3) -> float:
    """Nearest entry t > 0 of a local-frame ray (o, unit d) into a shape centred at the origin, or -1.

    Capsule = cylinder |(x, y)| <= r, |z| <= h united with spheres at z = +-h: the entry into a
    union is the nearest entry into its parts. Box: slab method on the half extents.
    """
    if shape_type == 0:  # sphere
        return _ray_sphere(o, d, wp.vec3(0.0), size[0])
    if shape_type == 1:  # capsule along local z
        r = size[0]
        h = size[1]
        best = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
        # Cylinder: |o_xy + t d_xy|^2 = r^2.
        a = d[0] * d[0] + d[1] * d[1]
        if a > 1.0e-12:
            b = o[0] * d[0] + o[1] * d[1]
            c = o[0] * o[0] + o[1] * o[1] - r * r
            disc = b * b - a * c
            if disc >= 0.0:
                t = (-b - wp.sqrt(disc)) / a
                z = o[2] + t * d[2]
                if t > 1.0e-6 and z >= -h and z <= h:
                    best = t
        t0 = _ray_sphere(o, d, wp.vec3(0.0, 0.0, -h), r)
        if t0 > 0.0 and t0 < best:
            best = t0
        t1 = _ray_sphere(o, d, wp.vec3(0.0, 0.0, h), r)
        if t1 > 0.0 and t1 < best:
            best = t1
        if best < 1.0e29:
            return best
        return -1.0
    # box
    tmin = float(-1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    tmax = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    for k in range(3):
        dk = d[k]
        if wp.abs(dk) < 1.0e-12:
            if o[k] < -size[k] or o[k] > size[k]:
                return -1.0
        else:
            inv = 1.0 / dk
            ta = (-size[k] - o[k]) * inv
            tb = (size[k] - o[k]) * inv
            tmin = wp.max(tmin, wp.min(ta, tb))
            tmax = wp.min(tmax, wp.max(ta, tb))
    if tmax < tmin or tmin <= 1.0e-6:
        return -1.0
    return tmin


@wp.func
def _shape_normal(shape_type: int, size: wp.vec3, p: wp.vec3) -> wp.vec3:
    """Outward unit normal at a local surface point p."""
    if shape_type == 0:
        return wp.normalize(p)
    if shape_type == 1:
        return wp.normalize(p - wp.vec3(0.0, 0.0, wp.clamp(p[2], -size[1], size[1])))
    ax = wp.abs(p[0]) / size[0]
    ay = wp.abs(p[1]) / size[1]
    az = wp.abs(p[2]) / size[2]
    if ax >= ay and ax >= az:
        return wp.vec3(wp.sign(p[0]), 0.0, 0.0)
    if ay >= az:
        return wp.vec3(0.0, wp.sign(p[1]), 0.0)
    return wp.vec3(0.0, 0.0, wp.sign(p[2]))


@wp.func
def _in_shadow(
    shape_type: wp.array(dtype=int),
    shape_size: wp.array(dtype=wp.vec3),
    shape_radius: wp.array(dtype=float),
    shape_pos: wp.array2d(dtype=wp.vec3),
    shape_rot: wp.array2d(dtype=wp.mat33),
    shape_rgba: wp.array2d(dtype=wp.vec4),
    scene_center: wp.vec3,
    scene_radius: float,
    frameid: int,
    o: wp.vec3,
    d: wp.vec3,
) -> bool:
    """Does the ray (o, d) hit any opaque shape (alpha >= 1)?"""
    if _bound_enter(o, d, scene_center, scene_radius) >= 1.0e29:
        return False
    for s in range(shape_type.shape[0]):
        if shape_rgba[frameid, s][3] < 0.999:
            continue
        c = shape_pos[frameid, s]
        if _bound_enter(o, d, c, shape_radius[s]) >= 1.0e29:
            continue
        rt = wp.transpose(shape_rot[frameid, s])
        if _ray_shape(shape_type[s], shape_size[s], rt * (o - c), rt * d) > 0.0:
            return True
    return False


@wp.kernel
def render_kernel(
    # Model:
    shape_type: wp.array(dtype=int),
    shape_size: wp.array(dtype=wp.vec3),
    shape_radius: wp.array(dtype=float),
    # State in:
    shape_pos_in: wp.array2d(dtype=wp.vec3),
    shape_rot_in: wp.array2d(dtype=wp.mat33),
    shape_rgba_in: wp.array2d(dtype=wp.vec4),
    scene_center_in: wp.array(dtype=wp.vec3),
    scene_radius_in: wp.array(dtype=float),
    # Inputs:
    cam_eye_in: wp.array(dtype=wp.vec3),
    cam_fwd_in: wp.array(dtype=wp.vec3),
    cam_right_in: wp.array(dtype=wp.vec3),
    cam_up_in: wp.array(dtype=wp.vec3),
    tan_half_fov: float,
    light_dir: wp.vec3,
    ambient: float,
    checker_size: float,
    ground_a: wp.vec3,
    ground_b: wp.vec3,
    sky_top: wp.vec3,
    sky_horizon: wp.vec3,
    fog_distance: float,
    write_ids: int,
    # Outputs:
    image_out: wp.array4d(dtype=wp.uint8),
    ids_out: wp.array3d(dtype=int),
):
    frameid, py, px = wp.tid()
    height = image_out.shape[1]
    width = image_out.shape[2]
    aspect = float(width) / float(height)
    sx = (2.0 * (float(px) + 0.5) / float(width) - 1.0) * tan_half_fov * aspect
    sy = (1.0 - 2.0 * (float(py) + 0.5) / float(height)) * tan_half_fov
    o = cam_eye_in[frameid]
    d = wp.normalize(cam_fwd_in[frameid] + sx * cam_right_in[frameid] + sy * cam_up_in[frameid])
    center = scene_center_in[frameid]
    radius = scene_radius_in[frameid]

    # Primary ray: nearest opaque and nearest translucent shape.
    t_op = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    s_op = int(-1)  # noqa: UP018 (a Warp dynamic variable)
    t_tr = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    s_tr = int(-1)  # noqa: UP018 (a Warp dynamic variable)
    if _bound_enter(o, d, center, radius) < 1.0e29:
        for s in range(shape_type.shape[0]):
            c = shape_pos_in[frameid, s]
            enter = _bound_enter(o, d, c, shape_radius[s])
            opaque = shape_rgba_in[frameid, s][3] >= 0.999
            if (opaque and enter >= t_op) or ((not opaque) and enter >= wp.min(t_tr, t_op)):
                continue
            rt = wp.transpose(shape_rot_in[frameid, s])
            t = _ray_shape(shape_type[s], shape_size[s], rt * (o - c), rt * d)
            if t > 0.0:
                if opaque:
                    if t < t_op:
                        t_op = t
                        s_op = s
                elif t < t_tr:
                    t_tr = t
                    s_tr = s

    t_ground = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    if d[2] < -1.0e-6 and o[2] > 0.0:
        t_ground = -o[2] / d[2]

    # Sky: a vertical gradient.
    k_sky = wp.clamp(d[2] * 2.0, 0.0, 1.0)
    sky = sky_horizon + k_sky * (sky_top - sky_horizon)
    color = sky
    t_front = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable)
    if s_op >= 0 or t_ground < 1.0e29:
        p = wp.vec3(0.0)
        n = wp.vec3(0.0, 0.0, 1.0)
        base = wp.vec3(0.0)
        fog = float(0.0)  # noqa: UP018 (a Warp dynamic variable)
        if s_op >= 0 and t_op < t_ground:
            t_front = t_op
            p = o + t_op * d
            rot = shape_rot_in[frameid, s_op]
            c = shape_pos_in[frameid, s_op]
            n = rot * _shape_normal(shape_type[s_op], shape_size[s_op], wp.transpose(rot) * (p - c))
            rgba = shape_rgba_in[frameid, s_op]
            base = wp.vec3(rgba[0], rgba[1], rgba[2])
        else:
            t_front = t_ground
            p = o + t_ground * d
            cell = int(wp.floor(p[0] / checker_size)) + int(wp.floor(p[1] / checker_size))
            base = ground_a
            if cell % 2 != 0:
                base = ground_b
            # Distance fog hides the checker's aliasing near the horizon.
            fog = wp.clamp(t_ground / fog_distance, 0.0, 1.0)
            fog = fog * fog
        # Lambert + ambient: c = base (ambient + (1 - ambient) max(n . l, 0) visible).
        lambert = wp.max(wp.dot(n, light_dir), 0.0)
        if lambert > 0.0:
            if _in_shadow(
                shape_type,
                shape_size,
                shape_radius,
                shape_pos_in,
                shape_rot_in,
                shape_rgba_in,
                center,
                radius,
                frameid,
                p + 1.0e-4 * n,
                light_dir,
            ):
                lambert = 0.0
        color = base * (ambient + (1.0 - ambient) * lambert)
        color = color + fog * (sky - color)

    shown = s_op
    if t_op >= t_ground:
        shown = -1
    if s_tr >= 0 and t_tr < t_front:
        # Translucent ghost over whatever lies behind it (no shadow test for the ghost).
        p = o + t_tr * d
        rot = shape_rot_in[frameid, s_tr]
        c = shape_pos_in[frameid, s_tr]
        n = rot * _shape_normal(shape_type[s_tr], shape_size[s_tr], wp.transpose(rot) * (p - c))
        rgba = shape_rgba_in[frameid, s_tr]
        ghost = wp.vec3(rgba[0], rgba[1], rgba[2]) * (ambient + (1.0 - ambient) * wp.max(wp.dot(n, light_dir), 0.0))
        color = rgba[3] * ghost + (1.0 - rgba[3]) * color
        shown = s_tr

    for k in range(3):
        image_out[frameid, py, px, k] = wp.uint8(int(wp.clamp(color[k], 0.0, 1.0) * 255.0 + 0.5))
    if write_ids != 0:
        ids_out[frameid, py, px] = shown


@dataclass
class Lighting:
    """Light, ground and sky of the renderer. Colours RGB in [0, 1]."""

    light_azimuth_deg: float = 135.0
    """Direction towards the sun about +z, 0 = +x [deg]."""
    light_elevation_deg: float = 55.0
    """Sun elevation above the ground [deg]."""
    ambient: float = 0.35
    """Ambient fraction of the lighting (0..1)."""
    checker_size: float = 0.5
    """Ground checker cell size [m]."""
    ground_a: tuple[float, float, float] = (0.82, 0.82, 0.80)
    """First checker colour."""
    ground_b: tuple[float, float, float] = (0.62, 0.63, 0.64)
    """Second checker colour."""
    sky_top: tuple[float, float, float] = (0.55, 0.70, 0.90)
    """Sky colour at the zenith."""
    sky_horizon: tuple[float, float, float] = (0.88, 0.91, 0.95)
    """Sky colour at the horizon (and of the distance fog)."""
    fog_distance: float = 25.0
    """Distance at which the ground has faded into the horizon colour [m]."""

    def light_dir(self) -> np.ndarray:
        az, el = np.radians(self.light_azimuth_deg), np.radians(self.light_elevation_deg)
        return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def scene_bounds(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Bounding sphere of all shapes per frame: centres (n, 3) and radii (n,) [m]."""
    r = scene.bounding_radius()
    lo = (scene.shape_pos - r[:, None]).min(axis=1)
    hi = (scene.shape_pos + r[:, None]).max(axis=1)
    center = 0.5 * (lo + hi)
    radius = (np.linalg.norm(scene.shape_pos - center[:, None], axis=-1) + r).max(axis=1)
    return center, radius * 1.0001 + 1e-4


def render_images(
    scene: Scene,
    cams: Cameras,
    width: int,
    height: int,
    lighting: Lighting | None = None,
    device: str | None = None,
    with_ids: bool = False,
    max_pixels_per_launch: int = 8_000_000,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Ray cast every frame of ``scene`` with its camera.

    Returns:
        images, shape (n, height, width, 3), uint8 RGB; and, when ``with_ids``, the shape index
        seen at each pixel (-1 for ground and sky), shape (n, height, width), int32.
    """
    if cams.n_frames != scene.n_frames:
        raise ValueError(f"{cams.n_frames} cameras for {scene.n_frames} frames")
    lighting = lighting or Lighting()
    device = resolve_device(device)
    n = scene.n_frames
    f32 = np.float32
    shape_type = wp.array(scene.shape_type.astype(np.int32), dtype=int, device=device)
    shape_size = wp.array(scene.shape_size.astype(f32), dtype=wp.vec3, device=device)
    shape_radius = wp.array(scene.bounding_radius().astype(f32) * 1.0001 + 1e-5, dtype=float, device=device)
    center, radius = scene_bounds(scene)
    images = np.empty((n, height, width, 3), dtype=np.uint8)
    ids = np.empty((n, height, width), dtype=np.int32) if with_ids else None
    chunk = max(1, min(n, max_pixels_per_launch // (width * height)))
    light = wp.vec3(*lighting.light_dir().astype(f32))
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        m = sl.stop - sl.start
        image_out = wp.empty((m, height, width, 3), dtype=wp.uint8, device=device)
        ids_out = wp.empty((m, height, width) if with_ids else (1, 1, 1), dtype=int, device=device)
        arr = lambda x, dtype, sl=sl: wp.array(np.ascontiguousarray(x[sl], dtype=f32), dtype=dtype, device=device)
        wp.launch(
            render_kernel,
            dim=(m, height, width),
            inputs=[
                shape_type,
                shape_size,
                shape_radius,
                arr(scene.shape_pos, wp.vec3),
                arr(scene.shape_rot, wp.mat33),
                arr(scene.shape_rgba, wp.vec4),
                arr(center, wp.vec3),
                arr(radius, float),
                arr(cams.eye, wp.vec3),
                arr(cams.forward, wp.vec3),
                arr(cams.right, wp.vec3),
                arr(cams.up, wp.vec3),
                float(np.tan(0.5 * cams.fov_y)),
                light,
                float(lighting.ambient),
                float(lighting.checker_size),
                wp.vec3(*lighting.ground_a),
                wp.vec3(*lighting.ground_b),
                wp.vec3(*lighting.sky_top),
                wp.vec3(*lighting.sky_horizon),
                float(lighting.fog_distance),
                int(with_ids),
            ],
            outputs=[image_out, ids_out],
            device=device,
        )
        images[sl] = image_out.numpy()
        if ids is not None:
            ids[sl] = ids_out.numpy()
    return images, ids
