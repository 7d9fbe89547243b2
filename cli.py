"""RobotMDM command line: one subcommand per user task, each a thin wrapper over a library call.

User errors (bad paths, corrupt files, invalid arguments) print one line on stderr and exit with
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

COMMANDS: dict[str, Callable[[argparse.Namespace], int | None]] = {}


def command(name: str):
    def register(fn):
        COMMANDS[name] = fn
        return fn

    return register


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line with exit status 2 (argparse's own convention)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


# ----------------------------------------------------------------------------------------------
# robot
# ----------------------------------------------------------------------------------------------
@command("robot info")
def _robot_info(args: argparse.Namespace) -> int:
    from robotmdm.robot.info import robot_info_text

    print(robot_info_text(args.mjcf))
    return 0


def _add_robot(sub) -> None:
    p = sub.add_parser("robot", help="the robot description")
    s = p.add_subparsers(dest="robot_cmd", required=True, parser_class=_Parser)
    info = s.add_parser("info", help="DoFs, joint limits, actuators, mass, height")
    info.add_argument("--mjcf", default=None, help="MJCF file (default: the shipped biped)")


# ----------------------------------------------------------------------------------------------
# render and export
# ----------------------------------------------------------------------------------------------
@command("render")
def _render(args: argparse.Namespace) -> int:
    from robotmdm.render.video import Caption, RenderConfig, render_to_file
    from robotmdm.robot.motion import Motion

    motion = Motion.load(args.motion)
    ghost = Motion.load(args.ghost) if args.ghost else None
    config = RenderConfig(
        width=args.width,
        height=args.height,
        fps=args.fps,
        camera_distance=args.camera_distance,
        camera_azimuth=args.camera_azimuth,
        camera_elevation=args.camera_elevation,
        highlight_collisions=not args.no_highlight,
        ghost_offset=(0.0, args.ghost_offset, 0.0),
        caption=not args.no_caption,
        device=args.device,
    )
    caption = Caption.from_motion(motion, model=args.model or "")
    out = render_to_file(
        motion, args.out, config, ghost=ghost, caption=caption, frame=args.frame, sheet_frames=args.sheet
    )
    print(f"wrote {out}")
    return 0


@command("export-usd")
def _export_usd(args: argparse.Namespace) -> int:
    from robotmdm.render.usd_export import export_usd
    from robotmdm.robot.motion import Motion

    print(f"wrote {export_usd(Motion.load(args.motion), args.out)}")
    return 0


@command("export-csv")
def _export_csv(args: argparse.Namespace) -> int:
    from robotmdm.render.csv_export import export_csv
    from robotmdm.robot.motion import Motion

    print(f"wrote {export_csv(Motion.load(args.motion), args.out, rate_hz=args.rate)}")
    return 0


def _add_render(sub) -> None:
    r = sub.add_parser("render", help="render a motion to an .mp4 video or a .png still / contact sheet")
    r.add_argument("--motion", required=True, help="motion file (.npz)")
    r.add_argument("--out", required=True, help="output .mp4 (video) or .png (still at --frame, else sheet)")
    r.add_argument("--width", type=int, default=640, help="image width [px]")
    r.add_argument("--height", type=int, default=360, help="image height [px]")
    r.add_argument("--fps", type=float, default=None, help="output frame rate [Hz] (default: the motion's)")
    r.add_argument("--camera-distance", type=float, default=2.2, help="camera distance [m]")
    r.add_argument("--camera-azimuth", type=float, default=45.0, help="camera azimuth, 0 = from +x [deg]")
    r.add_argument("--camera-elevation", type=float, default=15.0, help="camera elevation [deg]")
    r.add_argument("--frame", type=int, default=None, help="for .png: render this one frame")
    r.add_argument("--sheet", type=int, default=6, help="for .png without --frame: frames in the contact sheet")
    r.add_argument("--ghost", default=None, help="reference motion (.npz) drawn as a translucent ghost")
    r.add_argument("--ghost-offset", type=float, default=0.0, help="sideways shift of the ghost [m]")
    r.add_argument("--model", default=None, help="model name for the caption (default: the motion's meta)")
    r.add_argument("--no-highlight", action="store_true", help="do not draw self-colliding bodies in red")
    r.add_argument("--no-caption", action="store_true", help="no caption line")
    r.add_argument("--device", default=None, help="Warp device (cpu, cuda:0; default: Warp's default)")

    u = sub.add_parser("export-usd", help="export a motion as a time-sampled USD stage")
    u.add_argument("--motion", required=True, help="motion file (.npz)")
    u.add_argument("--out", required=True, help="output .usda or .usd")

    c = sub.add_parser("export-csv", help="export joint positions and velocities as CSV")
    c.add_argument("--motion", required=True, help="motion file (.npz)")
    c.add_argument("--out", required=True, help="output .csv")
    c.add_argument("--rate", type=float, default=50.0, help="sample rate [Hz] (default: the 50 Hz control rate)")


# ----------------------------------------------------------------------------------------------
# motion diffusion model and evaluator
# ----------------------------------------------------------------------------------------------
def _mdm_config(args: argparse.Namespace):
    from robotmdm.learn.mdm import MDMConfig

    return MDMConfig(
        d_model=args.d_model,
        num_layers=args.layers,
        num_heads=args.heads,
        ff_dim=args.ff_dim,
        max_frames=args.max_frames,
        cond_drop_prob=args.cond_drop,
    )


@command("train-mdm")
def _train_mdm(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion import SchedulerConfig
    from robotmdm.learn.train_mdm import TrainMDMConfig, train_mdm

    config = TrainMDMConfig(
        dataset=args.dataset,
        out=args.out,
        text_cache=args.text_cache,
        allow_encoder=not args.no_encoder,
        minutes=args.minutes,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        lr=args.lr,
        ema_decay=args.ema_decay,
        velocity_weight=args.velocity_weight,
        checkpoint_minutes=args.checkpoint_minutes,
        seed=args.seed,
        device=args.device,
        resume=not args.no_resume,
        model=_mdm_config(args),
        diffusion=SchedulerConfig(num_train_timesteps=args.diffusion_steps),
    )
    res = train_mdm(config)
    print(f"wrote {res['path']} ({res['steps']} steps, loss {res['loss']}, {res['wall_time_s']:.0f} s)")
    return 0


@command("generate")
def _generate(args: argparse.Namespace) -> int:
    from robotmdm.learn.generate import generate, save_motions

    motions = generate(
        args.checkpoint,
        args.prompt,
        seconds=args.seconds,
        samples=args.samples,
        seed=args.seed,
        guidance=args.guidance,
        device=args.device,
        text_cache=args.text_cache,
        steps=args.steps,
        sampler=args.sampler,
        use_ema=not args.no_ema,
        allow_encoder=not args.no_encoder,
    )
    for path, m in zip(save_motions(motions, args.out), motions):
        print(f"wrote {path} (joint-limit violations in {100 * m.meta['joint_limit_violation']:.1f}% of frames)")
    return 0


@command("train-evaluator")
def _train_evaluator(args: argparse.Namespace) -> int:
    from robotmdm.learn.evaluator import TrainEvaluatorConfig, train_evaluator

    config = TrainEvaluatorConfig(
        dataset=args.dataset,
        out=args.out,
        text_cache=args.text_cache,
        allow_encoder=not args.no_encoder,
        minutes=args.minutes,
        max_steps=args.max_steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        resume=not args.no_resume,
    )
    res = train_evaluator(config)
    print(f"wrote {res['path']} ({res['steps']} steps, loss {res['loss']})")
    return 0


def _add_training_args(p, out: str) -> None:
    p.add_argument("--dataset", required=True, help="dataset folder (its 'train' split is used)")
    p.add_argument("--out", default=out, help=f"checkpoint file (default: {out}); resumed when it exists")
    p.add_argument("--text-cache", default=None, help="caption embedding cache .npz (default: <out>.texts.npz)")
    p.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    p.add_argument("--minutes", type=float, default=10.0, help="wall-clock budget [min]")
    p.add_argument("--max-steps", type=int, default=None, help="stop at this total step count")
    p.add_argument("--batch-size", type=int, default=64, help="motions per step")
    p.add_argument("--lr", type=float, default=1e-4, help="AdamW learning rate")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    p.add_argument("--no-resume", action="store_true", help="start over even if --out exists")


def _add_mdm(sub) -> None:
    t = sub.add_parser("train-mdm", help="train the text-to-motion diffusion model (MDM)")
    _add_training_args(t, "checkpoints/mdm.pt")
    t.add_argument("--ema-decay", type=float, default=0.9999, help="EMA decay of the weights")
    t.add_argument("--velocity-weight", type=float, default=0.0, help="weight of the velocity-consistency loss")
    t.add_argument("--checkpoint-minutes", type=float, default=5.0, help="checkpoint period [min]")
    t.add_argument("--diffusion-steps", type=int, default=50, help="diffusion steps T")
    t.add_argument("--d-model", type=int, default=256, help="transformer width")
    t.add_argument("--layers", type=int, default=4, help="transformer layers")
    t.add_argument("--heads", type=int, default=4, help="attention heads")
    t.add_argument("--ff-dim", type=int, default=512, help="feed-forward width")
    t.add_argument("--max-frames", type=int, default=300, help="longest motion [frames]")
    t.add_argument("--cond-drop", type=float, default=0.1, help="probability of dropping the text in training")

    g = sub.add_parser("generate", help="generate motions from text prompts")
    g.add_argument("--checkpoint", required=True, help="MDM checkpoint (.pt with its .json card)")
    g.add_argument("--prompt", action="append", required=True, help="text prompt (repeat for several)")
    g.add_argument("--seconds", type=float, default=10.0, help="motion length [s]")
    g.add_argument("--samples", type=int, default=1, help="motions per prompt")
    g.add_argument("--seed", type=int, default=0, help="random seed")
    g.add_argument("--guidance", type=float, default=2.5, help="classifier-free guidance scale s")
    g.add_argument("--steps", type=int, default=None, help="sampling steps (default: all diffusion steps)")
    g.add_argument("--sampler", choices=["ddpm", "ddim"], default=None, help="sampler (default: the model's)")
    g.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    g.add_argument("--out", default="generated", help="output folder for the .npz motions")
    g.add_argument("--text-cache", default=None, help="embedding cache .npz (default: <checkpoint>.texts.npz)")
    g.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    g.add_argument("--no-ema", action="store_true", help="use the raw weights instead of their EMA")

    e = sub.add_parser("train-evaluator", help="train the text/motion evaluator for R-precision, FID, ...")
    _add_training_args(e, "checkpoints/evaluator.pt")


# ----------------------------------------------------------------------------------------------
# dataset
# ----------------------------------------------------------------------------------------------
@command("dataset build")
def _dataset_build(args: argparse.Namespace) -> int:
    from robotmdm.robot.dataset import build_dataset, read_manifest
    from robotmdm.robot.library import LibraryConfig

    if args.clips < 1:
        from robotmdm.robot.errors import InputError

        raise InputError(f"--clips must be positive, got {args.clips}")
    config = LibraryConfig(seed=args.seed, n_clips=args.clips, workers=args.workers)
    out, built, seconds = build_dataset(args.out, config, progress=not args.quiet)
    m = read_manifest(out)
    verb = f"built in {seconds:.1f} s" if built else "up to date (cached)"
    print(f"dataset {out}: {m['n_clips']} clips, {m['hours']:.2f} hours, seed {args.seed}, {verb}")
    return 0


@command("dataset stats")
def _dataset_stats(args: argparse.Namespace) -> int:
    from robotmdm.robot.dataset import dataset_stats, format_stats

    print(format_stats(dataset_stats(args.dir, device=args.device)))
    return 0


def _add_dataset(sub) -> None:
    p = sub.add_parser("dataset", help="text-annotated motion datasets")
    s = p.add_subparsers(dest="dataset_cmd", required=True, parser_class=_Parser)
    b = s.add_parser("build", help="build the procedural motion library (cached by config and seed)")
    b.add_argument("--out", default="runs/dataset", help="output folder (default: runs/dataset)")
    b.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    b.add_argument("--clips", type=int, default=3600, help="number of clips (default: 3600)")
    b.add_argument("--workers", type=int, default=2, help="worker processes (default: 2)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    st = s.add_parser("stats", help="counts, defects and physical-check rates of a dataset")
    st.add_argument("dir", help="dataset folder")
    st.add_argument("--device", default="cpu", help="Warp device for the checks (default: cpu)")
    if "_add_dataset_import" in globals():
        _add_dataset_import(s)  # noqa: F821  (HumanML3D / BVH import commands, when present)


@command("dataset import-humanml3d")
def _dataset_import_humanml3d(args: argparse.Namespace) -> int:
    from robotmdm.robot.mocap.importer import import_humanml3d

    print(import_humanml3d(args.src, args.out, _import_config(args)).text())
    return 0


@command("dataset import-bvh")
def _dataset_import_bvh(args: argparse.Namespace) -> int:
    from robotmdm.robot.mocap.importer import import_bvh

    print(import_bvh(args.src_dir, args.captions, args.out, args.mapping, _import_config(args)).text())
    return 0


def _import_config(args: argparse.Namespace):
    from robotmdm.robot.mocap.importer import ImportConfig

    return ImportConfig(
        min_seconds=args.min_seconds,
        mirror=not args.no_mirror,
        units=getattr(args, "units", "auto"),
        up_axis=getattr(args, "up_axis", "auto"),
        progress=not args.quiet,
    )


def _add_dataset_import(s) -> None:
    def common(p):
        p.add_argument("--out", required=True, help="output dataset folder")
        p.add_argument("--min-seconds", type=float, default=2.0, help="drop shorter motions (default: 2)")
        p.add_argument("--no-mirror", action="store_true", help="do not add left/right mirrored copies")
        p.add_argument("--quiet", action="store_true", help="no progress bars")

    h = s.add_parser("import-humanml3d", help="retarget a HumanML3D folder (new_joints/, texts/) to the robot")
    h.add_argument("src", help="HumanML3D folder")
    common(h)
    b = s.add_parser("import-bvh", help="retarget a folder of BVH files with a captions CSV/TSV to the robot")
    b.add_argument("src_dir", help="folder of .bvh files (searched recursively)")
    b.add_argument("--captions", required=True, help="CSV/TSV: file, caption[, split]")
    b.add_argument("--mapping", default=None, help="JSON joint mapping (default: built-in CMU / Mixamo)")
    b.add_argument("--units", default="auto", help="auto, m, cm, mm, inch, cmu or metres per unit")
    b.add_argument("--up-axis", default="auto", help="auto, x, y or z (optionally -x, ...)")
    common(b)


# ----------------------------------------------------------------------------------------------
# profile
# ----------------------------------------------------------------------------------------------
@command("profile")
def _profile(args: argparse.Namespace) -> int:
    from robotmdm.kernels.rollout import profile_text

    print(profile_text(device=args.device, world_count=args.worlds, steps=args.steps))
    return 0


def _add_profile(sub) -> None:
    p = sub.add_parser("profile", help="per-kernel time table of the batched simulator step")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda where present)")
    p.add_argument("--worlds", type=int, default=64, help="number of parallel worlds")
    p.add_argument("--steps", type=int, default=20, help="policy steps to time")


# ----------------------------------------------------------------------------------------------
# parser and entry point
# ----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="robotmdm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_robot(sub)
    _add_profile(sub)
    _add_dataset(sub)
    _add_render(sub)
    _add_mdm(sub)
    return parser


def _command_name(args: argparse.Namespace) -> str:
    name = args.cmd
    nested = getattr(args, f"{args.cmd}_cmd", None)
    return f"{name} {nested}" if nested else name


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.errors import InputError

    args = build_parser().parse_args(argv)
    try:
        code = COMMANDS[_command_name(args)](args)
    except InputError as err:
        print(f"robotmdm: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robotmdm: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
