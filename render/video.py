"""Rendered frames -> captions, videos, side-by-side grids, PNG stills and contact sheets.

Entry point: :func:`render_frames` (a motion or simulated states -> (n, H, W, 3) uint8 RGB) and
:func:`render_to_file` (the ``robotmdm render`` command), which renders and encodes
:data:`FRAMES_PER_CHUNK` frames at a time, so a motion of any length needs the memory of one chunk.

Encoding goes through the FFmpeg inside opencv-python-headless, whose codecs decide the formats
(``VIDEO_CODECS``): ``.webm`` is VP8 (plays in every current browser; the build's VP9 encoder also
works but takes about three times as long on a CPU, measured), ``.mp4`` is H.264 ('avc1') where the
OpenCV build has it -- the shipped wheel does not -- else MPEG-4 Part 2 ('mp4v'), which desktop
players open but most browsers do not. The written file is decoded back and its frame count checked
before it is renamed into place.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.render.camera import Cameras, follow_cameras
from robotmdm.render.raycast import Lighting, render_images
from robotmdm.render.scene import as_states, build_scene, self_colliding_bodies
from robotmdm.robot.console import progress, quiet_native_stderr
from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_bytes, temp_path
from robotmdm.robot.motion import Motion, MotionStates, resample_states

VIDEO_CODECS: dict[str, tuple[str, ...]] = {".webm": ("VP80", "VP90"), ".mp4": ("avc1", "mp4v")}
"""FourCCs tried in order for each video extension (the first the OpenCV build can write is used)."""
VIDEO_EXTENSIONS = tuple(VIDEO_CODECS)
IMAGE_EXTENSIONS = (".png",)
OUTPUT_EXTENSIONS_TEXT = ".webm (VP8, plays in browsers), .mp4 (MPEG-4 Part 2) or .png"
"""What ``--out`` of render and compare accepts, for error messages and --help."""
MAX_IMAGE_SIDE = 7680
"""Widest / tallest image [px] (8K UHD)."""
MAX_FPS = 240.0
"""Highest output frame rate [Hz] (frames are resampled to it: a higher rate only multiplies them)."""
MAX_SHEET_FRAMES = 64
"""Most frames in one contact sheet or still row."""
FRAMES_PER_CHUNK = 64
"""Frames rendered and encoded at a time by :func:`render_to_file`."""
_WORKING_CODEC: dict[str, str] = {}


@dataclass
class RenderConfig:
    """Options of the headless renderer (``robotmdm render``)."""

    width: int = 640
    """Image width [px]."""
    height: int = 360
    """Image height [px]."""
    fps: float | None = None
    """Output frame rate [Hz]; None keeps the motion's rate (frames are resampled otherwise)."""
    camera_distance: float = 2.2
    """Distance from the camera to its target on the character [m]."""
    camera_azimuth: float = 45.0
    """Camera direction about +z seen from the target, 0 = from +x (the start heading) [deg]."""
    camera_elevation: float = 15.0
    """Camera elevation above the target [deg]."""
    camera_height: float = 0.4
    """Height of the look-at point above the ground [m]."""
    camera_smoothing: float = 0.5
    """Time constant of the camera's zero-phase follow filter [s]; 0 follows rigidly."""
    fov_y: float = 40.0
    """Vertical field of view [deg]."""
    body_rgb: dict | None = None
    """{body name: (r, g, b)} colours in [0, 1]; other bodies keep the MJCF's shape_rgba."""
    highlight_collisions: bool = True
    """Draw bodies in self-collision in red (paper Fig. 5)."""
    ghost_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Shift of the ghost (reference) motion [m]: zero overlays it, (0, 0.6, 0) puts it beside."""
    ghost_rgba: tuple[float, float, float, float] = (0.35, 0.75, 1.0, 0.35)
    """Colour and opacity of the ghost."""
    caption: bool = True
    """Draw the caption line (prompt, model, Realism, time) at the bottom."""
    lighting: Lighting = field(default_factory=Lighting)
    """Sun, ground checker and sky."""
    device: str | None = None
    """Warp device ('cpu', 'cuda:0'); None = Warp's default."""

    def validate(self) -> None:
        if not (8 <= self.width <= MAX_IMAGE_SIDE and 8 <= self.height <= MAX_IMAGE_SIDE):
            raise InputError(f"--width/--height: 8 to {MAX_IMAGE_SIDE} pixels, got {self.width}x{self.height}")
        if self.fps is not None and not 0 < self.fps <= MAX_FPS:
            raise InputError(f"--fps: must be in (0, {MAX_FPS:g}] Hz, got {self.fps}")
        if not self.camera_distance > 0:
            raise InputError(f"--camera-distance: must be positive, got {self.camera_distance}")


