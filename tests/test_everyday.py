"""Everyday use: file permissions and leftovers of atomic writes, output checks, the per-user cache,
progress lines in logs, quiet start-up, and output that streams (render, CSV) instead of piling up."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from robotmdm.robot.console import LogProgress, progress
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, check_writable, remove_stale_temps, temp_path, user_cache_dir
from robotmdm.robot.motion import FEATURE_DIM, Motion

ROOT = Path(__file__).resolve().parents[1]


def test_atomic_writes_get_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        p = atomic_write_bytes(tmp_path / "a.bin", b"x")
        assert (p.stat().st_mode & 0o777) == 0o644
        os.umask(0o077)
        q = atomic_write_bytes(tmp_path / "b.bin", b"x")
        assert (q.stat().st_mode & 0o777) == 0o600
    finally:
        os.umask(old)


def test_a_killed_writers_temporary_file_is_removed_on_the_next_write(tmp_path):
    target = tmp_path / "m.npz"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".m.npz.{int(dead.stdout)}.abcd1234.tmp"  # that process has exited
    live = tmp_path / f".m.npz.{os.getppid()}.abcd1234.tmp"  # a running process: never touched
    other = tmp_path / ".other.npz.1.abcd.tmp"
    for f in (stale, live, other):
        f.write_bytes(b"partial")
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new" and not stale.exists() and live.exists() and other.exists()
    assert temp_path(target).name.startswith(f".m.npz.{os.getpid()}.") and remove_stale_temps(target) == []


def test_check_writable(tmp_path):
    assert check_writable(tmp_path / "new" / "deeper" / "x.npz", "--out") is not None
    assert not (tmp_path / "new").exists()  # nothing created
    with pytest.raises(InputError, match="--out .*cannot write"):
        check_writable("/proc/robotmdm/x.npz", "--out")
    with pytest.raises(InputError, match="is a folder"):
        check_writable(tmp_path, "--out")
    (tmp_path / "f").write_text("")
    with pytest.raises(InputError, match="not a folder"):
        check_writable(tmp_path / "f", "--out", folder=True)
    with pytest.raises(InputError, match="not a folder"):
        check_writable(tmp_path / "f" / "x.npz", "--out")
    assert check_writable(None, "--out") is None


def test_user_cache_dir(monkeypatch, tmp_path):
    monkeypatch.delenv("ROBOTMDM_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert user_cache_dir() == tmp_path / "xdg" / "robotmdm"
    monkeypatch.setenv("ROBOTMDM_CACHE", str(tmp_path / "mine"))
    assert user_cache_dir() == tmp_path / "mine"


def test_caption_cache_reads_beside_the_checkpoint_and_writes_to_the_user_cache(monkeypatch, tmp_path):
    from robotmdm.learn.diffusion.text_encoder import EMBED_DIM, EmbeddingCache, checkpoint_text_cache

    monkeypatch.setenv("ROBOTMDM_CACHE", str(tmp_path / "user"))
    ckpt = tmp_path / "pkg" / "mdm.pt"
    ckpt.parent.mkdir()
    shipped = EmbeddingCache(str(ckpt) + ".texts.npz")
    shipped.put(["a robot waves"], np.ones((1, EMBED_DIM)))
    shipped.save()
    before = Path(str(ckpt) + ".texts.npz").read_bytes()
    cache = checkpoint_text_cache(ckpt)
    assert "a robot waves" in cache and cache.path == tmp_path / "user" / "texts.npz"
    cache.put(["a robot kicks"], np.zeros((1, EMBED_DIM)))
    cache.save()
    assert Path(str(ckpt) + ".texts.npz").read_bytes() == before  # the shipped cache is only read
    again = checkpoint_text_cache(ckpt)
    assert "a robot kicks" in again and "a robot waves" in again
    assert sorted(p.name for p in ckpt.parent.iterdir()) == ["mdm.pt.texts.npz"]
    explicit = checkpoint_text_cache(ckpt, tmp_path / "mine.npz")
    assert explicit.path == tmp_path / "mine.npz" and len(explicit) == 0


def test_log_progress_prints_periodic_lines(capsys):
    bar = LogProgress(total=4, desc="job", unit="step", log_every_s=0.0)
    for _ in range(4):
        bar.update(1)
    bar.set_postfix(loss="0.5")
    bar.close()
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0].startswith("job: 1/4 step (25 %)") and "4/4 step (100 %)" in lines[-1]
    quiet = LogProgress(range(3), desc="short", log_every_s=60.0)
    assert list(quiet) == [0, 1, 2] and capsys.readouterr().err == ""  # a short job prints nothing
    assert isinstance(progress(total=3), LogProgress)  # stderr is not a terminal under pytest


def _quiet_start_up(env_extra: dict) -> str:
    code = "from robotmdm.kernels.warp_util import init_warp; init_warp()"
    env = {"PYTHONPATH": f"{ROOT / '.pkg'}:{ROOT}", "PATH": "/usr/bin:/bin", **env_extra}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stderr
    return p.stderr


def test_warp_start_up_is_quiet_unless_verbose():
    from robotmdm.robot.devices import cuda_device_count

    assert "Warp CUDA warning" not in _quiet_start_up({}) and "initialized" not in _quiet_start_up({})
    if cuda_device_count() == 0:  # only a CPU machine has the driver warning to show
        assert "Warp CUDA warning" in _quiet_start_up({"ROBOTMDM_VERBOSE": "1"})


def _motion(n: int) -> Motion:
    feats = np.zeros((n, FEATURE_DIM), np.float32)
    feats[:, 0] = 0.5
    feats[:, 1] = 0.3  # walking forward
    return Motion(feats, 30.0, ["a robot walks"])


def test_render_streams_chunks_to_the_encoder(tmp_path, monkeypatch):
    import robotmdm.render.video as video

    sizes = []
    real = video.render_frames

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        sizes.append(out.shape[0])
        return out

    monkeypatch.setattr(video, "FRAMES_PER_CHUNK", 7)
    monkeypatch.setattr(video, "render_frames", spy)
    cfg = video.RenderConfig(width=32, height=24, device="cpu", highlight_collisions=False)
    out = video.render_to_file(_motion(30), tmp_path / "walk.webm", cfg)
    assert sizes == [7, 7, 7, 7, 2] and video.video_frame_count(out) == 30
    assert [p.name for p in tmp_path.iterdir()] == ["walk.webm"]  # the temporary file was renamed
    # The chunks are the frames of one whole render (same cameras, captions, times).
    monkeypatch.setattr(video, "render_frames", real)
    whole = real(_motion(30), cfg)
    chunked = np.concatenate([real(_motion(30), cfg, frames=np.arange(k, min(30, k + 7))) for k in range(0, 30, 7)])
    assert np.array_equal(whole, chunked)


def test_export_csv_streams_and_caps_the_rate(tmp_path, monkeypatch):
    import robotmdm.render.csv_export as csv_export

    m = _motion(31)
    whole = tmp_path / "a.csv"
    csv_export.export_csv(m, whole, 100.0)
    monkeypatch.setattr(csv_export, "ROWS_PER_BLOCK", 3)
    blocks = tmp_path / "b.csv"
    csv_export.export_csv(m, blocks, 100.0)
    assert whole.read_text() == blocks.read_text() and len(whole.read_text().splitlines()) == 1 + 101
    with pytest.raises(InputError, match="--rate: must be in"):
        csv_export.export_csv(m, tmp_path / "c.csv", 1e9)


def test_track_seconds_must_be_a_positive_finite_duration():
    from robotmdm.learn.rl.track import MAX_TRACK_SECONDS, check_track_seconds

    for bad in (0.0, -1.0, float("nan"), float("inf"), MAX_TRACK_SECONDS * 2):
        with pytest.raises(InputError, match="--seconds"):
            check_track_seconds(bad)
    check_track_seconds(None)
    check_track_seconds(2.0)
