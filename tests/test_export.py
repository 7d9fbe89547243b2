"""USD and CSV export, and the render / export CLI end to end (including bad inputs)."""

import csv

import numpy as np
import pytest

import cli
from robotmdm.render.csv_export import csv_header, joint_table
from robotmdm.render.scene import body_frames
from robotmdm.render.usd_export import export_usd, read_usd_body_positions
from robotmdm.render.video import video_frame_count
from robotmdm.robot.motion import Motion, MotionStates, joint_velocities
from robotmdm.robot.rotations import quat_from_rotvec


def moving_states(n=24, fps=30.0, seed=0) -> MotionStates:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    joint_pos = 0.4 * np.sin(t[:, None] * rng.uniform(1, 4, 20) + rng.uniform(0, 6, 20))
    root_pos = np.stack([0.5 * t, 0.1 * np.sin(t), 0.5 + 0.01 * np.cos(3 * t)], axis=-1)
    root_rot = np.stack([0.05 * np.sin(2 * t), 0.03 * t, 0.4 * t], axis=-1)
    return MotionStates(root_pos, quat_from_rotvec(root_rot), joint_pos, joint_velocities(joint_pos, fps), fps)


@pytest.fixture
def motion_file(tmp_path):
    m = Motion.from_states(moving_states(), texts=["a robot walks and turns"], meta={"model": "test"})
    return m.save(tmp_path / "walk.npz")


@pytest.mark.parametrize("ext", [".usda", ".usd"])
def test_usd_round_trip_matches_fk(robot, tmp_path, ext):
    from pxr import Usd, UsdGeom

    states = moving_states()
    out = export_usd(states, tmp_path / f"m{ext}", robot=robot, texts=["hello"], meta={"k": 1}, rig="xform")
    bpos, _ = body_frames(robot, states)
    back = read_usd_body_positions(out, robot)
    assert back.shape == bpos.shape
    assert np.abs(back - bpos).max() < 1e-5

    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == states.fps
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, states.n_frames - 1)
    data = stage.GetRootLayer().customLayerData
    assert list(data["robotmdm:texts"]) == ["hello"] and '"k": 1' in data["robotmdm:meta"]
    root = stage.GetPrimAtPath("/Robot")
    assert list(root.GetAttribute("robotmdm:jointNames").Get()) == robot.joint_names
    q = np.array(root.GetAttribute("robotmdm:jointPositions").Get(Usd.TimeCode(5)))
    np.testing.assert_allclose(q, states.joint_pos[5], atol=1e-12)
    kinds = {p.GetTypeName() for p in stage.Traverse()}
    assert {"Xform", "Sphere", "Capsule", "Cube"} <= kinds
    # A box is a size-2 cube scaled to its half extents: its world bound matches the box.
    foot = robot.shape_names.index("left_foot")
    cube = stage.GetPrimAtPath(
        "/Robot/torso/left_hip_yaw_link/left_hip_roll_link/left_thigh/left_shank/left_foot/geom_left_foot"
    )
    assert cube.IsValid()
    bound = UsdGeom.Imageable(cube).ComputeLocalBound(Usd.TimeCode(0), UsdGeom.Tokens.default_).ComputeAlignedRange()
    np.testing.assert_allclose(np.array(bound.GetSize()), 2 * robot.shape_size[foot], atol=1e-6)


@pytest.mark.parametrize("ext", [".usda", ".usdc"])
def test_usdskel_round_trip_joint_angles(robot, tmp_path, ext):
    from pxr import Usd, UsdSkel

    from robotmdm.render.usd_export import read_usd_skeleton, skeleton_joint_tokens

    states = moving_states()
    out = export_usd(states, tmp_path / f"skel{ext}", robot=robot, texts=["hello"])
    back = read_usd_skeleton(out, robot)
    # Joint angles from the SkelAnimation's (float32) rotations, root from its translations.
    assert np.abs(back["joint_pos"] - states.joint_pos).max() < 1e-5
    assert np.abs(back["root_pos"] - states.root_pos).max() < 1e-5
    dots = np.abs((back["root_quat"] * states.root_quat).sum(-1))
    assert np.abs(dots - 1.0).max() < 1e-6
    # Joint world transforms through UsdSkel's own query match the FK.
    bpos, _ = body_frames(robot, states)
    assert np.abs(back["body_pos"] - bpos).max() < 1e-5
    assert np.abs(read_usd_body_positions(out, robot) - bpos).max() < 1e-5

    stage = Usd.Stage.Open(str(out))
    assert stage.GetDefaultPrim().GetTypeName() == "SkelRoot"
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Robot/Skeleton"))
    assert list(skel.GetJointsAttr().Get()) == skeleton_joint_tokens(robot)
    hinge = list(skel.GetPrim().GetAttribute("robotmdm:hingeNames").Get())
    assert hinge == ["root", *robot.joint_names]
    # Every collision shape is a mesh bound to the skeleton, and skinning it at a frame moves it
    # with its body: its points at frame 10 = the body's motion applied to the bind-pose points.
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetDefaultPrim())
    cache.Populate(root, Usd.TraverseInstanceProxies())
    bindings = cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies())
    assert len(bindings) == 1 and len(bindings[0].GetSkinningTargets()) == robot.shape_count
    query = cache.GetSkelQuery(skel)
    xforms = query.ComputeSkinningTransforms(Usd.TimeCode(10))
    target = bindings[0].GetSkinningTargets()[robot.shape_names.index("left_foot")]
    points = target.GetPrim().GetAttribute("points").Get()
    assert target.ComputeSkinnedPoints(xforms, points, Usd.TimeCode(10))
    from robotmdm.robot.kinematics import shape_frames

    bpos, bquat = body_frames(robot, states)
    shape_pos, _ = shape_frames(robot, bpos, bquat)
    centre = np.array(points, dtype=np.float64).mean(0)  # the box's 8 corners
    assert np.linalg.norm(centre - shape_pos[10, robot.shape_names.index("left_foot")]) < 1e-5