@dataclass
class Caption:
    """Text of the caption line; empty fields are left out."""

    prompt: str = ""
    model: str = ""
    realism: float | None = None
    segments: list[tuple[float, float, str]] | None = None
    """A timeline's (start [s], end [s], prompt): the caption shows the prompt active at time t."""

    def prompt_at(self, t: float) -> str:
        for start, end, text in self.segments or []:
            if start <= t < end:
                return text
        return self.segments[-1][2] if self.segments and t >= self.segments[-1][1] else self.prompt

    def text(self, t: float) -> str:
        prompt = self.prompt_at(t)
        parts = [f'"{prompt}"' if prompt else "", self.model]
        if self.realism is not None:
            parts.append(f"Realism {self.realism:.2f}")
        parts.append(f"t = {t:5.2f} s")
        return "  |  ".join(p for p in parts if p)

    @classmethod
    def from_motion(cls, motion: Motion | MotionStates, model: str = "", realism: float | None = None) -> Caption:
        if not isinstance(motion, Motion):
            return cls(model=model, realism=realism)
        meta = motion.meta or {}
        realism = realism if realism is not None else meta.get("realism")
        timeline = meta.get("timeline")
        segments = None
        if isinstance(timeline, list) and len(timeline) > 1:
            segments = [(float(s["start_s"]), float(s["end_s"]), str(s["text"])) for s in timeline]
        return cls(
            prompt=motion.texts[0] if motion.texts else "",
            model=model or str(meta.get("model", "")),
            realism=float(realism) if realism is not None else None,
            segments=segments,
        )


def cameras_for(states: MotionStates, config: RenderConfig) -> Cameras:
    return follow_cameras(
        states.root_pos,
        states.fps,
        distance=config.camera_distance,
        azimuth_deg=config.camera_azimuth,
        elevation_deg=config.camera_elevation,
        target_height=config.camera_height,
        smoothing_s=config.camera_smoothing,
        fov_y_deg=config.fov_y,
    )


