"""``robotmdm demo``: one prompt through MDM and RobotMDM, tracked by the shipped policy in simulation.

Both models sample the prompt from the same seed (``learn.diffusion.generate``); the critic scores each motion
(Realism, ``learn.rl.critic.realism``); the policy tracks both in simulation (``learn.rl.track.simulate_tracking``
through ``render.compare``); a table of Realism and the five Table-3 tracking errors is printed; the
output folder gets the comparison video (kinematic row, simulated row with the reference as ghost),
its JSON summary, the RobotMDM motion (.npz) and a USD stage of it.

Runs on a CPU without downloads: prompts are embedded from the per-user cache or the caches shipped beside
the checkpoints (``<checkpoint>.texts.npz``, read only), exported to ``<out>/texts.npz``; a prompt that is in
none is embedded with the sentence encoder when it is installed (else one error line says so) and kept in
the per-user cache.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robotmdm.learn.checkpoint import shipped
from robotmdm.robot.errors import InputError

DEMO_PROMPT = "a person who performed a right-handed uppercut"
"""The default prompt (from the paper's figures); the pipeline always puts it into the text cache."""

MAKE_HINT = {
    "MDM": "make it with `robotmdm pipeline --config full` (or `robotmdm train-mdm`)",
    "RobotMDM": "make it with `robotmdm pipeline --config full` (or `robotmdm train-mdm` then `robotmdm finetune`)",
    "policy": "train one with `robotmdm train-policy` and `robotmdm export-policy`",
    "critic": "train one with `robotmdm train-critic`",
}


@dataclass
class DemoConfig:
    """``robotmdm demo``."""

    prompt: str = DEMO_PROMPT
    """Text prompt."""
    out: str = "runs/demo"
    """Output folder: compare.webm (+ .json), robotmdm.npz, robotmdm.usda, texts.npz, demo.json."""
    seconds: float = 4.0
    """Motion length [s]."""
    seed: int = 0
    """Sampling seed, the same for both models."""
    mdm: str = shipped("mdm.pt")
    """MDM checkpoint."""
    robotmdm: str = shipped("robotmdm.pt")
    """RobotMDM checkpoint."""
    policy: str = shipped("policy.pt")
    """Tracking policy checkpoint."""
    critic: str = shipped("critic.pt")
    """Motion-critic checkpoint (Realism)."""
    guidance: float = 2.5
    """Classifier-free guidance scale."""
    steps: int | None = None
    """Sampling steps (None: all diffusion steps)."""
    width: int = 320
    """Video tile width [px]."""
    height: int = 180
    """Video tile height [px]."""
    device: str | None = "cpu"
    """Warp device of the simulator and the renderer."""
    torch_device: str = "cpu"
    """Torch device of the diffusion models and the critic."""
    allow_encoder: bool = True
    """Embed a prompt missing from the shipped caches with the sentence encoder (when installed)."""


def _require(path: str, what: str) -> Path:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {what} checkpoint not found; {MAKE_HINT[what]}")
    return p


def demo_text_cache(config: DemoConfig, out: Path) -> Path:
    """``<out>/texts.npz``: the prompt's embedding, from the per-user cache or the checkpoints' shipped caches
    (read only), else from the encoder (then kept in the per-user cache: the next demo skips the encoder)."""
    from robotmdm.learn.diffusion.text_encoder import TextEmbedder, checkpoint_text_cache

    embedder = TextEmbedder(checkpoint_text_cache([config.mdm, config.robotmdm]), allow_encoder=config.allow_encoder)
    embedder.embed([config.prompt], "prompt")
    return embedder.cache.export(out / "texts.npz", [config.prompt])


def results_table(summary: dict[str, Any]) -> str:
    """Realism and the five tracking errors of MDM and RobotMDM side by side."""
    from robotmdm.kernels.tracking import ERROR_TERMS

    labels = {
        "root_lin_vel_mps": "root lin. vel. [m/s]",
        "root_ang_vel_radps": "root ang. vel. [rad/s]",
        "root_rot_deg": "root rot. [deg]",
        "upper_dof_deg": "upper-body DoFs [deg]",
        "lower_dof_deg": "lower-body DoFs [deg]",
    }
    models = summary["models"]
    names = list(models)
    lines = [f"{'':<24}" + "".join(f"{n:>12}" for n in names)]

    def num(x) -> str:
        return f"{x:>12.3f}" if isinstance(x, int | float) else f"{'n/a':>12}"

    lines.append(f"{'Realism (higher better)':<24}" + "".join(num(models[n].get("realism")) for n in names))
    for term in ERROR_TERMS:
        row = "".join(num(models[n].get("tracking_errors", {}).get(term)) for n in names)
        lines.append(f"{labels.get(term, term):<24}" + row)
    fell = []
    for n in names:
        m = models[n]
        fell.append(f"{'at ' + format(m['fall_time_s'], '.1f') + ' s' if m.get('fell') else 'no':>12}")
    lines.append(f"{'fell':<24}" + "".join(fell))
    return "\n".join(lines)


def run_demo(config: DemoConfig, echo: Callable[[str], None] = print) -> dict[str, Any]:
    """Generate, score, track, tabulate, render and export; returns the summary (also ``<out>/demo.json``)."""
    from robotmdm.learn.app.compare import CompareConfig, compare
    from robotmdm.render.usd_export import export_usd
    from robotmdm.render.video import RenderConfig
    from robotmdm.robot.fileio import atomic_write_json

    if not config.seconds > 0:
        raise InputError(f"--seconds: must be positive, got {config.seconds}")
    _require(config.mdm, "MDM")
    _require(config.robotmdm, "RobotMDM")
    _require(config.policy, "policy")
    _require(config.critic, "critic")
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = demo_text_cache(config, out)
    render = RenderConfig(width=config.width, height=config.height, device=config.device)
    motions: dict = {}
    summary = compare(
        CompareConfig(
            prompt=config.prompt, out=str(out / "compare.webm"), mdm=config.mdm, robotmdm=config.robotmdm,
            policy=config.policy, critic=config.critic, seed=config.seed, seconds=config.seconds,
            guidance=config.guidance, steps=config.steps, text_cache=str(cache), allow_encoder=False,
            torch_device=config.torch_device, render=render,
        ),
        motions_out=motions,
    )  # fmt: skip
    motion = motions["RobotMDM"]  # the motion of the video, for the files
    summary["motion"] = str(motion.save(out / "robotmdm.npz"))
    summary["usd"] = str(export_usd(motion, out / "robotmdm.usda"))
    atomic_write_json(out / "demo.json", summary)
    echo(f"prompt: {config.prompt!r} ({config.seconds:g} s, seed {config.seed})")
    echo(results_table(summary))
    echo(f"wrote {summary['output']}, {summary['usd']}, {summary['motion']}")
    return summary
