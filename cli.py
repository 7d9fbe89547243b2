"""RobotMDM command line: one subcommand per user task, each a thin wrapper over a library call.

User errors (bad paths, corrupt files, invalid arguments) print one line on stderr and exit with
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

COMMANDS: dict[str, Callable[[argparse.Namespace], int | None]] = {}


def _shipped(name: str) -> str:
    """A shipped checkpoint (repository's checkpoints/), whatever the working folder."""
    from pathlib import Path

    return str(Path(__file__).resolve().parent / "checkpoints" / name)


def _float_arg(text: str, flag: str) -> float:
    from robotmdm.robot.errors import InputError

    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{flag} {text}: expected a number") from None
    if not _finite(value):
        raise InputError(f"{flag} {text}: expected a finite number")
    return value


def _value_cap_arg(text: str) -> float | str | None:
    """finetune --value-cap: a number, 'none' (no cap), 'data' or 'data:Q' (resolved by finetune from the training
    clips: their best Realism, or its Q-quantile)."""
    from robotmdm.learn.diffusion.finetune import data_cap_quantile
    from robotmdm.robot.errors import InputError

    low = text.lower()
    if low == "none":
        return None
    if low == "data" or low.startswith("data:"):
        try:
            data_cap_quantile(low)
        except InputError:
            raise InputError(f"--value-cap {text}: expected 'data:Q' with 0 < Q <= 1") from None
        return low
    return _float_arg(text, "--value-cap")


# ----------------------------------------------------------------------------------------------
# argument types: every numeric, device and output flag is checked here, while parsing, before any
# heavy import or work (_Parser prints "robotmdm: error: CMD: argument --flag: ..." and exits 2)
# ----------------------------------------------------------------------------------------------
def _number_type(kind: type, ok: Callable[[float], bool], what: str, name: str):
    def parse(text: str):
        try:
            value = kind(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__name__ = name
    return parse


def _finite(v: float) -> bool:
    return v == v and v not in (float("inf"), float("-inf"))


finite_float = _number_type(float, _finite, "a finite number", "finite_float")
"""argparse type: any finite float (nan and inf are refused)."""
positive_float = _number_type(float, lambda v: _finite(v) and v > 0, "a positive finite number", "positive_float")
"""argparse type: a finite float > 0."""
nonneg_float = _number_type(float, lambda v: _finite(v) and v >= 0, "a finite number >= 0", "nonneg_float")
"""argparse type: a finite float >= 0."""
unit_float = _number_type(float, lambda v: _finite(v) and 0 <= v <= 1, "a number in [0, 1]", "unit_float")
"""argparse type: a float in [0, 1] (probabilities, decay rates)."""
positive_int = _number_type(int, lambda v: v >= 1, "a positive integer", "positive_int")
"""argparse type: an int >= 1."""
nonneg_int = _number_type(int, lambda v: v >= 0, "an integer >= 0", "nonneg_int")
"""argparse type: an int >= 0 (seeds, indices)."""


def device_name(text: str) -> str:
    """argparse type of --device / --torch-device: cpu, cuda or cuda:N that this machine has."""
    from robotmdm.robot.devices import check_device
    from robotmdm.robot.errors import InputError

    try:
        return check_device(text, "")
    except InputError as err:
        raise argparse.ArgumentTypeError(str(err).strip()) from None


def _writable(folder: bool):
    def parse(text: str) -> str:
        from robotmdm.robot.errors import InputError
        from robotmdm.robot.fileio import check_writable

        try:
            check_writable(text, "", folder=folder)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err).strip()) from None
        return text

    parse.__name__ = "output_folder" if folder else "output_file"
    return parse


output_file = _writable(folder=False)
"""argparse type of an output file: its folder must accept a new file (checked before any work)."""
output_folder = _writable(folder=True)
"""argparse type of an output folder: it (or its nearest existing parent) must be writable."""


