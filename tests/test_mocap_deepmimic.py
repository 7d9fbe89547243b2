"""DeepMimic reader (robot/mocap/deepmimic.py) and `dataset import-deepmimic`, on files the tests write: a
humanoid3d-like character (the real joint names, bone offsets and body shapes of DeepMimic's
data/characters/humanoid3d.txt) and short synthetic clips. References: scipy's rotations (FK), hand
geometry (a 90-degree elbow, a root yaw), the reflection z -> -z of a mirrored clip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import cli
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.errors import InputError
from robotmdm.robot.mocap.deepmimic import (
    deepmimic_forward_kinematics,
    deepmimic_keypoints,
    keypoint_offsets,
    parse_character,
    parse_motion,
    repeat_loop,
    write_deepmimic_motion,
)
from robotmdm.robot.mocap.importer import ImportConfig, caption_key, import_deepmimic
from robotmdm.robot.mocap.keypoints import KP

# name, type, parent, attach (x, y, z) [m]: DeepMimic humanoid3d (x forward, y up, z right).
JOINTS = [
    ("root", "none", -1, (0.0, 0.0, 0.0)),
    ("chest", "spherical", 0, (0.0, 0.236151, 0.0)),
    ("neck", "spherical", 1, (0.0, 0.223894, 0.0)),
    ("right_hip", "spherical", 0, (0.0, 0.0, 0.084887)),
    ("right_knee", "revolute", 3, (0.0, -0.421546, 0.0)),
    ("right_ankle", "spherical", 4, (0.0, -0.40987, 0.0)),
    ("right_shoulder", "spherical", 1, (-0.02405, 0.2435, 0.18311)),
    ("right_elbow", "revolute", 6, (0.0, -0.274788, 0.0)),
    ("right_wrist", "fixed", 7, (0.0, -0.258947, 0.0)),
    ("left_hip", "spherical", 0, (0.0, 0.0, -0.084887)),
    ("left_knee", "revolute", 9, (0.0, -0.421546, 0.0)),
    ("left_ankle", "spherical", 10, (0.0, -0.40987, 0.0)),
    ("left_shoulder", "spherical", 1, (-0.02405, 0.2435, -0.18311)),
    ("left_elbow", "revolute", 12, (0.0, -0.274788, 0.0)),
    ("left_wrist", "fixed", 13, (0.0, -0.258947, 0.0)),
]
NAMES = [j[0] for j in JOINTS]
# body: shape, centre in the joint's frame [m], full extents (Param0/1/2) [m]
BODIES = {
    "root": ("sphere", (0.0, 0.07, 0.0), (0.18, 0.18, 0.18)),
    "chest": ("sphere", (0.0, 0.12, 0.0), (0.22, 0.22, 0.22)),
    "neck": ("sphere", (0.0, 0.175, 0.0), (0.205, 0.205, 0.205)),
    "right_ankle": ("box", (0.045, -0.0225, 0.0), (0.177, 0.055, 0.09)),
    "left_ankle": ("box", (0.045, -0.0225, 0.0), (0.177, 0.055, 0.09)),
}
WIDTH = 44
"""Values per frame: dt, root 3 + 4, 8 spherical joints x 4, 4 revolute x 1, 2 fixed x 0."""


def character_json(joints=JOINTS, bodies=BODIES) -> dict:
    js = [
        {"ID": i, "Name": n, "Type": t, "Parent": p, "AttachX": a[0], "AttachY": a[1], "AttachZ": a[2]}
        for i, (n, t, p, a) in enumerate(joints)
    ]
    bs = [
        {"Name": n, "Shape": s, **dict(zip(("AttachX", "AttachY", "AttachZ"), c)), "Param0": e[0], "Param1": e[1]}
        | {"Param2": e[2]}
        for n, (s, c, e) in bodies.items()
    ]
    return {"Skeleton": {"Joints": js}, "BodyDefs": bs}


def write_character(path: Path, data: dict | None = None) -> Path:
    path.write_text(json.dumps(data or character_json(), indent=1))
    return path


def columns() -> dict[str, slice]:
    """Frame columns of each joint's values."""
    out, col = {"root": slice(4, 8)}, 8
    for n, t, _, _ in JOINTS[1:]:
        w = {"spherical": 4, "revolute": 1, "fixed": 0}[t]
        out[n] = slice(col, col + w)
        col += w
    assert col == WIDTH
    return out


