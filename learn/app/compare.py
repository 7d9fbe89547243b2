"""Simulated tracking in pictures: ``render --sim`` / ``export-usd --sim`` and ``robotmdm compare``.

* :func:`track_motion`: one motion tracked by the frozen policy in simulation
  (``learn.rl.track.simulate_tracking``), the simulated states with the five Table-3 errors.
* :func:`render_tracked_to_file` (``robotmdm render --sim POLICY``): the simulated robot, with the
  reference motion as a translucent ghost beside it, the tracking errors in the caption.
* :func:`export_tracked_usd` (``robotmdm export-usd --sim POLICY``): the simulated trajectory as a
  USD stage; the layer's meta holds the errors, the fall and the policy.
* :func:`compare` (``robotmdm compare``): MDM vs RobotMDM for one prompt (or one timeline of prompts,
  ``--timeline``) and seed. Both models sample from the same seed (``learn.diffusion.generate.generate``,
  or ``learn.diffusion.timeline.generate_composed`` for a timeline); the grid video has the kinematic
  motions on top and, with a policy, their simulated tracking below (reference as ghost). Each
  tile is labelled with the model, the Realism (with a critic, ``learn.rl.critic.realism``) and the
  tracking errors, its caption shows the prompt active at each time; a JSON summary with the same
  numbers is written beside the video. A .png still of a timeline spreads its frames over the segments
  (each segment gets frames in proportion to its length, at least one), so every caption is seen.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robotmdm.learn.checkpoint import shipped
from robotmdm.render.annotate import SIM_GHOST_OFFSET, TrackCaption, errors_text, still_rows, tile_label
from robotmdm.render.scene import as_states
from robotmdm.render.video import (
    IMAGE_EXTENSIONS,
    MAX_SHEET_FRAMES,
    OUTPUT_EXTENSIONS_TEXT,
    VIDEO_EXTENSIONS,
    Caption,
    RenderConfig,
    grid,
    render_frames,
    render_to_file,
    write_png,
    write_video,
)
from robotmdm.robot.console import progress
from robotmdm.robot.errors import InputError, require_file
from robotmdm.robot.fileio import atomic_write_json
from robotmdm.robot.motion import Motion, resample_states


def track_motions(policy: str | Path, motions: list[Motion], device: str | None = None, seed: int = 0) -> list:
    """Simulate each motion with the frozen tracking policy (checkpoint path or ActorCritic), all in
    parallel worlds, nominal robot (no randomisation). Returns ``learn.rl.track.TrackResult`` per motion."""
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

    if isinstance(policy, (str, Path)):
        require_file(policy, "--sim/--policy", "tracking policy checkpoint", "train one with the PPO tracking command")
    if not motions:
        raise InputError("track_motions: no motions")
    fps = {float(m.fps) for m in motions}
    if len(fps) != 1:
        raise InputError(f"track_motions: all motions need the same frame rate, got {sorted(fps)}")
    return simulate_tracking(
        policy if not isinstance(policy, Path) else str(policy),
        [np.asarray(m.features) for m in motions],
        fps.pop(),
        TrackConfig(device=device, seed=seed),
    )


def track_motion(policy: str | Path, motion: Motion, device: str | None = None, seed: int = 0):
    """One motion tracked in simulation, see :func:`track_motions`."""
    return track_motions(policy, [motion], device, seed)[0]


def tracked_meta(motion: Motion, result, policy) -> dict:
    """The motion's meta plus what the simulation gave: errors, fall, policy."""
    return (motion.meta or {}) | {
        "simulated": True,
        "policy": str(policy),
        "tracking_errors": dict(result.errors),
        "fell": bool(result.fell),
        "fall_time_s": result.fall_time_s,
    }


