"""Headless renderer: silhouettes where FK puts the bodies, collision highlight, ghost, video files."""

import dataclasses

import numpy as np
import pytest
from conftest import warp_devices

from robotmdm.render.camera import follow_cameras, look_at, project, smooth_track
from robotmdm.render.raycast import render_images
from robotmdm.render.scene import (
    build_scene,
    self_colliding_bodies,
    self_colliding_bodies_numpy,
)
from robotmdm.render.video import (
    RenderConfig,
    contact_sheet,
    grid,
    render_frames,
    video_frame_count,
    write_video,
)
from robotmdm.robot.kinematics import forward_kinematics, shape_frames
from robotmdm.robot.motion import MotionStates

W, H = 160, 96


def pose(robot, n=1, **angles) -> MotionStates:
    jp = np.tile(robot.default_joint_pos, (n, 1)).astype(np.float64)
    for name, value in angles.items():
        jp[:, robot.joint_names.index(name)] = value
    return MotionStates(
        root_pos=np.tile(robot.default_root_pos, (n, 1)),
        root_quat=np.tile(robot.default_root_quat, (n, 1)),
        joint_pos=jp,
        joint_vel=np.zeros_like(jp),
        fps=30.0,
    )


def colliding_pose(robot) -> MotionStates:
    # Left arm swung inwards through the chest.
    return pose(robot, left_shoulder_roll=-1.2)


def test_camera_project_inverts_pixel_rays():
    cams = look_at(np.array([[2.0, 1.0, 0.8]]), np.array([[0.0, 0.0, 0.4]]))
    px, py, depth = 37.0, 61.0, 1.7
    t = np.tan(0.5 * cams.fov_y)
    sx, sy = (2 * (px + 0.5) / W - 1) * t * W / H, (1 - 2 * (py + 0.5) / H) * t
    d = cams.forward[0] + sx * cams.right[0] + sy * cams.up[0]
    point = cams.eye[0] + depth * d
    np.testing.assert_allclose(project(cams, 0, point[None], W, H)[0], [px, py, depth], atol=1e-9)
    np.testing.assert_allclose(project(cams, 0, np.array([[0.0, 0.0, 0.4]]), W, H)[0, :2], [W / 2 - 0.5, H / 2 - 0.5])


def test_follow_camera_tracks_without_lag():
    n, fps = 90, 30.0
    root = np.zeros((n, 3))
    root[:, 0] = 0.8 * np.arange(n) / fps
    np.testing.assert_allclose(smooth_track(root, fps, 0.5)[30:60], root[30:60], atol=0.01)
    cams = follow_cameras(root, fps, distance=2.0, azimuth_deg=90.0, elevation_deg=0.0, target_height=0.4)
    np.testing.assert_allclose(cams.eye[45], [root[45, 0], 2.0, 0.4], atol=0.01)


@pytest.mark.parametrize("device", warp_devices())
def test_silhouette_where_fk_puts_the_bodies(robot, device):
    states = pose(robot, left_shoulder_pitch=-1.0, right_knee=0.8, right_hip_pitch=-0.6)
    scene = build_scene(robot, states)
    cams = follow_cameras(states.root_pos, states.fps, distance=1.8)
    images, ids = render_images(scene, cams, W, H, device=device, with_ids=True)
    hidden = dataclasses.replace(scene, shape_pos=scene.shape_pos - np.array([0.0, 0.0, 100.0]))
    empty, empty_ids = render_images(hidden, cams, W, H, device=device, with_ids=True)
    assert (empty_ids == -1).all()

    bpos, bquat = forward_kinematics(robot, states.root_pos, states.root_quat, states.joint_pos)
    spos, _ = shape_frames(robot, bpos, bquat)
    for name in ["chest", "pelvis", "left_hand", "left_forearm", "right_shank", "left_thigh"]:
        s = robot.shape_names.index(name)
        u, v, _ = project(cams, 0, spos[0, s][None], W, H)[0]
        x, y = int(round(u)), int(round(v))
        assert ids[0, y, x] >= 0, name
        assert ids[0, y, x] in np.flatnonzero(robot.shape_body == robot.shape_body[s]) or name in ("pelvis",)
        assert np.abs(images[0, y, x].astype(int) - empty[0, y, x]).sum() > 30, name
    # Every robot pixel lies inside the projection of the shapes' bounding spheres.
    r = scene.bounding_radius()
    proj = project(cams, 0, spos[0], W, H)
    f = 0.5 * H / np.tan(0.5 * cams.fov_y)
    lo = (proj[:, :2] - (r * f / proj[:, 2])[:, None]).min(axis=0) - 1
    hi = (proj[:, :2] + (r * f / proj[:, 2])[:, None]).max(axis=0) + 1
    yy, xx = np.nonzero(ids[0] >= 0)
    assert xx.min() >= lo[0] and xx.max() <= hi[0] and yy.min() >= lo[1] and yy.max() <= hi[1]
    assert 100 < yy.size < 0.5 * W * H
    # Far from the robot (and its shadow): exactly the background.
    for y, x in [(2, 2), (2, W - 3), (H - 3, 2), (H - 3, W - 3)]:
        assert (images[0, y, x] == empty[0, y, x]).all()
    # The shadow falls on the ground somewhere: darker ground pixels that show no shape.
    ground = ids[0] == -1
    assert (images[0][ground].astype(int).sum(-1) < empty[0][ground].astype(int).sum(-1) - 30).any()