COL = columns()


def rest_frames(n: int, dt: float) -> np.ndarray:
    """n frames of the rest pose, root 0.9 m up, identity rotations."""
    f = np.zeros((n, WIDTH))
    f[:, 0] = dt
    f[-1, 0] = 0.0
    f[:, 2] = 0.9
    for name, t, _, _ in JOINTS:
        if t in ("spherical", "none"):
            f[:, COL[name].start] = 1.0
    return f


def quat_wxyz(axis: str, angle) -> np.ndarray:
    return Rotation.from_euler(axis, np.reshape(angle, (-1, 1))).as_quat()[:, [3, 0, 1, 2]]


def walk_frames(seconds: float = 3.0, fps: float = 30.0, speed: float = 1.0) -> np.ndarray:
    """A synthetic walk along +x (the character's forward): legs and arms swing about z (the lateral axis)."""
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    ph = 2 * np.pi * 0.9 * t
    f = rest_frames(n, 1 / fps)
    f[:, 1] = speed * t
    f[:, 2] = 0.86 + 0.01 * np.cos(2 * ph)
    for side, s in (("left", 1.0), ("right", -1.0)):
        f[:, COL[f"{side}_hip"]] = quat_wxyz("z", 0.35 * s * np.sin(ph))  # + about z: the leg swings forward
        f[:, COL[f"{side}_knee"]] = (-0.1 - 0.6 * np.clip(-s * np.sin(ph + 0.8), 0, None))[:, None]
        f[:, COL[f"{side}_shoulder"]] = quat_wxyz("z", -0.3 * s * np.sin(ph))
        f[:, COL[f"{side}_elbow"]] = 0.3
    return f


def arm_raise_frames(seconds: float = 3.0, fps: float = 30.0) -> np.ndarray:
    """Standing still, the left arm raised forward to shoulder height and back."""
    n = int(round(seconds * fps))
    f = rest_frames(n, 1 / fps)
    f[:, 2] = 0.88
    f[:, COL["left_shoulder"]] = quat_wxyz("z", 1.5 * np.sin(np.pi * np.arange(n) / (n - 1)))
    return f


def mirror_frames(f: np.ndarray) -> np.ndarray:
    """The clip reflected through the character's sagittal plane (z -> -z), left and right swapped:
    positions (x, y, -z); rotations R -> M R M, i.e. quaternions (w, -x, -y, z); angles about z unchanged."""
    m = f.copy()
    m[:, 3] *= -1.0

    def reflect(q):
        return q * np.array([1.0, -1.0, -1.0, 1.0])

    m[:, COL["root"]] = reflect(f[:, COL["root"]])
    for name, t, _, _ in JOINTS[1:]:
        other = name.replace("left", "R").replace("right", "left").replace("R", "right")
        src = f[:, COL[other]]
        m[:, COL[name]] = reflect(src) if t == "spherical" else src
    return m


@pytest.fixture(scope="module")
def skeleton(tmp_path_factory):
    return parse_character(write_character(tmp_path_factory.mktemp("char") / "humanoid3d.txt"))


def motion(tmp_path: Path, frames: np.ndarray, skeleton, name: str = "clip.txt"):
    return parse_motion(write_deepmimic_motion(tmp_path / name, frames), skeleton)


# ----------------------------------------------------------------------------------------------
# reader and FK
# ----------------------------------------------------------------------------------------------
def test_character_is_read(skeleton):
    assert skeleton.names == NAMES and skeleton.frame_width == WIDTH
    assert skeleton.parents.tolist() == [j[2] for j in JOINTS]
    assert skeleton.types[4] == "revolute" and skeleton.types[8] == "fixed"
    off = keypoint_offsets(skeleton)
    np.testing.assert_allclose(off[KP["left_toe"]], [0.045 + 0.177 / 2, -0.0225 - 0.055 / 2, 0.0])
    np.testing.assert_allclose(off[KP["head"]], [0.0, 0.175, 0.0])
    np.testing.assert_allclose(off[KP["pelvis"]], [0.0, 0.07, 0.0])
    assert not off[KP["left_knee"]].any()


