"""Property-based tests (hypothesis) of the file readers: BVH (robot.mocap.bvh.parse_bvh), motion .npz
(robot.motion.Motion.load) and checkpoints (learn.checkpoint.load_checkpoint). A valid file is corrupted
at random (truncated, bytes overwritten, lines dropped / duplicated / replaced, numbers made absurd,
fields of the archive or the card rewritten with wrong types and shapes): the reader must either read
it or raise InputError, never any other exception."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robotmdm.learn.checkpoint import card_path, load_checkpoint, save_checkpoint
from robotmdm.robot.errors import InputError
from robotmdm.robot.mocap.bvh import parse_bvh, write_bvh
from robotmdm.robot.motion import FEATURE_DIM, Motion

FUZZ = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

WEIRD_TOKENS = ["nan", "inf", "-inf", "-1", "0", "1e309", "-0", "{", "}", "ROOT", "JOINT", "End", "MOTION"]
WEIRD_TOKENS += ["Frames:", "Frame Time:", "CHANNELS", "OFFSET", "Xrotation", "\x00", "é", "3 Xposition", ""]


def _read_or_input_error(read, path):
    try:
        read(path)
    except InputError:
        pass


# ----------------------------------------------------------------------------------------------
# BVH
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bvh_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("bvh") / "ok.bvh"
    rot = ["Zrotation", "Xrotation", "Yrotation"]
    channels = [["Xposition", "Yposition", "Zposition", *rot], rot, rot]
    frames = np.random.default_rng(0).normal(size=(4, 12))
    write_bvh(path, ["Hips", "Spine", "Head"], [-1, 0, 1], np.eye(3), channels, frames, 1 / 30)
    parse_bvh(path)  # the uncorrupted file reads
    return path.read_bytes()


def _corrupt_lines(data: bytes, draw) -> bytes:
    lines = data.decode().split("\n")
    for _ in range(draw(st.integers(1, 4))):
        k = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["drop", "dup", "replace", "token"]))
        if action == "drop":
            del lines[k]
        elif action == "dup":
            lines.insert(k, lines[k])
        elif action == "replace":
            lines[k] = draw(st.text(max_size=30))
        else:
            words = lines[k].split() or [""]
            words[draw(st.integers(0, len(words) - 1))] = draw(st.sampled_from(WEIRD_TOKENS))
            lines[k] = " ".join(words)
        if not lines:
            break
    return "\n".join(lines).encode("utf-8", errors="surrogatepass")


def _corrupt_bytes(data: bytes, draw) -> bytes:
    kind = draw(st.sampled_from(["truncate", "overwrite"]))
    if kind == "truncate":
        return data[: draw(st.integers(0, len(data)))]
    buf = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        buf[draw(st.integers(0, len(buf) - 1))] = draw(st.integers(0, 255))
    return bytes(buf)


@FUZZ
@given(data=st.data())
def test_bvh_reader_raises_only_input_error(bvh_bytes, tmp_path, data):
    corrupt = data.draw(st.sampled_from([_corrupt_lines, _corrupt_bytes]))
    path = tmp_path / "c.bvh"
    path.write_bytes(corrupt(bvh_bytes, data.draw))
    _read_or_input_error(parse_bvh, path)


# ----------------------------------------------------------------------------------------------
# motion .npz
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def motion_path(tmp_path_factory):
    feats = np.zeros((5, FEATURE_DIM), np.float32)
    feats[:, 0] = 0.5
    path = Motion(feats, 30.0, ["a robot waves"], {"model": "test"}).save(tmp_path_factory.mktemp("m") / "ok.npz")
    Motion.load(path)
    return path


ODD_VALUES = st.sampled_from([
    np.array("text"), np.array(["a", "b"]), np.array(3), np.array(-1), np.array([1.0, 2.0]), np.array(np.nan),
    np.array(np.inf), np.zeros((0,)), np.zeros((2, 3)), np.zeros((4, FEATURE_DIM), np.int32),
    np.full((3, FEATURE_DIM), np.nan, np.float32), np.zeros((3, FEATURE_DIM + 1), np.float32),
    np.array(b"bytes"), np.array(True), np.array("{not json"), np.array("[1, 2]"), np.zeros((2, 2, 2)),
])  # fmt: skip


@FUZZ
@given(data=st.data())
def test_motion_reader_raises_only_input_error(motion_path, tmp_path, data):
    path = tmp_path / "c.npz"
    if data.draw(st.booleans()):
        path.write_bytes(_corrupt_bytes(motion_path.read_bytes(), data.draw))
    else:  # a well-formed archive whose fields have the wrong types, shapes or values
        with np.load(motion_path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        for _ in range(data.draw(st.integers(1, 3))):
            key = data.draw(st.sampled_from([*arrays, "extra"]))
            if data.draw(st.integers(0, 4)) == 0:
                arrays.pop(key, None)
            else:
                arrays[key] = data.draw(ODD_VALUES)
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        path.write_bytes(buf.getvalue())
    _read_or_input_error(Motion.load, path)


def test_motion_reader_refuses_pickled_objects(tmp_path):
    path = tmp_path / "p.npz"
    np.savez(path, features=np.array([object()], dtype=object), fps=30.0, format_version=1, joint_names=["a"])
    with pytest.raises(InputError):
        Motion.load(path)


# ----------------------------------------------------------------------------------------------
# checkpoints (torch file + JSON card)
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def checkpoint_files(tmp_path_factory):
    path = tmp_path_factory.mktemp("ck") / "ok.pt"
    net = torch.nn.Linear(3, 2)
    save_checkpoint(path, "critic", {"model": net.state_dict(), "step": 3}, {"config": {"a": 1}, "device": "cpu"})
    load_checkpoint(path, "critic")
    return path.read_bytes(), card_path(path).read_text()


CARD_VALUES = st.one_of(
    st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=True), st.text(max_size=10),
    st.lists(st.integers(), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)  # fmt: skip


@FUZZ
@given(data=st.data())
def test_checkpoint_reader_raises_only_input_error(checkpoint_files, tmp_path, data):
    blob, card_text = checkpoint_files
    path = tmp_path / "c.pt"
    what = data.draw(st.sampled_from(["torch", "card", "card-json", "both"]))
    path.write_bytes(_corrupt_bytes(blob, data.draw) if what in ("torch", "both") else blob)
    card = card_text
    if what in ("card", "both"):
        card = _corrupt_bytes(card_text.encode(), data.draw).decode("utf-8", errors="replace")
    elif what == "card-json":
        fields = json.loads(card_text)
        for _ in range(data.draw(st.integers(1, 3))):
            key = data.draw(st.sampled_from([*fields, "extra"]))
            fields[key] = data.draw(CARD_VALUES)
        card = json.dumps(data.draw(st.sampled_from([fields, [fields], "card", 7, None])))
    card_path(path).write_text(card)
    _read_or_input_error(lambda p: load_checkpoint(p, "critic"), path)


def test_checkpoint_zip_without_card_is_input_error(tmp_path):
    path = tmp_path / "z.pt"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", b"\x80\x04K\x01.")
    card_path(path).write_text(json.dumps({"kind": "critic", "version": 1, "sha256": "0"}))
    with pytest.raises(InputError):
        load_checkpoint(path, "critic")