def render_frames(
    source: Motion | MotionStates,
    config: RenderConfig | None = None,
    ghost: Motion | MotionStates | None = None,
    caption: Caption | None = None,
    frames: np.ndarray | list[int] | None = None,
    robot: RobotDescription | None = None,
    with_ids: bool = False,
    cameras: Cameras | None = None,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Render a motion (or simulated states) to RGB frames, shape (k, H, W, 3) uint8.

    Args:
        ghost: a reference motion drawn translucent (``config.ghost_offset`` places it).
        caption: the caption line; by default taken from the motion's texts and meta.
        frames: indices of the frames to draw (after resampling to ``config.fps``); all by default.
        with_ids: also return the shape index seen at each pixel (k, H, W), -1 for background.
        cameras: the cameras of every frame (``cameras_for(states, config)``), to skip recomputing them.
    """
    config = config or RenderConfig()
    config.validate()
    robot = robot or load_robot()
    states = as_states(source)
    ghost_states = as_states(ghost) if ghost is not None else None
    if config.fps is not None:
        states = resample_states(states, config.fps)
        ghost_states = resample_states(ghost_states, config.fps) if ghost_states is not None else None
    idx = np.arange(states.n_frames) if frames is None else np.asarray(frames, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= states.n_frames):
        raise InputError(f"--frame: frames 0..{states.n_frames - 1} exist, asked for {idx.min()}..{idx.max()}")
    cams = (cameras if cameras is not None else cameras_for(states, config))[idx]
    sub = lambda s: MotionStates(s.root_pos[idx], s.root_quat[idx], s.joint_pos[idx], s.joint_vel[idx], s.fps)
    picked = sub(states)
    highlight = self_colliding_bodies(robot, picked) if config.highlight_collisions else None
    ghost_sub = None
    if ghost_states is not None:
        gidx = np.minimum(idx, ghost_states.n_frames - 1)
        ghost_sub = MotionStates(
            ghost_states.root_pos[gidx],
            ghost_states.root_quat[gidx],
            ghost_states.joint_pos[gidx],
            ghost_states.joint_vel[gidx],
            ghost_states.fps,
        )
    scene = build_scene(
        robot,
        picked,
        body_rgb=config.body_rgb,
        highlight=highlight,
        ghost=ghost_sub,
        ghost_offset=config.ghost_offset,
        ghost_rgba=config.ghost_rgba,
    )
    images, ids = render_images(
        scene, cams, config.width, config.height, config.lighting, config.device, with_ids=with_ids
    )
    if config.caption:
        caption = caption or Caption.from_motion(source)
        for k, i in enumerate(idx):
            draw_text(images[k], caption.text(float(i) / states.fps), "bottom")
    return (images, ids) if with_ids else images


# ----------------------------------------------------------------------------------------------
# Text, layouts, files
# ----------------------------------------------------------------------------------------------
def draw_text(image: np.ndarray, text: str, where: str = "bottom") -> np.ndarray:
    """Draw one line of white text on a darkened band, in place on an RGB image (bottom or top)."""
    import cv2

    h = image.shape[0]
    scale = max(0.3, h / 720.0)
    thick = max(1, round(h / 500))
    (_, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    margin = max(3, h // 90)
    band = th + base + 2 * margin
    rows = slice(h - band, h) if where == "bottom" else slice(0, band)
    image[rows] = (image[rows].astype(np.uint16) * 2 // 5).astype(np.uint8)
    y = h - margin - base if where == "bottom" else margin + th
    cv2.putText(image, text, (margin, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return image


def grid(videos: list[np.ndarray], labels: list[str] | None = None, columns: int | None = None) -> np.ndarray:
    """Tile several clips (each (n_i, H, W, 3), same H, W) side by side, a label on each tile.

    Shorter clips hold their last frame. Returns (max n_i, rows H, columns W, 3).
    """
    if not videos:
        raise ValueError("grid: no videos")
    h, w = videos[0].shape[1:3]
    if any(v.shape[1:] != videos[0].shape[1:] for v in videos):
        raise ValueError("grid: every clip needs the same image size")
    cols = columns or len(videos)
    rows = -(-len(videos) // cols)
    n = max(v.shape[0] for v in videos)
    out = np.full((n, rows * h, cols * w, 3), 255, dtype=np.uint8)
    for k, v in enumerate(videos):
        r, c = divmod(k, cols)
        tile = np.concatenate([v, np.repeat(v[-1:], n - v.shape[0], axis=0)]) if v.shape[0] < n else v
        tile = tile.copy()
        if labels is not None and k < len(labels) and labels[k]:
            for f in tile:
                draw_text(f, labels[k], "top")
        out[:, r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return out


def contact_sheet(frames: np.ndarray, gap: int = 4) -> np.ndarray:
    """A horizontal strip of frames (k, H, W, 3) with white gaps: (H, k W + (k - 1) gap, 3)."""
    k, h, w, _ = frames.shape
    out = np.full((h, k * w + (k - 1) * gap, 3), 255, dtype=np.uint8)
    for i in range(k):
        out[:, i * (w + gap) : i * (w + gap) + w] = frames[i]
    return out


def write_png(image: np.ndarray, path: str | Path) -> Path:
    """Write an RGB image as PNG (atomically: temporary file then rename)."""
    import cv2

    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    return atomic_write_bytes(path, buf.tobytes())


def _open_writer_quietly(cv2, path: Path, fourcc: str, fps: float, size: tuple[int, int]):
    """cv2.VideoWriter with OpenCV's and FFmpeg's logging off while it probes the codec: an H.264
    encoder that this OpenCV build lacks is an expected miss (we fall back), not an error to print."""
    import os

    old_env = os.environ.get("OPENCV_FFMPEG_LOGLEVEL")
    os.environ["OPENCV_FFMPEG_LOGLEVEL"] = "-8"  # AV_LOG_QUIET
    old_level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        with quiet_native_stderr():  # FFmpeg's tag notices ("tag 'VP80' is not supported ...") go to fd 2
            return cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), size)
    finally:
        cv2.utils.logging.setLogLevel(old_level)
        if old_env is None:
            os.environ.pop("OPENCV_FFMPEG_LOGLEVEL", None)
        else:
            os.environ["OPENCV_FFMPEG_LOGLEVEL"] = old_env


class VideoFile:
    """An RGB video written chunk by chunk: ``with VideoFile(path, fps) as v: v.write(frames)``.

    Frames go to a temporary file beside ``path`` (``robot.fileio.temp_path``), which is decoded back
    on a clean exit and renamed onto ``path`` when its frame count is right; on an error, or a count
    that does not match, it is removed and ``path`` is left as it was. ``fourcc`` is the codec used.
    """

    def __init__(self, path: str | Path, fps: float, codecs: tuple[str, ...] | None = None):
        self.path = Path(path)
        ext = self.path.suffix.lower()
        if ext not in VIDEO_CODECS:
            raise InputError(f"{self.path}: video output must be one of {', '.join(VIDEO_EXTENSIONS)}")
        self.fps = float(fps)
        self.codecs = codecs or VIDEO_CODECS[ext]
        self.fourcc: str | None = None
        self.count = 0
        self._writer = None
        self._tmp: Path | None = None

    def _open(self, w: int, h: int) -> None:
        import cv2

        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = temp_path(self.path, keep_suffix=True)
        # Try first the codec that worked last time in this process (a failing 'avc1' logs noisily).
        ext = self.path.suffix.lower()
        codecs = tuple(sorted(self.codecs, key=lambda c: c != _WORKING_CODEC.get(ext)))
        for fourcc in codecs:
            writer = _open_writer_quietly(cv2, self._tmp, fourcc, self.fps, (w, h))
            if writer.isOpened():
                self._writer, self.fourcc, self.size = writer, fourcc, (w, h)
                return
            writer.release()
        self._tmp.unlink(missing_ok=True)
        raise OSError(f"{self.path}: OpenCV could not write {ext} with any of {', '.join(codecs)}")

    def write(self, frames: np.ndarray) -> None:
        """Append RGB frames, shape (k, H, W, 3) uint8 (the same H, W every call)."""
        import cv2

        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"VideoFile.write: expected (k, H, W, 3) frames, got {frames.shape}")
        if self._writer is None:
            self._open(frames.shape[2], frames.shape[1])
        elif (frames.shape[2], frames.shape[1]) != self.size:
            raise ValueError(
                f"VideoFile.write: frames of {frames.shape[2]}x{frames.shape[1]}, the video is {self.size}"
            )
        for f in frames:
            self._writer.write(cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2BGR))
        self.count += frames.shape[0]

    def close(self) -> str:
        """Finish the file, check it decodes to every frame written, rename it into place; the FourCC."""
        if self._writer is None:
            raise OSError(f"{self.path}: no frames to write")
        self._writer.release()
        self._writer = None
        if video_frame_count(self._tmp) != self.count:
            self._tmp.unlink(missing_ok=True)
            raise OSError(
                f"{self.path}: the {self.fourcc} encoder wrote a file that does not decode to {self.count} frames"
            )
        self._tmp.replace(self.path)
        _WORKING_CODEC[self.path.suffix.lower()] = self.fourcc
        return self.fourcc

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> VideoFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_video(frames: np.ndarray, path: str | Path, fps: float, codecs: tuple[str, ...] | None = None) -> str:
    """Encode RGB frames (n, H, W, 3) to ``path`` (.webm or .mp4, see :data:`VIDEO_CODECS`, or the FourCCs
    ``codecs`` in order); returns the FourCC used. Atomic and checked by decoding (:class:`VideoFile`)."""
    with VideoFile(path, fps, codecs) as video:
        video.write(frames)
    return video.fourcc


def video_frame_count(path: str | Path) -> int:
    """Number of frames OpenCV decodes from a video file (0 if it does not open)."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        return 0
    count = 0
    while cap.read()[0]:
        count += 1
    cap.release()
    return count


def render_to_file(
    source: Motion | MotionStates,
    out: str | Path,
    config: RenderConfig | None = None,
    ghost: Motion | MotionStates | None = None,
    caption: Caption | None = None,
    frame: int | None = None,
    sheet_frames: int = 6,
) -> Path:
    """``robotmdm render``: a video (.webm, .mp4) of the whole motion, rendered and encoded in chunks, or a
    .png: the still at ``frame`` if given, else a contact sheet of ``sheet_frames`` evenly spaced frames."""
    config = config or RenderConfig()
    out = Path(out)
    ext = out.suffix.lower()
    if ext not in VIDEO_EXTENSIONS + IMAGE_EXTENSIONS:
        raise InputError(f"--out {out}: unknown extension {ext or '(none)'!r}; use {OUTPUT_EXTENSIONS_TEXT}")
    if ext in VIDEO_EXTENSIONS:
        if frame is not None:
            raise InputError("--frame: only for .png output")
        config.validate()
        caption = caption or Caption.from_motion(source)
        states, ghost_states = as_states(source), as_states(ghost) if ghost is not None else None
        if config.fps is not None:  # resample once, then render the chunks at that rate
            states = resample_states(states, config.fps)
            ghost_states = resample_states(ghost_states, config.fps) if ghost_states is not None else None
            config = dataclasses.replace(config, fps=None)
        cams, robot, n = cameras_for(states, config), load_robot(), states.n_frames
        bar = progress(total=n, desc="rendering", unit="frame")
        with VideoFile(out, states.fps) as video, bar:
            for start in range(0, n, FRAMES_PER_CHUNK):
                idx = np.arange(start, min(n, start + FRAMES_PER_CHUNK))
                chunk = render_frames(states, config, ghost_states, caption, idx, robot, cameras=cams)
                video.write(chunk)
                bar.update(len(idx))
        return out
    if frame is not None:
        write_png(render_frames(source, config, ghost=ghost, caption=caption, frames=[frame])[0], out)
        return out
    if not 1 <= sheet_frames <= MAX_SHEET_FRAMES:
        raise InputError(f"--sheet: 1 to {MAX_SHEET_FRAMES} frames, got {sheet_frames}")
    n = as_states(source).n_frames
    if config.fps is not None:
        n = resample_states(as_states(source), config.fps).n_frames
    idx = np.unique(np.linspace(0, n - 1, sheet_frames).round().astype(int))
    write_png(contact_sheet(render_frames(source, config, ghost=ghost, caption=caption, frames=idx)), out)
    return out