def test_fk_rest_pose_and_a_right_angle_elbow(tmp_path, skeleton):
    f = rest_frames(2, 1 / 30)
    f[:, 1:4] = [0.5, 0.9, -0.2]
    f[:, COL["left_elbow"]] = np.pi / 2
    p = deepmimic_forward_kinematics(motion(tmp_path, f, skeleton))
    # rest: each joint at its parent plus its offset
    exp = np.zeros((len(NAMES), 3))
    for j, (_, _, parent, a) in enumerate(JOINTS):
        exp[j] = (exp[parent] if parent >= 0 else np.array([0.5, 0.9, -0.2])) + a
    le, lw = NAMES.index("left_elbow"), NAMES.index("left_wrist")
    # a 90-degree elbow (about z) turns the forearm from straight down to straight forward (+x)
    exp[lw] = exp[le] + [0.258947, 0.0, 0.0]
    np.testing.assert_allclose(p[0], exp, atol=1e-12)
    # keypoints, z up ((x, y, z) -> (z, x, y)): the toe at the front of the sole, the head sphere's centre
    kp, _ = deepmimic_keypoints(motion(tmp_path, f, skeleton))
    ra = exp[NAMES.index("right_ankle")]
    np.testing.assert_allclose(kp[0, KP["right_toe"]], (ra + [0.1335, -0.05, 0.0])[[2, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(kp[0, KP["head"]], (exp[NAMES.index("neck")] + [0, 0.175, 0])[[2, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(kp[0, KP["pelvis"]], [-0.2, 0.5, 0.97], atol=1e-12)


def test_root_yaw_turns_every_joint(tmp_path, skeleton):
    f = rest_frames(2, 1 / 30)
    f[1, COL["root"]] = quat_wxyz("y", np.pi / 2)[0]  # a quarter turn about the up axis
    p = deepmimic_forward_kinematics(motion(tmp_path, f, skeleton))
    rel0, rel1 = p[0] - p[0, 0], p[1] - p[1, 0]
    # R_y(90 deg): (x, y, z) -> (z, y, -x): the right hip (z = +0.085) goes to the front
    np.testing.assert_allclose(rel1, np.stack([rel0[:, 2], rel0[:, 1], -rel0[:, 0]], axis=1), atol=1e-12)
    np.testing.assert_allclose(p[1, NAMES.index("right_hip")] - p[1, 0], [0.084887, 0, 0], atol=1e-12)


def _reference_fk(f: np.ndarray) -> np.ndarray:
    """FK with scipy rotation matrices: R_j = R_p R_local, x_j = x_p + R_p a_j."""
    pos = np.zeros((len(NAMES), 3))
    rot = [None] * len(NAMES)
    for j, (name, t, parent, a) in enumerate(JOINTS):
        c = f[COL[name]] if name in COL else None
        if t in ("spherical", "none"):
            local = Rotation.from_quat(c[[1, 2, 3, 0]]).as_matrix()
        elif t == "revolute":
            local = Rotation.from_euler("z", c[0]).as_matrix()
        else:
            local = np.eye(3)
        if parent < 0:
            pos[j], rot[j] = f[1:4], local
        else:
            pos[j], rot[j] = pos[parent] + rot[parent] @ np.array(a), rot[parent] @ local
    return pos


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_fk_matches_scipy_and_keeps_bone_lengths(seed):
    """Random (unnormalised) quaternions and angles: FK equals the scipy reference, bones keep their offsets."""
    import tempfile

    rng = np.random.default_rng(seed)
    f = rest_frames(3, 1 / 30)
    f[:, 1:4] = rng.normal(size=(3, 3))
    for name, t, _, _ in JOINTS:
        if t in ("spherical", "none"):
            f[:, COL[name]] = rng.normal(size=(3, 4)) * rng.uniform(0.5, 2.0)
        elif t == "revolute":
            f[:, COL[name]] = rng.uniform(-np.pi, np.pi, size=(3, 1))
    with tempfile.TemporaryDirectory() as d:
        sk = parse_character(write_character(Path(d) / "c.txt"))
        p = deepmimic_forward_kinematics(motion(Path(d), f, sk))
    for k in range(3):
        np.testing.assert_allclose(p[k], _reference_fk(f[k]), atol=1e-9)
    parents = [j[2] for j in JOINTS]
    lengths = np.linalg.norm(p[:, 1:] - p[:, parents[1:]], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to([np.linalg.norm(j[3]) for j in JOINTS[1:]], (3, 14)))


def test_keypoints_z_up_left_stays_left_30fps(tmp_path, skeleton):
    m = motion(tmp_path, walk_frames(3.0, fps=60.0), skeleton)
    kp, info = deepmimic_keypoints(m)
    assert m.fps == pytest.approx(60.0) and info["timing"] == "constant" and info["warnings"] == []
    assert kp.shape == (90, 18, 3) and info["source_frames"] == 180  # 2.983 s at 60 Hz -> 90 frames at 30 fps
    pos = deepmimic_forward_kinematics(m)
    # y up -> z up: (x, y, z) -> (z, x, y); 30 fps from 60 Hz takes every second frame exactly
    knee = pos[::2, NAMES.index("left_knee")]
    np.testing.assert_allclose(kp[:, KP["left_knee"]], knee[:, [2, 0, 1]], atol=1e-12)
    assert (kp[:, KP["head"], 2] > kp[:, KP["neck"], 2]).all() and (kp[:, KP["neck"], 2] > kp[:, KP["pelvis"], 2]).all()
    # forward = the walking direction; the performer's left = up x forward
    fwd = kp[-1, KP["pelvis"]] - kp[0, KP["pelvis"]]
    np.testing.assert_allclose(fwd[:2], [0.0, 89 / 30], atol=1e-9)  # DeepMimic's +x is canonical +y
    fwd[2] = 0.0
    left = np.cross([0.0, 0.0, 1.0], fwd / np.linalg.norm(fwd))
    for a, b in (("left_hip", "right_hip"), ("left_shoulder", "right_shoulder"), ("left_ankle", "right_ankle")):
        assert ((kp[:, KP[a]] - kp[:, KP[b]]) @ left > 0.1).all(), a
    # toes in front of the ankles, at the sole; feet on the ground
    toe_fwd = (kp[:, KP["left_toe"]] - kp[:, KP["left_ankle"]]) @ (fwd / np.linalg.norm(fwd))
    assert (toe_fwd > 0.0).all()
    assert kp[:, [KP["left_toe"], KP["right_toe"]], 2].min() == pytest.approx(0.0, abs=0.03)


def test_a_varying_dt_is_resampled_on_the_frame_times(tmp_path, skeleton):
    f = rest_frames(61, 1 / 30)
    f[20, 0] = 2 / 30  # a dropped frame (DeepMimic's roll has one)
    f[:-1, 0] += np.random.default_rng(0).uniform(-0.004, 0.004, 60)
    t = np.concatenate([[0.0], np.cumsum(f[:-1, 0])])
    f[:, 1] = 1.5 * t  # root x linear in time: linear resampling must be exact
    m = motion(tmp_path, f, skeleton)
    kp, info = deepmimic_keypoints(m)
    assert info["timing"] == "varying"
    assert len(kp) == int(np.floor(t[-1] * 30 + 1e-9)) + 1
    np.testing.assert_allclose(kp[:, KP["pelvis"], 1], 1.5 * np.arange(len(kp)) / 30, atol=1e-9)


def test_source_mirror_is_the_reflection(tmp_path, skeleton):
    f = walk_frames(1.0)
    a = deepmimic_forward_kinematics(motion(tmp_path, f, skeleton, "a.txt"))
    b = deepmimic_forward_kinematics(motion(tmp_path, mirror_frames(f), skeleton, "b.txt"))
    swap = [NAMES.index(n.replace("left", "R").replace("right", "left").replace("R", "right")) for n in NAMES]
    np.testing.assert_allclose(b, a[:, swap] * [1, 1, -1], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# bad inputs
# ----------------------------------------------------------------------------------------------
def test_bad_motion_files(tmp_path, skeleton):
    good = walk_frames(1.0)
    short = [row[:-1] for row in good.tolist()]
    (tmp_path / "short.txt").write_text(json.dumps({"Loop": "wrap", "Frames": short}))
    with pytest.raises(InputError, match=r"short\.txt: frame 1 has 43 values, expected 44 for humanoid3d\.txt"):
        parse_motion(tmp_path / "short.txt", skeleton)
    nan = good.copy()
    nan[5, 10] = np.nan
    with pytest.raises(InputError, match=r"nan\.txt: NaN or Inf values in 1 of 30 frames \(first: 6\)"):
        parse_motion(write_deepmimic_motion(tmp_path / "nan.txt", nan), skeleton)
    (tmp_path / "noframes.txt").write_text('{"Loop": "wrap"}')
    with pytest.raises(InputError, match=r"noframes\.txt: not a DeepMimic motion file \(no 'Frames' list\)"):
        parse_motion(tmp_path / "noframes.txt", skeleton)
    (tmp_path / "cut.txt").write_text(write_deepmimic_motion(tmp_path / "c.txt", good).read_text()[:500])
    with pytest.raises(InputError, match=r"cut\.txt: not a DeepMimic motion file: invalid JSON"):
        parse_motion(tmp_path / "cut.txt", skeleton)
    zero_dt = good.copy()
    zero_dt[3, 0] = 0.0
    with pytest.raises(InputError, match=r"zdt\.txt: frame 4: dt must be positive"):
        parse_motion(write_deepmimic_motion(tmp_path / "zdt.txt", zero_dt), skeleton)
    zero_q = good.copy()
    zero_q[2, COL["left_hip"]] = 0.0
    with pytest.raises(InputError, match=r"zq\.txt: frame 3: zero quaternion for joint left_hip"):
        parse_motion(write_deepmimic_motion(tmp_path / "zq.txt", zero_q), skeleton)
    text = '{"Frames": [[0.1, "a"' + ", 0" * 42 + "]]}"
    (tmp_path / "str.txt").write_text(text)
    with pytest.raises(InputError, match="str.txt"):
        parse_motion(tmp_path / "str.txt", skeleton)


def test_utf8_bom_is_read(tmp_path, skeleton):
    p = write_deepmimic_motion(tmp_path / "w.txt", walk_frames(1.0))
    plain = parse_motion(p, skeleton)
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())
    np.testing.assert_array_equal(parse_motion(p, skeleton).local_quat, plain.local_quat)
    c = write_character(tmp_path / "c.txt")
    c.write_bytes(b"\xef\xbb\xbf" + c.read_bytes())
    assert parse_character(c).names == NAMES


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda d: d.pop("Skeleton"), "not a DeepMimic character file"),
        (lambda d: d["Skeleton"]["Joints"][4].update(Type="prismatic"), r"joint 4 \(right_knee\): Type must be"),
        (lambda d: d["Skeleton"]["Joints"][4].update(Parent=7), r"joint 4 \(right_knee\): Parent 7 must name an"),
        (lambda d: d["Skeleton"]["Joints"][2].update(AttachY="x"), r"joint 2 \(neck\): AttachY must be a finite"),
        (lambda d: d["Skeleton"]["Joints"][0].update(Type="spherical"), "the first joint must be the root"),
        (lambda d: d["Skeleton"]["Joints"][5].update(Name="right_knee"), "the name is used twice"),
        (lambda d: d["Skeleton"]["Joints"][3].update(AttachThetaZ=0.3), "non-zero AttachTheta"),
    ],
)
def test_bad_character_files(tmp_path, edit, match):
    data = character_json()
    edit(data)
    with pytest.raises(InputError, match=r"bad\.txt: .*" + match):
        parse_character(write_character(tmp_path / "bad.txt", data))


def test_a_character_without_foot_boxes_cannot_place_toes(tmp_path):
    bodies = {k: v for k, v in BODIES.items() if k != "left_ankle"}
    sk = parse_character(write_character(tmp_path / "nofoot.txt", character_json(bodies=bodies)))
    with pytest.raises(InputError, match=r"nofoot\.txt: no BodyDefs entry for 'left_ankle'.*left_toe"):
        deepmimic_keypoints(motion(tmp_path, walk_frames(1.0), sk))


def test_caption_keys_strip_motion_suffixes():
    assert caption_key("long/humanoid3d_walk.txt") == "long/humanoid3d_walk"
    assert caption_key("./a.json") == "a" and caption_key("b.BVH") == "b" and caption_key("sub\\c.bvh") == "sub/c"
    assert caption_key("d.TXT") == "d" and caption_key("e") == "e" and caption_key("f.npz") == "f.npz"


# ----------------------------------------------------------------------------------------------
# the importer and the command
# ----------------------------------------------------------------------------------------------
def _source_folder(root: Path) -> tuple[Path, Path]:
    src = root / "motions"
    (src / "long").mkdir(parents=True)
    write_character(src / "humanoid3d.txt")  # found without --character, and skipped as not a motion
    write_deepmimic_motion(src / "long" / "walk.txt", walk_frames(3.0))
    write_deepmimic_motion(src / "long" / "walk_mirror.txt", mirror_frames(walk_frames(3.0)))
    write_deepmimic_motion(src / "raise.txt", arm_raise_frames(3.0), loop="none")
    write_deepmimic_motion(src / "solo_mirror.txt", mirror_frames(arm_raise_frames(2.5)))
    write_deepmimic_motion(src / "nocap.txt", walk_frames(2.5))
    write_deepmimic_motion(src / "tiny.txt", walk_frames(1.0))
    bad = walk_frames(2.5)
    bad[7, 3] = np.inf
    write_deepmimic_motion(src / "broken.txt", bad)
    (src / "notes.txt").write_text("not JSON at all\n")
    (src / "agent.json").write_text('{"AgentType": "PPO"}')
    caps = root / "caps.tsv"
    caps.write_text(
        "file\tcaption\tsplit\n"
        "long/walk.txt\ta person walks forward\ttrain\n"
        "raise\ta person raises the left arm forward|someone lifts the left arm\tval\n"
        "solo_mirror.txt\ta person raises the right arm forward\t\n"
        "tiny\ta person takes one step\t\n"
        "broken.txt\tbroken\t\n"
        "ghost.txt\tnot there\t\n"
    )
    return src, caps


def test_import_end_to_end(tmp_path):
    src, caps = _source_folder(tmp_path)
    s = import_deepmimic(src, tmp_path / "out", captions=caps, cfg=ImportConfig(progress=False))
    ds = load_dataset(tmp_path / "out")
    c = {x.meta["clip_id"]: x for x in ds.clips}
    # walk + its source mirror (made from walk: not a second mirror), raise + Mraise, solo_mirror alone, and the
    # 0.97-s looping tiny repeated to 3 cycles (2.9 s) with its mirror
    assert set(c) == {"walk", "walk_mirror", "raise", "Mraise", "solo_mirror", "tiny", "Mtiny"}, set(c)
    assert c["tiny"].meta["params"]["loop_cycles"] == 3 and c["walk"].meta["params"]["loop_cycles"] == 1
    assert c["tiny"].n_frames == 88
    assert c["walk_mirror"].captions == ["a person walks forward"] and c["walk_mirror"].meta["params"]["mirrored"]
    assert c["Mraise"].captions == ["a person raises the right arm forward", "someone lifts the right arm"]
    assert c["raise"].split == "val" and c["Mraise"].split == "val" and c["walk"].split == "train"
    assert c["solo_mirror"].meta["params"]["mirrored_source"] and not c["solo_mirror"].meta["params"]["mirrored"]
    assert c["walk"].n_frames == 90 and c["raise"].meta["params"]["loop"] == "none"
    assert s.clips_in == 8 and s.clips_kept == 7 and (s.originals_kept, s.mirrors_kept) == (4, 3)
    assert s.dropped_short == 0
    assert s.keypoint_error_cm < 3.0
    text = "\n".join(s.skipped)
    for want in (
        "humanoid3d.txt: not a motion file (a character file",
        "agent.json: not a motion file (JSON",
        "notes.txt: not a DeepMimic motion file: invalid JSON",
        "broken.txt: NaN or Inf values in 1 of 75 frames",
        "nocap.txt: no caption",
        "'ghost'",
    ):
        assert want in text, want
    assert ds.info["character"].endswith("humanoid3d.txt") and ds.info["source"] == "deepmimic"
    # the robot walks forward, its heading-frame velocity along +x
    assert np.median(c["walk"].features[:, 1]) > 0.3 and abs(np.median(c["walk"].features[:, 2])) < 0.05


def test_loops_repeat_to_the_minimum_length(tmp_path, skeleton):
    """repeat_loop: a 'wrap' clip of 0.967 s becomes ceil(2 / 0.967) = 3 cycles: each later cycle is frames 1 .. T-1
    with the root moved on by the cycle's ground displacement (height kept) and the same rotations; a clip that
    does not loop or is long enough is unchanged."""
    f = walk_frames(1.0)  # 30 frames at 30 Hz, root along +x at 1 m/s, bobbing in y
    f[:, 3] = 0.1 * np.arange(len(f)) / 29  # some lateral drift (z) too
    m = motion(tmp_path, f, skeleton)
    r, cycles = repeat_loop(m, 2.0)
    assert cycles == 3 and len(r.dt) == 30 + 2 * 29 and r.dt[-1] == 0.0
    assert float(r.dt[:-1].sum()) == pytest.approx(3 * 29 / 30)
    shift = m.root_pos[-1] - m.root_pos[0]
    shift[1] = 0.0
    for k in (1, 2):
        seg = slice(1 + 29 * k, 30 + 29 * k)
        np.testing.assert_allclose(r.root_pos[seg], m.root_pos[1:] + k * shift, atol=1e-12)
        np.testing.assert_allclose(r.local_quat[seg], m.local_quat[1:], atol=1e-12)
    np.testing.assert_allclose(r.root_pos[:30], m.root_pos)
    assert np.ptp(r.root_pos[:, 1]) == pytest.approx(np.ptp(m.root_pos[:, 1]))  # the height is not shifted
    once = motion(tmp_path, f, skeleton, name="once.txt")
    once.loop = "none"
    assert repeat_loop(once, 2.0)[1] == 1 and repeat_loop(m, 0.9)[0] is m
    # the importer: with repeat_loops off, the short looping clip is dropped again
    src, caps = _source_folder(tmp_path / "imp")
    s = import_deepmimic(src, tmp_path / "off", captions=caps, cfg=ImportConfig(progress=False, repeat_loops=False))
    assert s.dropped_short == 2 and s.clips_kept == 5  # tiny and its mirror


def test_import_deepmimic_cli(tmp_path, capsys):
    src, caps = _source_folder(tmp_path)
    char = src / "humanoid3d.txt"
    argv = ["dataset", "import-deepmimic", str(src), "--captions", str(caps), "--quiet", "--no-project"]
    assert cli.main([*argv, "--character", str(char), "--no-mirror", "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "DeepMimic" in out and "clips kept           4 (4 originals, 0 mirrors" in out, out
    assert cli.main([*argv, "--no-mirror", "--no-repeat-loops", "--out", str(tmp_path / "o1")]) == 0
    assert "clips kept           3 (3 originals, 0 mirrors" in capsys.readouterr().out  # tiny dropped again
    # a missing character, a folder without one, a missing captions file: one line, status 2
    cases = [
        ([*argv, "--character", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "x")], "nope.txt: character"),
        ([*argv, "--character", str(caps), "--out", str(tmp_path / "x")], "caps.tsv: not a DeepMimic character"),
        (
            ["dataset", "import-deepmimic", str(src / "long"), "--captions", str(caps), "--out", str(tmp_path / "x")],
            None,
        ),
        (["dataset", "import-deepmimic", str(src), "--captions", str(tmp_path / "no.tsv"), "--out", "x"], "no.tsv"),
        (["dataset", "import-deepmimic", str(tmp_path / "none"), "--captions", str(caps), "--out", "x"], "not found"),
    ]
    char.rename(tmp_path / "elsewhere.txt")  # now src/long has no character beside it or in its parent
    for args, match in cases:
        assert cli.main(args) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert (match or "no DeepMimic character file") in err, err
    assert not (tmp_path / "x").exists()