def test_csv_columns_and_rate(robot, tmp_path):
    states = moving_states(n=31)  # exactly 1 s at 30 fps
    table = joint_table(states, 50.0)
    assert table.shape == (51, 41)
    np.testing.assert_allclose(np.diff(table[:, 0]), 0.02)
    t_in = np.arange(31) / 30.0
    np.testing.assert_allclose(table[:, 1], np.interp(table[:, 0], t_in, states.joint_pos[:, 0]))
    np.testing.assert_allclose(table[:, 2], np.interp(table[:, 0], t_in, states.joint_vel[:, 0]))
    header = csv_header(robot)
    assert header[:3] == ["time_s", f"{robot.joint_names[0]}_pos_rad", f"{robot.joint_names[0]}_vel_rad_s"]


def test_cli_end_to_end(motion_file, tmp_path, capsys):
    small = ["--width", "64", "--height", "40"]
    mp4 = tmp_path / "out" / "walk.mp4"
    assert cli.main(["render", "--motion", str(motion_file), "--out", str(mp4), *small]) == 0
    assert video_frame_count(mp4) == 24
    assert cli.main(["render", "--motion", str(motion_file), "--out", str(mp4), "--fps", "15", *small]) == 0
    assert video_frame_count(mp4) == 12
    still = tmp_path / "still.png"
    assert cli.main(["render", "--motion", str(motion_file), "--out", str(still), "--frame", "3", *small]) == 0
    import cv2

    assert cv2.imread(str(still)).shape == (40, 64, 3)
    sheet = tmp_path / "sheet.png"
    assert cli.main(["render", "--motion", str(motion_file), "--out", str(sheet), "--sheet", "3", *small]) == 0
    assert cv2.imread(str(sheet)).shape == (40, 3 * 64 + 2 * 4, 3)
    ghost = tmp_path / "ghost.mp4"
    args = ["--ghost", str(motion_file), "--ghost-offset", "0.5", "--no-highlight"]
    assert cli.main(["render", "--motion", str(motion_file), "--out", str(ghost), *small, *args]) == 0

    usd = tmp_path / "walk.usda"
    assert cli.main(["export-usd", "--motion", str(motion_file), "--out", str(usd)]) == 0
    from pxr import Usd

    stage = Usd.Stage.Open(str(usd))
    texts = stage.GetRootLayer().customLayerData["robotmdm:texts"]
    assert list(texts) == ["a robot walks and turns"]

    out_csv = tmp_path / "walk.csv"
    assert cli.main(["export-csv", "--motion", str(motion_file), "--out", str(out_csv), "--rate", "100"]) == 0
    with open(out_csv) as f:
        rows = list(csv.reader(f))
    assert rows[0][0] == "time_s" and len(rows[0]) == 41
    assert len(rows) - 1 == int(np.floor(23 / 30 * 100 + 1e-9)) + 1
    capsys.readouterr()


@pytest.mark.parametrize(
    "argv",
    [
        ["render", "--motion", "{missing}", "--out", "{tmp}/a.mp4"],
        ["render", "--motion", "{motion}", "--out", "{tmp}/a.gif"],
        ["render", "--motion", "{motion}", "--out", "{tmp}/a.png", "--frame", "999"],
        ["render", "--motion", "{motion}", "--out", "{tmp}/a.mp4", "--width", "0"],
        ["export-usd", "--motion", "{missing}", "--out", "{tmp}/a.usda"],
        ["export-usd", "--motion", "{motion}", "--out", "{tmp}/a.obj"],
        ["export-csv", "--motion", "{missing}", "--out", "{tmp}/a.csv"],
        ["export-csv", "--motion", "{motion}", "--out", "{tmp}/a.txt"],
        ["export-csv", "--motion", "{motion}", "--out", "{tmp}/a.csv", "--rate", "0"],
    ],
)
def test_cli_bad_inputs_exit_2_with_one_line(argv, motion_file, tmp_path, capsys):
    fill = {"missing": str(tmp_path / "nope.npz"), "motion": str(motion_file), "tmp": str(tmp_path)}
    code = cli.main([a.format(**fill) for a in argv])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("robotmdm: error:") and len(err.splitlines()) == 1, err
    assert not list(tmp_path.glob("a.*"))