def render_tracked_to_file(
    motion: Motion,
    policy: str | Path,
    out: str | Path,
    config: RenderConfig | None = None,
    caption: Caption | None = None,
    frame: int | None = None,
    sheet_frames: int = 6,
    ghost_offset: tuple[float, float, float] | None = None,
) -> Path:
    """``robotmdm render --sim POLICY``: simulate ``motion`` with the policy and render the simulated
    robot (a video or a .png as :func:`render_to_file`), the reference motion a translucent ghost beside
    it (``ghost_offset``, default :data:`SIM_GHOST_OFFSET`), the tracking errors in the caption."""
    config = dataclasses.replace(config or RenderConfig())
    config.validate()
    config.ghost_offset = tuple(ghost_offset) if ghost_offset is not None else SIM_GHOST_OFFSET
    ext = Path(out).suffix.lower()
    if ext not in VIDEO_EXTENSIONS + IMAGE_EXTENSIONS:  # fail before the simulation
        raise InputError(f"--out {out}: unknown extension {ext or '(none)'!r}; use {OUTPUT_EXTENSIONS_TEXT}")
    result = track_motion(policy, motion, device=config.device)
    base = caption or Caption.from_motion(motion)
    model = f"{base.model} (simulated)" if base.model else "simulated"
    cap = TrackCaption(
        prompt=base.prompt, model=model, realism=base.realism, segments=base.segments,
        extra=errors_text(result.errors, result.fell, result.fall_time_s),
    )  # fmt: skip
    return render_to_file(result.states, out, config, ghost=motion, caption=cap, frame=frame, sheet_frames=sheet_frames)


def export_tracked_usd(motion: Motion, policy: str | Path, out: str | Path, device: str | None = None) -> Path:
    """``robotmdm export-usd --sim POLICY``: the simulated trajectory of ``motion`` as a USD stage."""
    from robotmdm.render.usd_export import USD_EXTENSIONS, export_usd

    if Path(out).suffix.lower() not in USD_EXTENSIONS:  # fail before the simulation
        raise InputError(f"--out {out}: unknown extension {Path(out).suffix or '(none)'!r}; use .usda or .usd")
    result = track_motion(policy, motion, device=device)
    return export_usd(result.states, out, texts=motion.texts, meta=tracked_meta(motion, result, policy))


# ----------------------------------------------------------------------------------------------
# MDM vs RobotMDM
# ----------------------------------------------------------------------------------------------
@dataclass
class CompareConfig:
    """``robotmdm compare``: MDM vs RobotMDM for one prompt (or timeline) and seed."""

    prompt: str
    """Text prompt both models generate from ("" with ``timeline``)."""
    out: str
    """Output: a video (.webm VP8 for browsers, .mp4 MPEG-4 Part 2) or a still (.png: one row of
    ``still_frames`` frames per tile); a JSON summary is written beside it (same name, .json)."""
    still_frames: int = 6
    """Frames per row of a .png still, evenly spaced over the motion."""
    mdm: str = shipped("mdm.pt")
    """MDM checkpoint (from ``train-mdm``)."""
    robotmdm: str = shipped("robotmdm.pt")
    """RobotMDM checkpoint (from ``finetune``)."""
    policy: str | None = shipped("policy.pt")
    """Tracking policy checkpoint (default: the shipped one); None: no simulated row."""
    critic: str | None = shipped("critic.pt")
    """Motion-critic checkpoint (default: the shipped one); None: no Realism in the labels."""
    seed: int = 0
    """Sampling seed, the same for both models."""
    seconds: float = 5.0
    """Motion length [s] (not with ``timeline``: its segments give the length)."""
    timeline: str | None = None
    """Segments instead of ``prompt``: inline ``"0-4: text; 4-7: text"`` [s] or a .json / .csv file, as
    ``generate --timeline`` (``learn.diffusion.timeline``; windows joined by its default method)."""
    guidance: float = 2.5
    """Classifier-free guidance scale s."""
    guidance_interval: tuple[float, float] | None = None
    """Noise fractions (lo, hi] where the guidance applies (``generate --guidance-interval``; None: every step)."""
    steps: int | None = None
    """Sampling steps (None: every diffusion step)."""
    text_cache: str | None = None
    """Caption-embedding cache (None: the per-user cache, seeded from a ``<ckpt>.texts.npz`` beside a checkpoint)."""
    allow_encoder: bool = True
    """Load the sentence encoder for prompts missing from the cache."""
    torch_device: str = "cpu"
    """Torch device of the diffusion models and the critic."""
    render: RenderConfig = field(default_factory=lambda: RenderConfig(width=480, height=270))
    """Renderer settings of each tile (``render.device`` also runs the simulation)."""


