"""Pinhole cameras for the headless renderer, and a camera that follows the character.

Conventions: world z up. A camera is an eye point and an orthonormal basis (forward, right, up).
Pixel (px, py) (px to the right, py down, centres at +0.5) looks along
    d = normalize(forward + sx * tan(fov_y / 2) * aspect * right + sy * tan(fov_y / 2) * up),
    sx = 2 (px + 0.5) / W - 1,  sy = 1 - 2 (py + 0.5) / H,  aspect = W / H.
:func:`project` is the exact inverse, so tests can find where FK puts a body on the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Cameras:
    """One camera per frame. Lengths [m], angles [rad]."""

    eye: np.ndarray
    """Camera centre, shape (n, 3)."""
    forward: np.ndarray
    """Unit viewing direction, shape (n, 3)."""
    right: np.ndarray
    """Unit image x axis in the world, shape (n, 3)."""
    up: np.ndarray
    """Unit image y axis (upwards) in the world, shape (n, 3)."""
    fov_y: float
    """Vertical field of view [rad]."""

    @property
    def n_frames(self) -> int:
        return int(self.eye.shape[0])

    def __getitem__(self, idx) -> Cameras:
        pick = lambda a: np.atleast_2d(a[idx])
        return Cameras(pick(self.eye), pick(self.forward), pick(self.right), pick(self.up), self.fov_y)


def look_at(eye: np.ndarray, target: np.ndarray, fov_y: float = np.radians(40.0)) -> Cameras:
    """Cameras at ``eye`` (n, 3) looking at ``target`` (n, 3), world z up, no roll."""
    eye = np.atleast_2d(np.asarray(eye, dtype=np.float64))
    target = np.atleast_2d(np.asarray(target, dtype=np.float64))
    fwd = target - eye
    fwd /= np.maximum(np.linalg.norm(fwd, axis=-1, keepdims=True), 1e-12)
    world_up = np.broadcast_to([0.0, 0.0, 1.0], fwd.shape)
    right = np.cross(fwd, world_up)
    norm = np.linalg.norm(right, axis=-1, keepdims=True)
    # Looking straight down or up: any horizontal right axis will do.
    right = np.where(norm > 1e-9, right / np.maximum(norm, 1e-12), [0.0, -1.0, 0.0])
    up = np.cross(right, fwd)
    eye, fwd = np.broadcast_arrays(eye, fwd)
    return Cameras(eye.copy(), fwd.copy(), right, up, float(fov_y))


def smooth_track(x: np.ndarray, fps: float, time_constant_s: float) -> np.ndarray:
    """Zero-phase smoothing of a trajectory (n, k) for the follow camera.

    The straight line from the first to the last sample is kept exactly (so steady walking has no
    lag); the deviation r from it goes through a first-order low-pass filter
    y_i = y_{i-1} + a (r_i - y_{i-1}), a = 1 - exp(-dt / tau), run forwards then backwards so that
    the camera neither lags nor overshoots the character.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if time_constant_s <= 0 or n < 2:
        return x.copy()
    line = x[0] + (x[-1] - x[0]) * (np.arange(n) / (n - 1)).reshape((n,) + (1,) * (x.ndim - 1))
    r = x - line
    a = 1.0 - np.exp(-1.0 / (fps * time_constant_s))
    y = r.copy()
    for i in range(1, n):
        y[i] = y[i - 1] + a * (r[i] - y[i - 1])
    for i in range(n - 2, -1, -1):
        y[i] = y[i + 1] + a * (y[i] - y[i + 1])
    return line + y


def follow_cameras(
    root_pos: np.ndarray,
    fps: float,
    distance: float = 2.2,
    azimuth_deg: float = 45.0,
    elevation_deg: float = 15.0,
    target_height: float = 0.4,
    smoothing_s: float = 0.5,
    fov_y_deg: float = 40.0,
) -> Cameras:
    """Cameras that follow the root: look at the smoothed root (x, y) at ``target_height`` from
    ``distance`` at a fixed world azimuth (0 = from +x, 90 = from +y) and elevation.

    Args:
        root_pos: root positions [m], shape (n, 3).
    """
    root_pos = np.atleast_2d(np.asarray(root_pos, dtype=np.float64))
    target = np.zeros_like(root_pos)
    target[:, :2] = smooth_track(root_pos[:, :2], fps, smoothing_s)
    target[:, 2] = target_height
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    offset = distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(target + offset, target, np.radians(fov_y_deg))


def project(cams: Cameras, frame: int, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """World points (k, 3) -> pixel coordinates (k, 2) (x right, y down) and depth: shape (k, 3)."""
    rel = np.asarray(points, dtype=np.float64) - cams.eye[frame]
    z = rel @ cams.forward[frame]
    t = np.tan(0.5 * cams.fov_y)
    aspect = width / height
    sx = (rel @ cams.right[frame]) / (z * t * aspect)
    sy = (rel @ cams.up[frame]) / (z * t)
    px = 0.5 * (sx + 1.0) * width - 0.5
    py = 0.5 * (1.0 - sy) * height - 0.5
    return np.stack([px, py, z], axis=-1)