def test_collision_detection_flags_only_colliding_bodies(robot):
    neutral = self_colliding_bodies(robot, pose(robot))
    assert not neutral.any()
    hit = self_colliding_bodies(robot, colliding_pose(robot))[0]
    assert {robot.body_names[b] for b in np.flatnonzero(hit)} == {"torso", "left_forearm"}
    # The render-side fallback agrees on both poses.
    for states in (pose(robot), colliding_pose(robot)):
        bpos, bquat = forward_kinematics(robot, states.root_pos, states.root_quat, states.joint_pos)
        np.testing.assert_array_equal(
            self_colliding_bodies_numpy(robot, bpos, bquat), self_colliding_bodies(robot, states)
        )


def _red(images):
    im = images.astype(int)
    return (im[..., 0] > 50) & (im[..., 1] < 0.45 * im[..., 0]) & (im[..., 2] < 0.45 * im[..., 0])


def test_highlight_only_on_colliding_bodies(robot):
    config = RenderConfig(width=W, height=H, caption=False, camera_azimuth=0.0)
    neutral, _ = render_frames(pose(robot), config, robot=robot, with_ids=True)
    assert not _red(neutral).any()
    images, ids = render_frames(colliding_pose(robot), config, robot=robot, with_ids=True)
    red = _red(images[0])
    shown_body = np.where(ids[0] >= 0, robot.shape_body[np.maximum(ids[0], 0)], -1)
    colliding = np.isin(shown_body, [robot.body_index("torso"), robot.body_index("left_forearm")])
    assert red[colliding].mean() > 0.9
    assert not red[~colliding].any()


def test_ghost_is_translucent_and_beside(robot):
    config = RenderConfig(width=W, height=H, caption=False, ghost_offset=(0.0, 0.6, 0.0), camera_azimuth=0.0)
    alone = render_frames(pose(robot), dataclasses.replace(config, ghost_offset=(0, 0, 0)), robot=robot)
    images, ids = render_frames(pose(robot), config, ghost=pose(robot), robot=robot, with_ids=True)
    ghost = ids[0] >= robot.shape_count
    assert ghost.sum() > 50
    # The character's own pixels are unchanged, the ghost's are a blend of ghost and background.
    own = (ids[0] >= 0) & (ids[0] < robot.shape_count)
    assert (images[0][own] == alone[0][own]).mean() > 0.95
    assert (np.abs(images[0][ghost].astype(int) - alone[0][ghost]).sum(-1) > 10).mean() > 0.9


def test_caption_is_drawn(robot):
    config = RenderConfig(width=W, height=H, highlight_collisions=False)
    with_caption = render_frames(pose(robot), config, robot=robot)
    without = render_frames(pose(robot), dataclasses.replace(config, caption=False), robot=robot)
    diff = np.abs(with_caption.astype(int) - without).sum(-1)[0]
    assert diff[H // 2 :].sum() > 0 and diff[: H // 2].sum() == 0


def test_video_has_every_frame(tmp_path):
    frames = np.zeros((12, 48, 64, 3), dtype=np.uint8)
    frames[:, :, :, 0] = np.arange(12)[:, None, None] * 20
    out = tmp_path / "clip.mp4"
    fourcc = write_video(frames, out, fps=30)
    assert fourcc in ("avc1", "mp4v")
    assert video_frame_count(out) == 12
    assert not list(tmp_path.glob("*.tmp*"))


def test_grid_and_contact_sheet_layout():
    a = np.zeros((5, 60, 30, 3), dtype=np.uint8)
    b = np.full((3, 60, 30, 3), 100, dtype=np.uint8)
    g = grid([a, b, a], labels=["A", "B", "C"], columns=2)
    assert g.shape == (5, 120, 60, 3)
    assert (g[4, 40:60, 30:60] == 100).all()  # the shorter clip holds its last frame
    assert (g[4, :20, 30:60] != 100).any()  # its label band
    assert (g[:, 60:, 30:] == 255).all()  # the empty cell stays white
    sheet = contact_sheet(a[:4], gap=2)
    assert sheet.shape == (60, 4 * 30 + 3 * 2, 3)