def generate_pair(config: CompareConfig, models: dict[str, Path]) -> dict[str, Motion]:
    """One motion of ``config.prompt`` (or ``config.timeline``) from each checkpoint of ``models``
    (name -> path), same seed."""
    from robotmdm.learn.diffusion.generate import generate
    from robotmdm.learn.diffusion.timeline import ComposeConfig, generate_composed

    motions: dict[str, Motion] = {}
    for name, ckpt in models.items():
        if config.timeline is not None:
            (m,) = generate_composed(
                ComposeConfig(
                    checkpoint=str(ckpt), timeline=config.timeline, seed=config.seed, guidance=config.guidance,
                    guidance_interval=config.guidance_interval, steps=config.steps, device=config.torch_device,
                    text_cache=config.text_cache, allow_encoder=config.allow_encoder,
                )
            )  # fmt: skip
        else:
            (m,) = generate(
                ckpt, [config.prompt], seconds=config.seconds, samples=1, seed=config.seed, guidance=config.guidance,
                device=config.torch_device, text_cache=config.text_cache, steps=config.steps,
                allow_encoder=config.allow_encoder, guidance_interval=config.guidance_interval,
            )  # fmt: skip
        m.meta["model"] = name
        motions[name] = m
    return motions


def still_frame_indices(
    n_frames: int, k: int, segments: list[tuple[float, float, str]] | None, fps: float
) -> np.ndarray:
    """Frames of a .png still row: ``k`` evenly spaced over the motion, or, for a timeline (``segments``:
    (start [s], end [s], text)), k_i = max(1, round(k d_i / D)) at the centres of k_i equal parts of
    segment i (d_i its length, D the total), so that every segment's caption appears. Sorted, unique."""
    if not segments:
        return np.unique(np.round(np.linspace(0, n_frames - 1, k)).astype(int))
    total = segments[-1][1] - segments[0][0]
    idx = []
    for start, end, _ in segments:
        ki = max(1, round(k * (end - start) / total))
        t = start + (np.arange(ki) + 0.5) * (end - start) / ki
        idx.append(np.floor(t * fps).astype(int))
    return np.unique(np.clip(np.concatenate(idx), 0, n_frames - 1))