def command(name: str):
    def register(fn):
        COMMANDS[name] = fn
        return fn

    return register


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line with exit status 2 (argparse's own convention).

    Every parser and subparser takes ``--verbose`` (before or after the subcommand): show the start-up
    messages hidden by default (Warp's CUDA-driver warning on CPU machines, the sentence encoder's
    weight-loading bar; ``robot/console.py``)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("conflict_handler", "resolve")  # a command may define its own --verbose
        super().__init__(*args, **kwargs)
        self.add_argument(
            "--verbose", action="store_true", default=argparse.SUPPRESS, help="show third-party start-up messages"
        )

    def error(self, message: str):
        # The same prefix as the InputError lines of main(); the subcommand is named after it.
        cmd = self.prog.partition(" ")[2]
        self.exit(2, f"robotmdm: error: {cmd + ': ' if cmd else ''}{message}\n")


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
    from robotmdm.robot.errors import InputError
    from robotmdm.robot.motion import Motion

    motion = Motion.load(args.motion)
    if args.sim and args.ghost:
        raise InputError("--ghost: not with --sim (the reference motion is the ghost)")
    ghost = Motion.load(args.ghost) if args.ghost else None
    offset = None if args.ghost_offset is None else (0.0, args.ghost_offset, 0.0)
    config = RenderConfig(
        width=args.width,
        height=args.height,
        fps=args.fps,
        camera_distance=args.camera_distance,
        camera_azimuth=args.camera_azimuth,
        camera_elevation=args.camera_elevation,
        highlight_collisions=not args.no_highlight,
        ghost_offset=offset or (0.0, 0.0, 0.0),
        caption=not args.no_caption,
        device=args.device,
    )
    caption = Caption.from_motion(motion, model=args.model or "")
    if args.sim:
        from robotmdm.learn.app.compare import render_tracked_to_file

        out = render_tracked_to_file(
            motion, args.sim, args.out, config, caption, frame=args.frame, sheet_frames=args.sheet, ghost_offset=offset
        )
        print(f"wrote {out}")
        return 0
    out = render_to_file(
        motion, args.out, config, ghost=ghost, caption=caption, frame=args.frame, sheet_frames=args.sheet
    )
    print(f"wrote {out}")
    return 0


@command("export-usd")
def _export_usd(args: argparse.Namespace) -> int:
    from robotmdm.render.usd_export import export_usd
    from robotmdm.robot.motion import Motion

    motion = Motion.load(args.motion)
    if args.sim:
        from robotmdm.learn.app.compare import export_tracked_usd

        print(f"wrote {export_tracked_usd(motion, args.sim, args.out, device=args.device)}")
        return 0
    print(f"wrote {export_usd(motion, args.out, rig=args.rig)}")
    return 0


@command("export-csv")
def _export_csv(args: argparse.Namespace) -> int:
    from robotmdm.render.csv_export import export_csv
    from robotmdm.robot.motion import Motion

    print(f"wrote {export_csv(Motion.load(args.motion), args.out, rate_hz=args.rate)}")
    return 0


@command("figures")
def _figures(args: argparse.Namespace) -> int:
    from robotmdm.render.figures import make_figures

    for path in make_figures(args.out, realism=args.realism, table2=args.table2, table3=args.table3):
        print(f"wrote {path}")
    return 0


@command("compare")
def _compare(args: argparse.Namespace) -> int:
    from robotmdm.learn.app.compare import CompareConfig, compare
    from robotmdm.render.video import RenderConfig

    config = CompareConfig(
        prompt=args.prompt or "",
        timeline=args.timeline,
        out=args.out,
        mdm=args.mdm,
        robotmdm=args.robotmdm,
        policy=None if args.policy.lower() == "none" else args.policy,
        critic=None if args.critic.lower() == "none" else args.critic,
        seed=args.seed,
        seconds=args.seconds,
        guidance=args.guidance,
        guidance_interval=args.guidance_interval,
        steps=args.steps,
        text_cache=args.text_cache,
        allow_encoder=not args.no_encoder,
        torch_device=args.torch_device,
        render=RenderConfig(width=args.width, height=args.height, device=args.device),
        still_frames=args.still_frames,
    )
    summary = compare(config)
    print(f"wrote {summary['output']}")
    return 0


def _add_guidance_interval(parser, help: str | None = None) -> None:
    """``--guidance-interval LO HI`` of every sampling subcommand (learn/diffusion/scheduler.py ``guidance_at``)."""
    parser.add_argument(
        "--guidance-interval", type=unit_float, nargs=2, metavar=("LO", "HI"), default=None,
        help=help or "apply the guidance only at noise fractions in (LO, HI] of the reverse process, elsewhere the "
        "conditional prediction alone (one pass instead of two); default: the model card's recommendation "
        "(recommend-sampling), else every step (0 1)",
    )  # fmt: skip


def _add_project_limits(parser, help: str) -> None:
    """``--project-limits / --no-project-limits`` (None when neither: the model card's recommendation)."""
    parser.add_argument("--project-limits", action=argparse.BooleanOptionalAction, default=None, help=help)


def _add_render(sub) -> None:
    r = sub.add_parser(
        "render", help="render a motion to a video (.webm for browsers, .mp4) or a .png still / contact sheet"
    )
    r.add_argument("--motion", required=True, help="motion file (.npz)")
    r.add_argument(
        "--out",
        type=output_file,
        required=True,
        help="output .webm (VP8 video, plays in browsers), .mp4 (MPEG-4 Part 2) or .png (still at --frame, else sheet)",
    )
    r.add_argument("--width", type=positive_int, default=640, help="image width [px]")
    r.add_argument("--height", type=positive_int, default=360, help="image height [px]")
    r.add_argument("--fps", type=positive_float, default=None, help="output frame rate [Hz] (default: the motion's)")
    r.add_argument("--camera-distance", type=positive_float, default=2.2, help="camera distance [m]")
    r.add_argument("--camera-azimuth", type=finite_float, default=45.0, help="camera azimuth, 0 = from +x [deg]")
    r.add_argument("--camera-elevation", type=finite_float, default=15.0, help="camera elevation [deg]")
    r.add_argument("--frame", type=nonneg_int, default=None, help="for .png: render this one frame")
    r.add_argument(
        "--sheet", type=positive_int, default=6, help="for .png without --frame: frames in the contact sheet"
    )
    r.add_argument("--ghost", default=None, help="reference motion (.npz) drawn as a translucent ghost")
    r.add_argument(
        "--ghost-offset",
        type=finite_float,
        default=None,
        help="sideways shift of the ghost [m] (default 0, with --sim 0.6)",
    )
    r.add_argument("--sim", default=None, metavar="POLICY", help="render the motion as tracked by this policy in sim")
    r.add_argument("--model", default=None, help="model name for the caption (default: the motion's meta)")
    r.add_argument("--no-highlight", action="store_true", help="do not draw self-colliding bodies in red")
    r.add_argument("--no-caption", action="store_true", help="no caption line")
    r.add_argument(
        "--device", type=device_name, default=None, help="Warp device (cpu, cuda:0; default: Warp's default)"
    )

    u = sub.add_parser("export-usd", help="export a motion as a time-sampled USD stage")
    u.add_argument("--motion", required=True, help="motion file (.npz)")
    u.add_argument("--out", type=output_file, required=True, help="output .usda or .usd")
    u.add_argument("--sim", default=None, metavar="POLICY", help="export the motion as tracked by this policy in sim")
    u.add_argument("--rig", default="skel", help="skel: UsdSkel character (default); xform: nested Xforms")
    u.add_argument(
        "--device",
        type=device_name,
        default=None,
        help="simulation device for --sim (cpu, cuda:0; default: CUDA if any)",
    )

    c = sub.add_parser("export-csv", help="export joint positions and velocities as CSV")
    c.add_argument("--motion", required=True, help="motion file (.npz)")
    c.add_argument("--out", type=output_file, required=True, help="output .csv")
    c.add_argument(
        "--rate", type=positive_float, default=50.0, help="sample rate [Hz] (default: the 50 Hz control rate)"
    )

    f = sub.add_parser("figures", help="paper Fig. 3 (Realism histogram + CCDF) and Tables 2/3 from evaluation JSON")
    f.add_argument("--realism", default=None, help='JSON {"sets": {"MDM": [values], "RobotMDM": [...]}}')
    f.add_argument("--table2", default=None, help="Table 2 JSON (schema: render/figures.py)")
    f.add_argument("--table3", default=None, help="Table 3 JSON (schema: render/figures.py)")
    f.add_argument(
        "--out", type=output_folder, required=True, help="output folder (fig3_realism.png, table2.md, table3.md)"
    )

    m = sub.add_parser("compare", help="MDM vs RobotMDM for one prompt and seed: kinematic and simulated, a grid video")
    m.add_argument("--prompt", default=None, help="text prompt (or --timeline)")
    m.add_argument(
        "--timeline", default=None, help="'0-4: text; 4-7: text' (seconds) or a .json/.csv of segments, as generate"
    )
    m.add_argument(
        "--out",
        type=output_file,
        required=True,
        help="output .webm (VP8) or .mp4 (MPEG-4 Part 2) video, or .png still (a .json summary beside it)",
    )
    m.add_argument("--still-frames", type=positive_int, default=6, help="frames per row of a .png still")
    m.add_argument("--mdm", default=_shipped("mdm.pt"), help="MDM checkpoint (default: checkpoints/mdm.pt)")
    m.add_argument(
        "--robotmdm", default=_shipped("robotmdm.pt"), help="RobotMDM checkpoint (default: checkpoints/robotmdm.pt)"
    )
    m.add_argument(
        "--policy",
        default=_shipped("policy.pt"),
        help="tracking policy of the simulated row (default: the shipped one; none: no row)",
    )
    m.add_argument(
        "--critic",
        default=_shipped("critic.pt"),
        help="motion critic for Realism in the labels (default: the shipped one; none: no Realism)",
    )
    m.add_argument("--seed", type=nonneg_int, default=0, help="sampling seed, the same for both models")
    m.add_argument("--seconds", type=positive_float, default=5.0, help="motion length [s] (default: 5)")
    m.add_argument("--guidance", type=finite_float, default=2.5, help="classifier-free guidance scale s")
    _add_guidance_interval(m)
    m.add_argument("--steps", type=positive_int, default=None, help="sampling steps (default: all diffusion steps)")
    m.add_argument(
        "--text-cache",
        default=None,
        help="embedding cache .npz (default: the per-user cache, reading <checkpoint>.texts.npz)",
    )
    m.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    m.add_argument("--width", type=positive_int, default=480, help="tile width [px]")
    m.add_argument("--height", type=positive_int, default=270, help="tile height [px]")
    m.add_argument("--torch-device", type=device_name, default="cpu", help="torch device of the models (cpu, cuda)")
    m.add_argument(
        "--device",
        type=device_name,
        default=None,
        help="Warp device of renderer and simulator (default: Warp's default)",
    )


# ----------------------------------------------------------------------------------------------
# motion diffusion model and evaluator
# ----------------------------------------------------------------------------------------------
def _mdm_config(args: argparse.Namespace):
    from dataclasses import replace

    from robotmdm.learn.diffusion.mdm import PRESETS

    base = PRESETS[args.preset]  # explicit shape flags override the preset's fields
    shape = {"d_model": args.d_model, "num_layers": args.layers, "num_heads": args.heads, "ff_dim": args.ff_dim}
    shape = {k: v for k, v in shape.items() if v is not None}
    return replace(base, **shape, max_frames=args.max_frames, cond_drop_prob=args.cond_drop)


@command("train-mdm")
def _train_mdm(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.scheduler import SchedulerConfig
    from robotmdm.learn.diffusion.train_mdm import TrainMDMConfig, train_mdm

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
        init=args.init,
        lr_warmup_steps=args.lr_warmup_steps,
        lr_decay=args.lr_decay,
        lr_final_fraction=args.lr_final_fraction,
        compile=args.compile,
        data_filter=args.data_filter,
    )
    res = train_mdm(config)
    print(f"wrote {res['path']} ({res['steps']} steps, loss {res['loss']}, {res['wall_time_s']:.0f} s)")
    return 0


@command("generate")
def _generate(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.generate import generate, save_motions

    checkpoint = args.checkpoint or _shipped(f"{args.model}.pt")
    if args.timeline or args.keyframe or args.root_path or args.keep_body or args.body_from:
        from robotmdm.learn.diffusion.timeline import ComposeConfig, generate_composed

        if args.bf16:
            from robotmdm.robot.errors import InputError

            raise InputError(
                "--bf16: single prompts only (not with --timeline, --keyframe, --root-path, --keep-body or --body-from)"
            )

        config = ComposeConfig(
            checkpoint=checkpoint,
            timeline=args.timeline,
            prompts=args.prompt or [],
            seconds=args.seconds,
            samples=args.samples,
            seed=args.seed,
            guidance=args.guidance,
            guidance_interval=args.guidance_interval,
            steps=args.steps,
            sampler=args.sampler,
            transition_s=args.transition,
            method=args.transition_method,
            raw_seams=args.raw_seams,
            plant_feet=_plant_feet(args),
            project_limits=args.project_limits,
            keyframes=args.keyframe or [],
            root_path=args.root_path,
            body_from=args.body_from,
            keep_body=args.keep_body,
            device=args.device,
            text_cache=args.text_cache,
            allow_encoder=not args.no_encoder,
            use_ema=not args.no_ema,
        )
        if args.candidates is not None or args.verify:
            from robotmdm.learn.app.verified import generate_composed_verified

            return _write_verified(lambda: generate_composed_verified(config, _select_config(args)), args)
        motions = generate_composed(config)
        for path, m in zip(save_motions(motions, args.out), motions):
            limit = 100 * m.meta["joint_limit_violation"]
            print(f"wrote {path} ({m.duration_s:.1f} s, joint-limit violations in {limit:.1f}% of frames)")
        return 0
    if not args.prompt:
        from robotmdm.robot.errors import InputError

        raise InputError("generate: give --prompt (or --timeline)")
    if args.candidates is not None or args.verify:
        from robotmdm.learn.app.verified import VerifiedGenerateConfig, generate_verified

        cfg = VerifiedGenerateConfig(
            **vars(_select_config(args)), checkpoint=checkpoint, prompts=args.prompt, seconds=args.seconds,
            guidance=args.guidance, steps=args.steps, sampler=args.sampler, text_cache=args.text_cache,
            use_ema=not args.no_ema, allow_encoder=not args.no_encoder, plant_feet=_plant_feet(args),
            guidance_interval=args.guidance_interval, project_limits=args.project_limits, bf16=args.bf16,
        )  # fmt: skip
        return _write_verified(lambda: generate_verified(cfg), args)
    motions = generate(
        checkpoint,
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
        plant_feet=_plant_feet(args),
        guidance_interval=args.guidance_interval,
        project_limits=args.project_limits,
        bf16=args.bf16,
    )
    for path, m in zip(save_motions(motions, args.out), motions):
        print(f"wrote {path} (joint-limit violations in {100 * m.meta['joint_limit_violation']:.1f}% of frames)")
    return 0


def _plant_feet(args: argparse.Namespace) -> bool:
    """``generate``'s foot planting: on unless --no-plant-feet, or a --root-path sets the root's path."""
    from robotmdm.robot.errors import InputError

    if args.plant_feet and args.no_plant_feet:
        raise InputError("--plant-feet and --no-plant-feet: give one of them")
    return args.plant_feet or (not args.no_plant_feet and not args.root_path)


def _select_config(args: argparse.Namespace):
    """``generate --candidates N [--verify]``: the ranking and verification settings."""
    from robotmdm.learn.app.verified import SelectConfig
    from robotmdm.robot.errors import InputError

    if args.samples != 1:
        raise InputError("--samples: --candidates returns one motion per prompt (the best of N); leave --samples 1")
    return SelectConfig(
        candidates=16 if args.candidates is None else args.candidates, verify=args.verify, top_k=args.verify_top,
        critic=args.critic, policy=args.policy, device=args.device, sim_device=args.sim_device,
        randomize=args.randomize, draws=args.verify_draws, seed=args.seed, rounds=args.verify_rounds,
    )  # fmt: skip


def _write_verified(run, args: argparse.Namespace) -> int:
    """Run ``run()`` (a VerifiedResult), write its motions and verification.json, print one line per motion."""
    import sys

    from robotmdm.learn.app.verified import write_verified

    res = run()
    for path, m in zip(write_verified(res, args.out), res.motions):
        s, c = m.meta["selection"], m.meta.get("certificate")
        line = f"wrote {path} (best of {s['candidates']} by the critic, Realism {s['realism_pessimistic']:.2f}"
        if c is not None:
            line += ", verified: " + ("did not fall" if not c["fell"] else c["failure"])
            if c.get("draws", 1) > 1:
                line += f"; stood on {c['stood_draws']} of {c['draws']} randomised robots"
        print(line + ")")
    for f in res.failures:
        print(f, file=sys.stderr)
    return 0


@command("train-evaluator")
def _train_evaluator(args: argparse.Namespace) -> int:
    from robotmdm.learn.evaluation.evaluator import TrainEvaluatorConfig, train_evaluator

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
    p.add_argument(
        "--out", type=output_file, default=out, help=f"checkpoint file (default: {out}); resumed when it exists"
    )
    p.add_argument("--text-cache", default=None, help="caption embedding cache .npz (default: <out>.texts.npz)")
    p.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    p.add_argument("--minutes", type=positive_float, default=10.0, help="wall-clock budget [min]")
    p.add_argument("--max-steps", type=positive_int, default=None, help="stop at this total step count")
    p.add_argument("--batch-size", type=positive_int, default=64, help="motions per step")
    p.add_argument("--lr", type=positive_float, default=1e-4, help="AdamW learning rate")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed")
    p.add_argument("--device", type=device_name, default="cpu", help="torch device (cpu, cuda)")
    p.add_argument("--no-resume", action="store_true", help="start over even if --out exists")


def _add_mdm(sub) -> None:
    t = sub.add_parser("train-mdm", help="train the text-to-motion diffusion model (MDM)")
    _add_training_args(t, "checkpoints/mdm.pt")
    t.add_argument("--ema-decay", type=unit_float, default=0.9999, help="EMA decay of the weights")
    t.add_argument("--velocity-weight", type=nonneg_float, default=0.0, help="weight of the velocity-consistency loss")
    t.add_argument("--checkpoint-minutes", type=positive_float, default=5.0, help="checkpoint period [min]")
    t.add_argument("--diffusion-steps", type=positive_int, default=50, help="diffusion steps T")
    t.add_argument(
        "--preset", choices=["shipped", "paper"], default="shipped",
        help="denoiser shape: shipped (4 layers x 256, ff 512) or paper (8 x 512, ff 1024, 4 heads)",
    )  # fmt: skip
    t.add_argument("--d-model", type=positive_int, default=None, help="transformer width (default: the preset's)")
    t.add_argument("--layers", type=positive_int, default=None, help="transformer layers (default: the preset's)")
    t.add_argument("--heads", type=positive_int, default=None, help="attention heads (default: the preset's)")
    t.add_argument("--ff-dim", type=positive_int, default=None, help="feed-forward width (default: the preset's)")
    t.add_argument("--init", default=None, help="warm start from this MDM checkpoint or slim export (same shape)")
    t.add_argument("--lr-warmup-steps", type=nonneg_int, default=0, help="linear lr warm-up of this run [steps]")
    t.add_argument(
        "--lr-decay", choices=["none", "linear", "cosine"], default="none",
        help="decay the lr from --lr at this run's start to --lr-final-fraction x --lr at --max-steps (needs it)",
    )  # fmt: skip
    t.add_argument(
        "--lr-final-fraction", type=unit_float, default=0.0, help="lr at --max-steps as a fraction of --lr (decay)"
    )
    t.add_argument(
        "--compile", action="store_true",
        help="torch.compile the denoiser (experimental: it failed on an H100 with torch 2.11; docs/RESULTS.md)",
    )  # fmt: skip
    t.add_argument(
        "--data-filter", choices=["all", "clean"], default="all",
        help="training clips: all (the paper), or clean: only those without a defect label (unlabelled data keeps all)",
    )  # fmt: skip
    t.add_argument("--max-frames", type=positive_int, default=300, help="longest motion [frames]")
    t.add_argument("--cond-drop", type=unit_float, default=0.1, help="probability of dropping the text in training")

    g = sub.add_parser("generate", help="generate motions from text prompts")
    g.add_argument(
        "--model", choices=["mdm", "robotmdm"], default="robotmdm", help="shipped model (checkpoints/MODEL.pt)"
    )
    g.add_argument("--checkpoint", default=None, help="any MDM checkpoint (.pt with its .json card) instead of --model")
    g.add_argument("--prompt", action="append", default=None, help="text prompt (repeat for several)")
    g.add_argument(
        "--timeline", default=None, help="'0-4: text; 4-7: text' (seconds) or a .json/.csv of segments: one long motion"
    )
    # default: learn.diffusion.timeline.DEFAULT_TRANSITION_S (a literal: --help imports no torch; tests check it)
    g.add_argument("--transition", type=nonneg_float, default=4.0, help="overlap of neighbouring windows [s]")
    g.add_argument("--transition-method", choices=["blend", "continue"], default="blend", help="how windows join")
    g.add_argument(
        "--raw-seams", action="store_true", help="keep a timeline's seams as sampled (not projected onto joint speeds)"
    )
    g.add_argument(
        "--plant-feet", action="store_true",
        help="re-derive the root's path from the planted feet so they do not slide (the default, except with "
        "--root-path, which it cannot be combined with)",
    )  # fmt: skip
    g.add_argument("--no-plant-feet", action="store_true", help="keep the root's path as sampled (feet may slide)")
    _add_project_limits(
        g, "project each motion onto the robot's joint ranges, speeds and accelerations (smoothed, timing kept; "
        "as import-bvh does for mocap); the motion's .json says what changed. Default: the model card's "
        "recommendation (recommend-sampling), else off",
    )  # fmt: skip
    g.add_argument(
        "--keyframe", action="append", default=None, help="TIME=motion.npz[:FRAME], TIME=pose.json or keyframes.json"
    )
    g.add_argument("--root-path", default=None, help="waypoints 'T:X,Y; ...' [s, m] or a .json/.csv (t, x, y)")
    g.add_argument("--keep-body", choices=["upper", "lower"], default=None, help="body part kept from --body-from")
    g.add_argument("--body-from", default=None, help="motion (.npz) whose --keep-body part the motion keeps")
    g.add_argument("--seconds", type=positive_float, default=10.0, help="motion length [s] (default: 10)")
    g.add_argument("--samples", type=positive_int, default=1, help="motions per prompt")
    g.add_argument("--seed", type=nonneg_int, default=0, help="random seed")
    g.add_argument("--guidance", type=finite_float, default=2.5, help="classifier-free guidance scale s")
    _add_guidance_interval(g)
    g.add_argument("--steps", type=positive_int, default=None, help="sampling steps (default: all diffusion steps)")
    g.add_argument("--sampler", choices=["ddpm", "ddim"], default=None, help="sampler (default: the model's)")
    g.add_argument("--device", type=device_name, default="cpu", help="torch device (cpu, cuda)")
    g.add_argument("--out", type=output_folder, default="generated", help="output folder for the .npz motions")
    g.add_argument(
        "--text-cache",
        default=None,
        help="embedding cache .npz (default: the per-user cache, reading <checkpoint>.texts.npz)",
    )
    g.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    g.add_argument("--no-ema", action="store_true", help="use the raw weights instead of their EMA")
    g.add_argument(
        "--bf16", action="store_true",
        help="sample under bfloat16 autocast (1.6-2.7x faster on a CPU with AVX-512 BF16, motions within ~1 %% RMS)",
    )  # fmt: skip
    g.add_argument("--candidates", type=positive_int, default=None, help="sample N per prompt, keep the critic's best")
    g.add_argument(
        "--verify", action="store_true", help="track the best candidates in simulation, keep one that stands"
    )
    g.add_argument("--verify-top", type=positive_int, default=4, help="candidates per prompt tracked with --verify")
    g.add_argument("--critic", default=None, help="critic that ranks candidates (default: checkpoints/critic.pt)")
    g.add_argument("--policy", default=None, help="tracking policy of --verify (default: checkpoints/policy.pt)")
    g.add_argument("--sim-device", default=None, help="Warp device of --verify (default: CUDA where present)")
    g.add_argument("--randomize", action="store_true", help="--verify on the randomised robot with pushes")
    g.add_argument(
        "--verify-draws", type=positive_int, default=1,
        help="with --verify --randomize: randomised robots each candidate must stand on (its certificate: the worst)",
    )  # fmt: skip
    g.add_argument(
        "--verify-rounds", type=positive_int, default=1, metavar="R",
        help="with --verify: when none of a prompt's (or timeline's) tracked candidates stands, sample N fresh ones "
        "and verify again, up to R rounds in all",
    )  # fmt: skip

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
    from robotmdm.kernels.motion_checks import dataset_check_stats
    from robotmdm.robot.dataset import format_stats

    print(format_stats(dataset_check_stats(args.dir, device=args.device)))
    return 0


def _add_dataset(sub) -> None:
    p = sub.add_parser("dataset", help="text-annotated motion datasets")
    s = p.add_subparsers(dest="dataset_cmd", required=True, parser_class=_Parser)
    b = s.add_parser("build", help="build the procedural motion library (cached by config and seed)")
    b.add_argument("--out", type=output_folder, default="runs/dataset", help="output folder (default: runs/dataset)")
    b.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default: 0)")
    b.add_argument("--clips", type=positive_int, default=3600, help="number of clips (default: 3600)")
    b.add_argument("--workers", type=positive_int, default=2, help="worker processes (default: 2)")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    st = s.add_parser("stats", help="counts, defects and physical-check rates of a dataset")
    st.add_argument("dir", help="dataset folder")
    st.add_argument("--device", type=device_name, default="cpu", help="Warp device for the checks (default: cpu)")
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


@command("dataset import-deepmimic")
def _dataset_import_deepmimic(args: argparse.Namespace) -> int:
    from robotmdm.robot.mocap.importer import import_deepmimic

    print(import_deepmimic(args.src_dir, args.out, args.character, args.captions, _import_config(args)).text())
    return 0


@command("dataset augment")
def _dataset_augment(args: argparse.Namespace) -> int:
    import json

    from robotmdm.robot.augment import AugmentConfig, augment_dataset
    from robotmdm.robot.errors import InputError

    for flag, (lo, hi), unit in (("--twist-hz", args.twist_hz, "Hz"), ("--turn-window-s", args.turn_window_s, "s")):
        if not 0.0 < lo <= hi:
            raise InputError(f"{flag} {lo} {hi}: give 0 < LO <= HI [{unit}]")
    lo, hi = args.bend_crouch_rad
    if not 0.0 <= lo <= hi:
        raise InputError(f"--bend-crouch-rad {lo} {hi}: give 0 <= LO <= HI [rad]")
    if args.bend_deg > 90.0:
        raise InputError(f"--bend-deg {args.bend_deg}: give at most 90 [deg] (the torso horizontal)")
    if not 0.0 <= args.turn_pivot <= 1.0:
        raise InputError(f"--turn-pivot {args.turn_pivot}: give a share in [0, 1]")
    cfg = AugmentConfig(
        copies=args.copies, seed=args.seed, twist_deg=args.twist_deg, twist_hz=tuple(args.twist_hz),
        turn_deg=args.turn_deg, turn_window_s=tuple(args.turn_window_s), turn_pivot=args.turn_pivot,
        bend_deg=args.bend_deg, bend_crouch_rad=tuple(args.bend_crouch_rad), bend_count=args.bend_count,
    )  # fmt: skip
    res = augment_dataset(args.src, args.out, cfg, not args.only_augmented, not args.quiet, args.workers)
    print(json.dumps(res, indent=2))
    return 0


def _import_config(args: argparse.Namespace):
    from robotmdm.robot.mocap.feasibility import FeasibilityConfig
    from robotmdm.robot.mocap.importer import ImportConfig
    from robotmdm.robot.mocap.retarget import RetargetConfig

    return ImportConfig(
        min_seconds=args.min_seconds,
        mirror=not args.no_mirror,
        units=getattr(args, "units", "auto"),
        up_axis=getattr(args, "up_axis", "auto"),
        progress=not args.quiet,
        repeat_loops=not getattr(args, "no_repeat_loops", False),
        retarget=RetargetConfig(w_foot_flat=args.flat_feet),
        feasibility=FeasibilityConfig(enabled=not args.no_project, balance=args.rebalance),
    )


def _add_dataset_import(s) -> None:
    def common(p):
        p.add_argument("--out", type=output_folder, required=True, help="output dataset folder")
        p.add_argument("--min-seconds", type=nonneg_float, default=2.0, help="drop shorter motions (default: 2)")
        p.add_argument("--no-mirror", action="store_true", help="do not add left/right mirrored copies")
        p.add_argument(
            "--no-project", action="store_true",
            help="keep the retargeted reference as it is (default: project it onto the robot's joint ranges, "
            "speeds and accelerations, smoothed, feet on the ground; the raw one goes to OUT/unprojected)",
        )  # fmt: skip
        p.add_argument(
            "--rebalance", action="store_true",
            help="before the projection, shift the body over the feet where the robot's CoM leaves them (IK again)",
        )  # fmt: skip
        p.add_argument(
            "--flat-feet", type=nonneg_float, default=0.01, metavar="W",
            help="weight of the IK's flat-sole residual on the source's contact frames (default: 0.01; 0.3 keeps "
            "stance feet flat on the ground, as the robot's rigid soles stand, for about 0.15 cm more keypoint error)",
        )  # fmt: skip
        p.add_argument("--quiet", action="store_true", help="no progress bars")

    h = s.add_parser("import-humanml3d", help="retarget a HumanML3D folder (new_joints/, texts/) to the robot")
    h.add_argument("src", help="HumanML3D folder")
    common(h)
    b = s.add_parser("import-bvh", help="retarget a folder of BVH files with a captions CSV/TSV to the robot")
    b.add_argument("src_dir", help="folder of .bvh files (searched recursively)")
    b.add_argument("--captions", required=True, help="CSV/TSV: file, caption[, split]")
    from robotmdm.robot.mocap.keypoints import KEYPOINTS

    b.add_argument(
        "--mapping", default=None,
        help="JSON joint mapping (default: built-in CMU / Mixamo): {\"pelvis\": \"Hips\", ...} or {\"mapping\": "
        "{...}, \"units\": \"cm\", \"up_axis\": \"y\"}, naming the BVH joint of every keypoint: "
        + ", ".join(KEYPOINTS),
    )  # fmt: skip
    b.add_argument("--units", default="auto", help="auto, m, cm, mm, inch, cmu or metres per unit")
    b.add_argument("--up-axis", default="auto", help="auto, x, y or z (optionally -x, ...)")
    common(b)
    d = s.add_parser(
        "import-deepmimic", help="retarget a folder of DeepMimic humanoid3d motion files with a captions CSV/TSV"
    )
    d.add_argument(
        "src_dir", help="folder of DeepMimic motion files (*.txt, *.json with 'Frames'; searched recursively)"
    )
    d.add_argument(
        "--character", default=None,
        help="DeepMimic character file (default: humanoid3d.txt in SRC_DIR or its parent)",
    )  # fmt: skip
    d.add_argument("--captions", required=True, help="CSV/TSV: file, caption[, split]")
    d.add_argument("--no-repeat-loops", action="store_true",
                   help="keep 'Loop: wrap' clips shorter than --min-seconds as one cycle (then dropped)")  # fmt: skip
    common(d)
    a = s.add_parser("augment", help="augmented copies (tilt, crouch, toe-out, arm posture, time warp, mirror)")
    a.add_argument("src", help="dataset folder")
    a.add_argument("--out", type=output_folder, required=True, help="output dataset folder")
    a.add_argument("--copies", type=positive_int, default=2, help="augmented copies per clip (default: 2)")
    a.add_argument("--only-augmented", action="store_true", help="write only the copies, not the source clips")
    a.add_argument("--workers", type=positive_int, default=1, help="worker processes (default: 1)")
    a.add_argument("--seed", type=nonneg_int, default=0, help="random seed (default: 0)")
    for flag, default, metavar, text in (  # the pelvis twist and the turn while stepping (robot/augment.py)
        (
            "--twist-deg",
            0.0,
            None,
            "pelvis twist peak up to this [deg], compensated at the hips, feet kept planted (default: 0, none)",
        ),
        ("--twist-hz", [0.3, 1.5], ("LO", "HI"), "frequencies of the twist's three sines [Hz] (default: 0.3 1.5)"),
        (
            "--turn-deg",
            0.0,
            None,
            "turn while stepping by up to this in all [deg], planted feet keep their heading (default: 0, none)",
        ),
        (
            "--turn-window-s",
            [0.8, 2.5],
            ("LO", "HI"),
            "the turn is spread over a window of U(LO, HI) seconds of stepping (default: 0.8 2.5)",
        ),
        (
            "--turn-pivot",
            0.0,
            None,
            "up to this share of each step's turn pivots the planted foot, the rest at the hip (default: 0)",
        ),
        (
            "--bend-deg",
            0.0,
            None,
            "bend forward at the hips by up to this [deg] once, with bent knees, over a window of double support, the "
            "body moved back over the feet (default: 0, none)",
        ),
        (
            "--bend-crouch-rad",
            [0.0, 1.2],
            ("LO", "HI"),
            "knee bend U(LO, HI) [rad] that goes with the bend (default: 0 1.2)",
        ),
    ):
        nargs = 2 if metavar else None  # LO HI pairs
        a.add_argument(flag, type=nonneg_float, default=default, metavar=metavar, nargs=nargs, help=text)
    a.add_argument(
        "--bend-count", type=positive_int, default=1,
        help="up to this many bends in a row, U{1..N}, upright in between, each after the first 0.6-1 of its depth, "
        "as many as the window holds (default: 1)",
    )  # fmt: skip
    a.add_argument("--quiet", action="store_true", help="no progress bar")


# ----------------------------------------------------------------------------------------------
# RobotMDM: fine-tuning, Table 2, text-embedding cache
# ----------------------------------------------------------------------------------------------
@command("finetune")
def _finetune(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.finetune import FinetuneConfig, finetune

    config = FinetuneConfig(
        mdm=args.mdm,
        critic=args.critic,
        dataset=args.dataset,
        out=args.out,
        text_cache=args.text_cache,
        allow_encoder=not args.no_encoder,
        minutes=args.minutes,
        max_steps=args.max_steps,
        lr=args.lr,
        beta=args.beta,
        value_cap=_value_cap_arg(args.value_cap),
        critic_guidance=args.critic_guidance,
        critic_max_step_fraction=args.critic_max_step_fraction,
        critic_columns=args.critic_columns,
        anchor_coef=args.anchor_coef,
        anchor=args.anchor,
        anchor_columns=args.anchor_columns,
        data_filter=args.data_filter,
        data_keep_fraction=args.data_keep_fraction,
        policy=args.policy,
        batch_size=args.batch_size,
        ema_decay=args.ema_decay,
        checkpoint_minutes=args.checkpoint_minutes,
        seed=args.seed,
        device=args.device,
        resume=not args.no_resume,
    )
    res = finetune(config)
    m = res["metrics"]
    print(f"wrote {res['path']} ({res['steps']} steps, L_MDM {m['l_mdm']}, realism {m['realism']})")
    return 0


@command("evaluate table2")
def _evaluate_table2(args: argparse.Namespace) -> int:
    from robotmdm.learn.evaluation.table2 import Table2Config, evaluate_table2
    from robotmdm.robot.errors import name_value_pairs

    config = Table2Config(
        dataset=args.dataset,
        mdm=args.mdm,
        robotmdm=args.robotmdm,
        extra_models=name_value_pairs(args.extra, "--extra", "NAME=CHECKPOINT"),
        critic=args.critic,
        evaluator=args.evaluator,
        policy=args.policy,
        out=args.out,
        text_cache=args.text_cache,
        allow_encoder=not args.no_encoder,
        replications=args.replications,
        max_motions=args.max_motions,
        mm_texts=args.mm_texts,
        mm_generations=args.mm_generations,
        guidance=args.guidance,
        guidance_interval=args.guidance_interval,
        steps=args.steps,
        sampler=args.sampler,
        physdiff_timestep=args.physdiff_timestep,
        batch_size=args.batch_size,
        seed=args.seed,
        save_embeddings=args.save_embeddings,
        device=args.device,
        resume=args.resume,
        project_limits=args.project_limits,
    )
    res = evaluate_table2(config)
    for path in res["paths"]:
        print(f"wrote {path}")
    return 0


@command("embed-texts")
def _embed_texts(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.text_encoder import precompute_embeddings
    from robotmdm.robot.dataset import load_dataset

    texts = (load_dataset(args.dataset).captions() if args.dataset else []) + list(args.prompt or [])
    if not texts:
        from robotmdm.robot.errors import InputError

        raise InputError("embed-texts: give --dataset and/or --prompt")
    path = precompute_embeddings(texts, args.out, cache=args.cache)
    print(f"wrote {path} ({len(set(texts))} texts)")
    return 0


def _evaluate_subparsers(sub):
    """The subparsers of ``robotmdm evaluate``, created by whichever section asks first (cached on ``sub``)."""
    s = getattr(sub, "_evaluate_s", None)
    if s is None:
        p = sub.add_parser("evaluate", help="evaluation tables (Table 2, tracking)")
        s = p.add_subparsers(dest="evaluate_cmd", required=True, parser_class=_Parser)
        sub._evaluate_s = s
    return s


def _add_robotmdm(sub) -> None:
    f = sub.add_parser("finetune", help="RobotMDM: fine-tune MDM with the frozen critic (Eq. 7)")
    f.add_argument("--mdm", required=True, help="starting MDM checkpoint (from train-mdm)")
    f.add_argument("--critic", required=True, help="frozen motion-critic checkpoint")
    f.add_argument("--dataset", required=True, help="dataset folder (its 'train' split is used)")
    f.add_argument(
        "--out", type=output_file, default="checkpoints/robotmdm.pt", help="output checkpoint; resumed when it exists"
    )
    f.add_argument(
        "--text-cache",
        default=None,
        help="caption embedding cache .npz (default: the per-user cache, reading <mdm>.texts.npz)",
    )
    f.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    f.add_argument("--minutes", type=positive_float, default=10.0, help="wall-clock budget [min]")
    f.add_argument("--max-steps", type=positive_int, default=None, help="stop at this total step count")
    f.add_argument("--lr", type=positive_float, default=1e-5, help="AdamW learning rate")
    f.add_argument("--beta", type=nonneg_float, default=0.001, help="weight of the critic term (paper: 0.001)")
    f.add_argument(
        "--value-cap",
        default="10",
        help="cap of v(m_t) in the critic term ('none': the paper's Eq. 7; 'data': the best training clip's Realism; "
        "'data:Q': its Q-quantile, e.g. data:0.999)",
    )
    f.add_argument("--critic-guidance", type=finite_float, default=None,
                   help="score the guided x0 at this scale (default: the conditional prediction)")  # fmt: skip
    f.add_argument("--critic-max-step-fraction", type=positive_float, default=None,
                   help="critic term only where d < this fraction of the steps (default: all)")  # fmt: skip
    f.add_argument("--critic-columns", choices=("all", "lower"), default="all",
                   help="columns the critic term may move: all (paper) or lower (root and legs only)")  # fmt: skip
    f.add_argument("--anchor-coef", type=nonneg_float, default=0.0, metavar="L",
                   help="hold --anchor-columns near a frozen teacher MDM's prediction, weight L (0: off)")  # fmt: skip
    f.add_argument("--anchor", default=None, metavar="MDM",
                   help="the teacher of --anchor-coef (default: the starting --mdm)")  # fmt: skip
    f.add_argument("--anchor-columns", choices=("upper", "all"), default="upper",
                   help="columns the anchor holds: upper (arm and neck DoFs, default) or all")  # fmt: skip
    f.add_argument("--data-filter", choices=("all", "clean", "critic", "tracked"), default="all",
                   help="L_MDM data: all (paper), clean (no defect label), critic, tracked (no fall)")  # fmt: skip
    f.add_argument("--data-keep-fraction", type=unit_float, default=0.7,
                   help="with --data-filter critic or tracked: the fraction of clips kept (default 0.7)")  # fmt: skip
    f.add_argument("--policy", default=None, help="with --data-filter tracked: the tracking policy checkpoint")
    f.add_argument("--batch-size", type=positive_int, default=256, help="motions per step (paper: 256)")
    f.add_argument("--ema-decay", type=unit_float, default=0.9999, help="EMA decay of the weights")
    f.add_argument("--checkpoint-minutes", type=positive_float, default=5.0, help="checkpoint period [min]")
    f.add_argument("--seed", type=nonneg_int, default=0, help="random seed")
    f.add_argument("--device", type=device_name, default="cpu", help="torch device (cpu, cuda)")
    f.add_argument("--no-resume", action="store_true", help="start over even if --out exists")

    t = _evaluate_subparsers(sub).add_parser("table2", help="Table 2: Dataset, MDM, PhysDiff, RobotMDM metrics")
    t.add_argument("--dataset", required=True, help="dataset folder (its 'test' split is used)")
    t.add_argument("--mdm", required=True, help="MDM checkpoint")
    t.add_argument("--robotmdm", required=True, help="fine-tuned RobotMDM checkpoint")
    t.add_argument("--extra", action="append", default=[], help="NAME=CHECKPOINT: one more row (repeatable)")
    t.add_argument("--critic", required=True, help="motion-critic checkpoint (Realism)")
    t.add_argument("--evaluator", required=True, help="text/motion evaluator checkpoint")
    t.add_argument("--policy", default=None, help="tracking policy for the PhysDiff row (omitted: 'not run')")
    t.add_argument("--out", type=output_file, default="runs/table2", help="output prefix: <out>.md and <out>.json")
    t.add_argument(
        "--text-cache",
        default=None,
        help="caption embedding cache .npz (default: the per-user cache, reading <mdm>.texts.npz)",
    )
    t.add_argument("--no-encoder", action="store_true", help="never load the sentence encoder (cache only)")
    t.add_argument("--replications", type=positive_int, default=20, help="replications R for the 95%% intervals")
    t.add_argument("--max-motions", type=positive_int, default=None, help="use at most this many test clips")
    t.add_argument("--mm-texts", type=nonneg_int, default=100, help="captions for MultiModality")
    t.add_argument("--mm-generations", type=positive_int, default=30, help="generations per caption for MultiModality")
    t.add_argument("--guidance", type=finite_float, default=2.5, help="classifier-free guidance scale")
    _add_guidance_interval(t)
    t.add_argument("--steps", type=positive_int, default=None, help="sampling steps (default: all diffusion steps)")
    t.add_argument("--sampler", choices=["ddpm", "ddim"], default=None, help="sampler (default: each model's)")
    t.add_argument("--physdiff-timestep", type=nonneg_int, default=1, help="diffusion step of the PhysDiff projection")
    t.add_argument("--batch-size", type=positive_int, default=256, help="motions per generation batch")
    t.add_argument(
        "--save-embeddings", action="store_true",
        help="also write <out>.embeddings.npz: evaluator embeddings of the test clips and of each row's motions "
        "(first replication) with the clips' families, for bench/fid_by_family.py",
    )  # fmt: skip
    t.add_argument("--seed", type=nonneg_int, default=0, help="random seed")
    t.add_argument("--device", type=device_name, default="cpu", help="torch device (cpu, cuda)")
    _add_project_limits(
        t, "project every generated row's motions onto the joint limits (generate --project-limits), or not; "
        "default: each row's model card recommendation, else off",
    )  # fmt: skip
    t.add_argument(
        "--resume", action="store_true",
        help="continue <out>.json (rewritten after every replication): keep its replications, run the missing "
        "ones; a larger --replications extends it; refused if written with other checkpoints, test set or settings",
    )  # fmt: skip

    e = sub.add_parser(
        "embed-texts", help="precompute the text-embedding cache to ship to a machine without the encoder"
    )
    e.add_argument("--dataset", default=None, help="dataset folder whose captions to embed")
    e.add_argument("--prompt", action="append", default=None, help="extra prompt (repeat for several)")
    e.add_argument("--cache", default=None, help="existing cache .npz to read first (and update)")
    e.add_argument("--out", type=output_file, required=True, help="output cache .npz holding exactly these texts")


# ----------------------------------------------------------------------------------------------
# tracking controller (PPO) and critic (Alg. 1)
# ----------------------------------------------------------------------------------------------
DEFAULT_POLICY = _shipped("policy.pt")  # fine-tuned on the library, augmented copies and real mocap (issue 17)
LIBRARY_POLICY = _shipped("policy_library.pt")  # the paper's recipe: the procedural library only (default until s32)


@command("train-policy")
def _train_policy(args: argparse.Namespace) -> int:
    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.train_policy import TrainPolicyConfig, train_policy

    cfg = TrainPolicyConfig(
        dataset=args.dataset, split=args.split, out=args.out, worlds=args.worlds, device=args.device,
        seed=args.seed, minutes=args.minutes, max_iterations=args.max_iterations, resume=not args.no_resume,
        randomize=not args.no_randomize, max_clips=args.max_clips, init=args.init, extra_motions=args.extra_motions,
        extra_repeat=args.extra_repeat, anchor_coef=args.anchor_coef, cuda_graph_update=args.cuda_graph_update,
        cuda_graph_act=args.cuda_graph_act, cuda_graph_store=args.cuda_graph_store,
        task=TrackingConfig(rot_reward_wide=args.rot_reward_wide),
    )  # fmt: skip
    res = train_policy(cfg)
    print(
        f"wrote {res['checkpoint']} ({res['iterations']} iterations, {res['env_steps']} env steps, "
        f"stopped by {res['stopped_by']}, mean return {res['metrics'].get('mean_return', float('nan')):.3g})"
    )
    return 0


@command("train-critic")
def _train_critic(args: argparse.Namespace) -> int:
    import json

    from robotmdm.learn.rl.train_policy import TrainCriticConfig, train_motion_critic

    cfg = TrainCriticConfig(
        policy=args.policy, dataset=args.dataset, split=args.split, out=args.out, worlds=args.worlds,
        rollout_steps=args.rollout_steps, device=args.device, seed=args.seed, minutes=args.minutes,
        max_iterations=args.max_iterations, resume=not args.no_resume, max_clips=args.max_clips,
        validate_clips=args.validate_clips, init=args.init, extra_motions=args.extra_motions,
        extra_repeat=args.extra_repeat, members=args.members, kappa=args.kappa, num_epochs=args.epochs,
        num_minibatches=args.minibatches,
        input_noise=args.input_noise, fall_penalty=args.fall_penalty, adversarial_eps=args.adversarial_eps,
        adversarial_steps=args.adversarial_steps,
    )  # fmt: skip
    print(json.dumps(train_motion_critic(cfg), indent=2, default=str))
    return 0


@command("export-policy")
def _export_policy(args: argparse.Namespace) -> int:
    from pathlib import Path

    from robotmdm.learn.rl.ppo.runner import export_policy
    from robotmdm.robot.errors import InputError

    # Beside the run's checkpoints by default: the shipped checkpoints/policy.pt is replaced only when asked for.
    out = Path(args.out) if args.out is not None else Path(args.checkpoint).with_name("policy.pt")
    if out.resolve() == Path(args.checkpoint).resolve():
        raise InputError(f"export-policy: --out {out} is CHECKPOINT itself; give another --out")
    if args.out is None and out.resolve() == Path(DEFAULT_POLICY).resolve():
        raise InputError(f"export-policy: policy.pt beside {args.checkpoint} is the shipped {DEFAULT_POLICY}; give "
                         f"--out (--out {DEFAULT_POLICY} replaces it on purpose)")  # fmt: skip
    path = export_policy(args.checkpoint, out)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


@command("export-onnx")
def _export_onnx(args: argparse.Namespace) -> int:
    from robotmdm.learn.rl.onnx_policy import export_onnx

    path, meta = export_onnx(args.policy, args.out, args.opset)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB) and {meta}")
    return 0


@command("export-model")
def _export_model(args: argparse.Namespace) -> int:
    from robotmdm.learn.app.export import export_slim

    path = export_slim(args.checkpoint, args.out, args.dtype)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    return 0


@command("blend-models")
def _blend_models(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.blend import blend_mdm

    path = blend_mdm(args.base, args.tuned, args.alpha, args.out)
    print(f"wrote {path} (alpha {args.alpha:g}: {1 - args.alpha:g} x {args.base} + {args.alpha:g} x {args.tuned})")
    return 0


@command("compose-models")
def _compose_models(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.blend import compose_mdm

    path = compose_mdm(args.base, args.refiner, args.switch_fraction, args.out, args.columns, args.base_by_reference)
    where = "" if args.columns == "all" else f" on the {args.columns} columns ({args.base} on the rest)"
    print(f"wrote {path} ({args.base} at t >= {args.switch_fraction:g} T, {args.refiner} below{where})")
    return 0


@command("recommend-sampling")
def _recommend_sampling(args: argparse.Namespace) -> int:
    from robotmdm.learn.diffusion.generate import SAMPLING_CARD_KEY, recommend_sampling

    card = recommend_sampling(args.checkpoint, args.guidance_interval, args.measured, args.project_limits, args.clear)
    rec = card[SAMPLING_CARD_KEY]
    if rec is None:
        print(f"{args.checkpoint}: sampling recommendation cleared (every step guided, no projection)")
        return 0
    said = []
    if rec.get("guidance_interval") is not None:
        said.append("guidance at noise fractions ({:g}, {:g}]".format(*rec["guidance_interval"]))
    if rec.get("project_limits") is not None:
        said.append(f"joint-limit projection {'on' if rec['project_limits'] else 'off'}")
    print(f"{args.checkpoint}: sampling recommendation {', '.join(said)} (used where a command is not told otherwise)")
    return 0


def _same_file(a: str, b: str) -> bool:
    from pathlib import Path

    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return False


@command("track")
def _track(args: argparse.Namespace) -> int:
    from robotmdm.learn.rl.track import TrackConfig, describe_fall, simulate_tracking
    from robotmdm.robot.motion import Motion

    motion = Motion.load(args.motion)
    cfg = TrackConfig(device=args.device, randomize=args.randomize, seed=args.seed, seconds=args.seconds,
                      engine=args.engine)  # fmt: skip
    res = simulate_tracking(args.policy, [motion.features], motion.fps, cfg)[0]
    line = ", ".join(f"{k} {v:.3f}" for k, v in res.errors.items())
    fell = f"at {res.fall_time_s:.2f} s" if res.fell else "no"
    print(f"{args.motion}: {line}; fell {fell}; mean reward {res.mean_reward:.3f}")
    if res.fell:
        print(f"why: {describe_fall(res, motion.features, motion.fps, cfg.task)}")
    if res.fell and "retarget" in motion.meta and _same_file(args.policy, LIBRARY_POLICY):
        print(f"note: imported mocap; this policy has seen only the procedural library: the default --policy "
              f"{DEFAULT_POLICY} was fine-tuned on real mocap (docs/TRACKING.md)")  # fmt: skip
    if args.critic:
        from robotmdm.learn.rl.critic import load_critic, realism

        print(f"Realism {realism(load_critic(args.critic), motion.features):.3f}")
    if args.out:
        meta = {**motion.meta, "simulated_with": str(args.policy), "tracking_errors": res.errors, "fell": res.fell}
        print(f"wrote {Motion(res.features, motion.fps, motion.texts, meta).save(args.out)}")
    return 0


@command("evaluate tracking")
def _evaluate_tracking(args: argparse.Namespace) -> int:
    import json

    from robotmdm.learn.rl.track import EvaluateTrackingConfig, evaluate_tracking
    from robotmdm.robot.fileio import atomic_write_json

    motions, fps = _motion_set(args)
    cfg = EvaluateTrackingConfig(episodes=args.episodes, episode_seconds=args.seconds, randomize=args.randomize,
                                 random_start=args.random_start, device=args.device, seed=args.seed,
                                 engine=args.engine)  # fmt: skip
    res = evaluate_tracking(args.policy, motions, fps, cfg)
    res["policy"] = str(args.policy)
    text = json.dumps(res, indent=2)
    print(text)
    if args.out:
        print(f"wrote {atomic_write_json(args.out, res)}")
    return 0


def _motion_set(args: argparse.Namespace):
    """Motions from --motions DIR (.npz files) or a dataset split (--dataset DIR --split NAME)."""
    from robotmdm.robot.motion import load_motion_folder

    if args.motions:
        return load_motion_folder(args.motions)
    from robotmdm.robot.dataset import load_dataset_motions

    return load_dataset_motions(args.dataset, args.split, getattr(args, "clean_only", False))


def _add_extra_motion_args(parser: argparse.ArgumentParser) -> None:
    """--extra-motions / --extra-repeat of train-policy and train-critic (learn.rl.train_policy.load_extra_motions)."""
    parser.add_argument(
        "--extra-motions", action="append", default=[], metavar="DIR",
        help="also track these motions: a folder of .npz files (robotmdm generate) or a dataset folder (its "
        "--split clips: dataset augment, import-bvh, the mocap a policy was fine-tuned on); repeatable",
    )  # fmt: skip
    parser.add_argument(
        "--extra-repeat", action="append", type=positive_int, default=[], metavar="K",
        help="list the i-th --extra-motions source K times (clips are drawn uniformly, so K times its share of "
        "episodes); one per source in order, missing ones 1; repeatable",
    )  # fmt: skip


def _add_controller(sub) -> None:
    t = sub.add_parser("train-policy", help="train the PPO tracking controller in the Warp simulator")
    t.add_argument("--dataset", default="runs/dataset", help="dataset folder (robotmdm dataset build)")
    t.add_argument("--split", default="train", help="split to track")
    t.add_argument(
        "--out", type=output_folder, default="runs/policy", help="checkpoint folder (resumed when it holds checkpoints)"
    )
    t.add_argument("--worlds", type=positive_int, default=4096, help="parallel simulated worlds")
    t.add_argument("--minutes", type=positive_float, default=None, help="wall-clock budget [min]")
    t.add_argument("--max-iterations", type=positive_int, default=3000, help="total PPO iterations")
    t.add_argument("--max-clips", type=positive_int, default=None, help="use only the first N clips")
    t.add_argument("--no-resume", action="store_true", help="start afresh even if checkpoints exist")
    t.add_argument("--init", default=None, help="warm start from this policy checkpoint when --out holds none")
    t.add_argument("--no-randomize", action="store_true", help="no domain randomisation or pushes")
    _add_extra_motion_args(t)
    t.add_argument(
        "--anchor-coef", type=nonneg_float, default=0.0, metavar="C",
        help="with --init: keep the policy near it on the --split clips (C KL(pi_init || pi) on the worlds "
        "tracking them) so that a fine-tune on --extra-motions does not forget them; 0: off",
    )  # fmt: skip
    t.add_argument(
        "--rot-reward-wide", type=unit_float, default=0.0, metavar="W",
        help="share W of the root-rotation reward paid by a 0.8-rad kernel beside the 0.3-rad one, so that a large "
        "tilt error still pays to close (kernels/tracking.py; default 0: the narrow kernel alone)",
    )  # fmt: skip
    t.add_argument(
        "--cuda-graph-update", action=argparse.BooleanOptionalAction, default=True,
        help="on CUDA, replay each PPO minibatch step from a CUDA graph (the same updates, less launch overhead; "
        "default on, --no-cuda-graph-update for the eager update)",
    )  # fmt: skip
    t.add_argument(
        "--cuda-graph-act", action=argparse.BooleanOptionalAction, default=True,
        help="on CUDA, replay the rollout's policy inference from a CUDA graph (the same actions' distribution, "
        "less launch overhead; default on, --no-cuda-graph-act for the eager act)",
    )  # fmt: skip
    t.add_argument(
        "--cuda-graph-store", action=argparse.BooleanOptionalAction, default=False,
        help="with the graphed act, write its outputs into the rollout storage inside the graph (default off)",
    )  # fmt: skip
    t.add_argument("--device", type=device_name, default=None, help="cpu or cuda:0 (default: CUDA where present)")
    t.add_argument("--seed", type=nonneg_int, default=0, help="random seed")

    c = sub.add_parser("train-critic", help="train the motion critic v(m) on rollouts of the frozen policy (Alg. 1)")
    c.add_argument("--policy", default="runs/policy", help="policy checkpoint or folder (newest checkpoint)")
    c.add_argument("--dataset", default="runs/dataset", help="dataset folder")
    c.add_argument("--split", default="train", help="split the rollouts track")
    c.add_argument("--out", type=output_folder, default="runs/critic", help="critic checkpoint folder")
    c.add_argument("--worlds", type=positive_int, default=4096, help="parallel simulated worlds")
    c.add_argument("--rollout-steps", type=positive_int, default=64, help="policy steps recorded per iteration")
    c.add_argument("--minutes", type=positive_float, default=None, help="wall-clock budget [min]")
    c.add_argument("--max-iterations", type=positive_int, default=300, help="critic iterations")
    c.add_argument("--max-clips", type=positive_int, default=None, help="use only the first N clips")
    c.add_argument("--validate-clips", type=nonneg_int, default=256, help="held-out clips for Spearman/AUC (0: skip)")
    c.add_argument("--init", default=None, help="warm start from this critic checkpoint (weights and normaliser)")
    _add_extra_motion_args(c)
    c.add_argument("--no-resume", action="store_true", help="start afresh")
    c.add_argument("--device", type=device_name, default=None, help="cpu or cuda:0")
    c.add_argument("--seed", type=nonneg_int, default=0, help="random seed")
    c.add_argument("--members", type=positive_int, default=1, help="ensemble size (Eq. 7 maximises mean - kappa std)")
    c.add_argument("--kappa", type=nonneg_float, default=1.0, help="pessimism of the ensemble value")
    c.add_argument("--epochs", type=positive_int, default=5, help="passes over each rollout batch")
    c.add_argument("--minibatches", type=positive_int, default=1, help="Adam updates per pass")
    c.add_argument("--input-noise", type=nonneg_float, default=0.0, help="input-noise augmentation [training std]")
    c.add_argument("--fall-penalty", type=nonneg_float, default=0.0, help="reward subtracted at a fall in the targets")
    c.add_argument(
        "--adversarial-eps", type=nonneg_float, default=0.0,
        help="also fit each minibatch at its worst input within +-eps training std per column (0: off)",
    )  # fmt: skip
    c.add_argument("--adversarial-steps", type=positive_int, default=1, help="signed-gradient steps of that search")

    x = sub.add_parser("export-policy", help="write a slim policy checkpoint (weights only) to ship or warm-start")
    x.add_argument("checkpoint", help="full ppo_policy checkpoint (runs/policy/model_XXXXXX.pt)")
    x.add_argument(
        "--out",
        type=output_file,
        default=None,
        help=f"slim checkpoint (default: policy.pt beside CHECKPOINT; --out {DEFAULT_POLICY} replaces the shipped one)",
    )

    x = sub.add_parser("export-onnx", help="the policy as ONNX (normaliser inside) with a JSON of its I/O layout")
    x.add_argument("--policy", default=DEFAULT_POLICY, help=f"policy checkpoint (default {DEFAULT_POLICY})")
    x.add_argument(
        "--out", type=output_file, default="policy.onnx", help="ONNX file to write (a .json description beside it)"
    )
    x.add_argument("--opset", type=positive_int, default=17, help="ONNX opset")

    x = sub.add_parser(
        "export-model", help="slim MDM / RobotMDM / evaluator / critic checkpoint (weights only) to ship"
    )
    x.add_argument("checkpoint", help="training checkpoint (train-mdm, finetune, train-evaluator or train-critic)")
    x.add_argument("--out", type=output_file, required=True, help="slim checkpoint to write (a .json card beside it)")
    x.add_argument(
        "--dtype",
        default="float16",
        help="storage dtype of the parameters: float16, bfloat16, float32, int8 (per-row scaled matrices)",
    )

    x = sub.add_parser(
        "blend-models", help="weight-space blend of an MDM and its RobotMDM fine-tune: base + alpha (tuned - base)"
    )
    x.add_argument("base", help="the base MDM checkpoint (alpha 0)")
    x.add_argument("tuned", help="its fine-tune, e.g. RobotMDM (alpha 1)")
    x.add_argument("--alpha", type=unit_float, required=True, help="blend weight in [0, 1] of the fine-tune")
    x.add_argument("--out", type=output_file, required=True, help="slim checkpoint to write (a .json card beside it)")

    x = sub.add_parser(
        "compose-models",
        help="one MDM from two: the base at the noisy steps, its fine-tune (the refiner) at the clean end of the chain",
    )
    x.add_argument("base", help="the base MDM checkpoint (denoises t >= fraction x T)")
    x.add_argument("refiner", help="its fine-tune, e.g. RobotMDM (denoises t < fraction x T)")
    x.add_argument(
        "--switch-fraction",
        type=unit_float,
        required=True,
        help="share of the chain, from the clean end, the refiner denoises",
    )
    x.add_argument(
        "--columns", choices=("all", "lower", "upper"), default="all",
        help="feature columns the refiner sets where it denoises: all (default), lower (root and legs), upper (arms)",
    )  # fmt: skip
    x.add_argument(
        "--base-by-reference", action="store_true",
        help="store the base as its path (relative to --out's folder) and SHA-256 instead of its weights: half the "
        "size; the two files must then stay together",
    )  # fmt: skip
    x.add_argument("--out", type=output_file, required=True, help="checkpoint to write (a .json card beside it)")

    x = sub.add_parser(
        "recommend-sampling",
        help="record in an MDM / RobotMDM card the guidance interval and the joint-limit projection that generate, "
        "compare, demo, serve and evaluate table2 use when none is given",
    )  # fmt: skip
    x.add_argument("checkpoint", help="MDM or RobotMDM checkpoint whose card (.json beside it) gets the setting")
    _add_guidance_interval(x, "the noise fractions (LO, HI] where the guidance is to apply (0 1: every step)")
    _add_project_limits(x, "project samples onto the joint limits by default (generate --project-limits), or not")
    x.add_argument("--clear", action="store_true", help="remove the recommendation (every step, no projection)")
    x.add_argument("--measured", default=None, help="where the setting was measured, e.g. 'docs/RESULTS.md, ...'")

    k = sub.add_parser("track", help="simulate tracking of a motion file; print tracking errors")
    k.add_argument("--motion", required=True, help="motion file (.npz)")
    k.add_argument("--policy", default=DEFAULT_POLICY, help=f"policy checkpoint or .onnx (default {DEFAULT_POLICY})")
    k.add_argument("--critic", default=None, help="critic checkpoint: also print the motion's Realism")
    k.add_argument(
        "--seconds", type=positive_float, default=None, help="simulate this long (default: the motion's length)"
    )
    k.add_argument("--randomize", action="store_true", help="domain randomisation and pushes while tracking")
    k.add_argument("--out", type=output_file, default=None, help="write the simulated motion (.npz)")
    k.add_argument("--engine", default="warp", help="warp (our simulator) or mujoco (MuJoCo C: sim-to-sim)")
    k.add_argument("--device", type=device_name, default=None, help="cpu or cuda:0")
    k.add_argument("--seed", type=nonneg_int, default=0, help="random seed")

    e = _evaluate_subparsers(sub).add_parser("tracking", help="Table 3: tracking errors and falls, 95%% intervals")
    e.add_argument("--policy", default=DEFAULT_POLICY, help="policy checkpoint")
    src = e.add_mutually_exclusive_group()
    src.add_argument("--motions", default=None, help="folder of generated motion files (.npz)")
    src.add_argument("--dataset", default="runs/dataset", help="dataset folder (with --split)")
    e.add_argument("--split", default="test", help="dataset split")
    e.add_argument("--clean-only", action="store_true", help="only dataset clips without injected defects")
    e.add_argument("--episodes", type=positive_int, default=2048, help="simulated episodes (parallel worlds)")
    e.add_argument("--seconds", type=positive_float, default=30.0, help="episode length [s]")
    e.add_argument("--randomize", action="store_true", help="domain randomisation and pushes")
    e.add_argument("--random-start", action="store_true", help="episodes start at a random frame (the paper)")
    e.add_argument("--out", type=output_file, default=None, help="write the results as JSON")
    e.add_argument("--engine", default="warp", help="warp (our simulator) or mujoco (MuJoCo C, CPU: sim-to-sim)")
    e.add_argument("--device", type=device_name, default=None, help="cpu or cuda:0")
    e.add_argument("--seed", type=nonneg_int, default=0, help="random seed")


# ----------------------------------------------------------------------------------------------
# profile
# ----------------------------------------------------------------------------------------------
@command("profile")
def _profile(args: argparse.Namespace) -> int:
    from robotmdm.kernels.rollout import profile_text

    print(
        profile_text(
            device=args.device, world_count=args.worlds, steps=args.steps, per_kernel_path=args.per_kernel_path
        )
    )
    return 0


def _add_profile(sub) -> None:
    p = sub.add_parser("profile", help="per-kernel time table of the batched simulator step")
    p.add_argument("--device", type=device_name, default=None, help="cpu or cuda (default: cuda where present)")
    p.add_argument("--worlds", type=positive_int, default=64, help="number of parallel worlds")
    p.add_argument("--steps", type=positive_int, default=20, help="policy steps to time")
    p.add_argument(
        "--per-kernel-path",
        action="store_true",
        help="profile the CUDA path on any device (dense solver, one kernel per stage, no CPU graph)",
    )


# ----------------------------------------------------------------------------------------------
# pipeline and demo
# ----------------------------------------------------------------------------------------------
@command("pipeline")
def _pipeline(args: argparse.Namespace) -> int:
    import dataclasses

    from robotmdm.learn.app.pipeline import STAGES, preset, run_pipeline

    stages = STAGES if args.stages is None else tuple(s.strip() for s in args.stages.split(",") if s.strip())
    config = dataclasses.replace(preset(args.config), finish_on_budget=args.finish_on_budget)
    if args.in_the_loop is not None:
        config.refresh = dataclasses.replace(config.refresh, in_the_loop=True, rounds=args.in_the_loop)
    out = args.out or f"runs/pipeline_{args.config}"
    if args.adopt:
        from robotmdm.learn.app.pipeline import adopt_checkpoints
        from robotmdm.robot.errors import name_value_pairs

        pairs = name_value_pairs([p for p in args.adopt.split(",") if p.strip()], "--adopt", "STAGE=FILE[,STAGE=FILE]")
        print(f"adopted: {', '.join(adopt_checkpoints(config, out, pairs))}")
    # run_pipeline prints the summary; a stop on a budget is not an error (--resume continues).
    run_pipeline(config, out, minutes_per_stage=args.minutes_per_stage, resume=args.resume, stages=stages)
    return 0


DEMO_PROMPT_HELP = "a person who performed a right-handed uppercut"
"""learn.app.demo.DEMO_PROMPT, repeated for --help so that parsing imports no torch (a test keeps them equal)."""


@command("demo")
def _demo(args: argparse.Namespace) -> int:
    from robotmdm.learn.app.demo import DemoConfig, run_demo

    prompt = {"prompt": args.prompt} if args.prompt is not None else {}  # default: DemoConfig's
    cfg = DemoConfig(**prompt, out=args.out, seconds=args.seconds, seed=args.seed, mdm=args.mdm,
                     robotmdm=args.robotmdm, policy=args.policy, critic=args.critic, width=args.width,
                     height=args.height, steps=args.steps)  # fmt: skip
    run_demo(cfg)
    return 0


@command("serve")
def _serve(args: argparse.Namespace) -> int:
    from robotmdm.learn.app.serve import ServeConfig, serve

    serve(ServeConfig(port=args.port, host=args.host, mdm=args.mdm, robotmdm=args.robotmdm, policy=args.policy,
                      critic=args.critic, seconds=args.seconds, steps=args.steps, device=args.device))  # fmt: skip
    return 0


def _add_pipeline(sub) -> None:
    p = sub.add_parser("pipeline", help="every stage (dataset ... figures) into one run folder, resumable")
    p.add_argument("--config", required=True, choices=("tiny", "full"), help="preset: tiny (CPU smoke) or full (GPU)")
    p.add_argument("--out", type=output_folder, default=None, help="run folder (default: runs/pipeline_<config>)")
    p.add_argument(
        "--minutes-per-stage", type=positive_float, default=None, help="wall-clock budget of each training stage"
    )
    p.add_argument("--resume", action="store_true", help="continue a stage that was stopped or interrupted")
    p.add_argument("--stages", default=None, help="comma-separated subset of stages to run (default: all)")
    p.add_argument("--in-the-loop", type=positive_int, default=None, metavar="ROUNDS",
                   help="refresh stage: the generator in the loop for ROUNDS rounds (issue #16)")  # fmt: skip
    p.add_argument(
        "--adopt",
        default=None,
        help="STAGE=FILE[,...]: use existing checkpoints as finished stages (policy, critic, mdm, ...)",
    )
    p.add_argument(
        "--finish-on-budget",
        action="store_true",
        help="a training stage that runs out of its budget ends there (instead of partial, for --resume)",
    )

    d = sub.add_parser("demo", help="MDM vs RobotMDM for one prompt: Realism, tracking errors, video and USD")
    d.add_argument("--prompt", default=None, help=f"text prompt (default: {DEMO_PROMPT_HELP!r})")
    d.add_argument("--out", type=output_folder, default="runs/demo", help="output folder (default: runs/demo)")
    d.add_argument("--seconds", type=positive_float, default=4.0, help="motion length [s] (default: 4)")
    d.add_argument("--seed", type=nonneg_int, default=0, help="sampling seed, the same for both models")
    d.add_argument("--mdm", default=_shipped("mdm.pt"), help="MDM checkpoint")
    d.add_argument("--robotmdm", default=_shipped("robotmdm.pt"), help="RobotMDM checkpoint")
    d.add_argument("--policy", default=DEFAULT_POLICY, help="tracking policy checkpoint")
    d.add_argument("--critic", default=_shipped("critic.pt"), help="motion-critic checkpoint")
    d.add_argument("--steps", type=positive_int, default=None, help="sampling steps (default: all diffusion steps)")
    d.add_argument("--width", type=positive_int, default=320, help="video tile width [px]")
    d.add_argument("--height", type=positive_int, default=180, help="video tile height [px]")

    v = sub.add_parser("serve", help="local web viewer: prompt -> motion -> simulated tracking, 3D side by side")
    v.add_argument("--port", type=nonneg_int, default=8000, help="TCP port (default 8000)")
    v.add_argument("--host", default="127.0.0.1", help="address to listen on (default: this machine only)")
    v.add_argument("--mdm", default=_shipped("mdm.pt"), help="MDM checkpoint")
    v.add_argument("--robotmdm", default=_shipped("robotmdm.pt"), help="RobotMDM checkpoint")
    v.add_argument("--policy", default=DEFAULT_POLICY, help="tracking policy checkpoint or .onnx")
    v.add_argument("--critic", default=_shipped("critic.pt"), help="motion-critic checkpoint (Realism)")
    v.add_argument("--seconds", type=positive_float, default=4.0, help="default motion length [s]")
    v.add_argument("--steps", type=positive_int, default=None, help="sampling steps (default: all diffusion steps)")
    v.add_argument("--device", type=device_name, default="cpu", help="cpu or cuda:0")


# ----------------------------------------------------------------------------------------------
# parser and entry point
# ----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="robotmdm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_robot(sub)
    _add_profile(sub)
    _add_controller(sub)
    _add_dataset(sub)
    _add_render(sub)
    _add_mdm(sub)
    _add_robotmdm(sub)
    _add_pipeline(sub)
    return parser


def _command_name(args: argparse.Namespace) -> str:
    name = args.cmd
    nested = getattr(args, f"{args.cmd}_cmd", None)
    return f"{name} {nested}" if nested else name


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.console import set_verbose
    from robotmdm.robot.errors import run_reporting_user_errors

    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help (0) or a bad argument (2, its one line already printed)
        return int(done.code or 0)
    set_verbose(getattr(args, "verbose", False))
    return run_reporting_user_errors(lambda: COMMANDS[_command_name(args)](args), "robotmdm")


if __name__ == "__main__":
    sys.exit(main())