def compare(config: CompareConfig, motions_out: dict[str, Motion] | None = None) -> dict:
    """Generate, score, simulate and render MDM vs RobotMDM; returns the summary written as JSON.

    Tiles (columns MDM, RobotMDM): top row the kinematic motions, bottom row (with a policy) the
    simulated robot with its reference as a ghost. Every checkpoint is checked before any work.
    ``motions_out``, if given, receives the generated motions (name -> Motion) for further use.
    """
    out = Path(config.out)
    if out.suffix.lower() not in VIDEO_EXTENSIONS + IMAGE_EXTENSIONS:
        raise InputError(f"--out {out}: compare writes a video or a still: {OUTPUT_EXTENSIONS_TEXT}")
    if not 1 <= config.still_frames <= MAX_SHEET_FRAMES:
        raise InputError(f"--still-frames: 1 to {MAX_SHEET_FRAMES} frames, got {config.still_frames}")
    if (config.timeline is None) == (not config.prompt):
        raise InputError("compare: give --prompt or --timeline (one of them)")
    if config.timeline is not None:
        from robotmdm.learn.diffusion.timeline import parse_timeline

        parse_timeline(config.timeline)  # fail on a bad timeline before any work
    if not config.seconds > 0:
        raise InputError(f"--seconds: must be positive, got {config.seconds}")
    config.render.validate()
    models = {
        "MDM": require_file(config.mdm, "--mdm", "MDM checkpoint", "train one with `robotmdm train-mdm`"),
        "RobotMDM": require_file(
            config.robotmdm, "--robotmdm", "RobotMDM checkpoint", "fine-tune one with `robotmdm finetune`"
        ),
    }
    policy = require_file(config.policy, "--policy", "tracking policy checkpoint") if config.policy else None
    critic_path = require_file(config.critic, "--critic", "critic checkpoint") if config.critic else None

    # Steps: generate (2), Realism, simulate, render (a tile each), write.
    n_tiles = len(models) * (2 if policy is not None else 1)
    bar = progress(total=len(models) + 2 + n_tiles + (policy is not None), desc="compare", unit="step")
    bar.set_postfix(now="generating", refresh=True)
    motions = generate_pair(config, models)
    bar.update(len(models))
    if motions_out is not None:
        motions_out.update(motions)

    realism: dict[str, float | None] = dict.fromkeys(models)
    if critic_path is not None:
        from robotmdm.learn.rl.critic import load_critic
        from robotmdm.learn.rl.critic import realism as realism_of

        critic = load_critic(critic_path, config.torch_device)
        realism = {name: realism_of(critic, m.features) for name, m in motions.items()}
    bar.update(1)

    tracked = {}
    if policy is not None:
        bar.set_postfix(now="simulating", refresh=True)
        results = track_motions(policy, list(motions.values()), device=config.render.device, seed=config.seed)
        tracked = dict(zip(motions, results, strict=True))
        bar.update(1)
    bar.set_postfix(now="rendering", refresh=True)

    first = next(iter(motions.values()))
    segments = Caption.from_motion(first).segments  # a timeline's (start, end, text); None for one prompt
    still = out.suffix.lower() == ".png"
    # A still renders only its frames (the caption of frame i reads the time i / fps: the same picture).
    frames = None
    if still:
        shown = as_states(first)
        shown = resample_states(shown, config.render.fps) if config.render.fps is not None else shown
        frames = still_frame_indices(shown.n_frames, config.still_frames, segments, shown.fps)
    tiles, labels = [], []
    for name, m in motions.items():
        cap = Caption(prompt=config.prompt, model="", realism=None, segments=segments)
        tiles.append(render_frames(m, config.render, caption=cap, frames=frames))
        labels.append(tile_label(name, "kinematic", realism[name]))
        bar.update(1)
    if tracked:
        sim_config = dataclasses.replace(config.render, ghost_offset=SIM_GHOST_OFFSET)
        for name, r in tracked.items():
            cap = TrackCaption(segments=segments, extra=errors_text(r.errors, r.fell, r.fall_time_s))
            tiles.append(render_frames(r.states, sim_config, ghost=motions[name], caption=cap, frames=frames))
            labels.append(tile_label(name, "simulated", realism[name]))
            bar.update(1)
    if still:
        write_png(still_rows(tiles, labels, len(frames)), out)
    else:
        video = grid(tiles, labels, columns=len(motions))
        fps = config.render.fps or next(iter(motions.values())).fps
        write_video(video, out, fps)

    summary = {
        "prompt": config.prompt,
        "timeline": first.meta.get("timeline") if config.timeline is not None else None,
        "seed": config.seed,
        "guidance": config.guidance,
        "guidance_interval": list(config.guidance_interval) if config.guidance_interval is not None else None,
        "seconds": first.duration_s if config.timeline is not None else config.seconds,
        "output": str(out),
        "models": {
            name: {
                "checkpoint": str(models[name]),
                "realism": realism[name],
                "joint_limit_violation": motions[name].meta.get("joint_limit_violation"),
                "guidance_interval": motions[name].meta.get("guidance_interval"),  # the one used (card or argument)
                "project_limits": motions[name].meta.get("project_limits"),  # projected onto the joint limits (card)
                **(
                    {
                        "tracking_errors": dict(tracked[name].errors),
                        "fell": bool(tracked[name].fell),
                        "fall_time_s": tracked[name].fall_time_s,
                    }
                    if name in tracked
                    else {}
                ),
            }
            for name in motions
        },
        "policy": str(policy) if policy is not None else None,
        "critic": str(critic_path) if critic_path is not None else None,
    }
    atomic_write_json(out.with_suffix(".json"), summary)
    bar.set_postfix(now="done", refresh=False)
    bar.update(1)
    bar.close()
    return summary
