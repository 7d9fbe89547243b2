"""How real mocap turns, and where a policy falls on it (issue #17): heading statistics per motion set, and per
motion the fall time of each policy, optionally over the shared BVH clips imported with each projection variant.

For every set ``NAME=DATASET`` (its train split, clips without injected defects or, with ``--with-flagged``, all;
``@N``: the first N):
* the root's heading psi(t) (heading_decompose of the root orientation, unwrapped): yaw rate |dpsi/dt| p50 / p95 /
  p99 [rad/s] over all frames, the heading range max - min per clip (median) [deg], and, over frames where the root
  travels faster than 0.2 m/s over 1 s (a gait cycle), how far that travel direction is off the heading (p50 /
  p90) [deg], and how far a planted foot pivots: its heading change over each stance (sole within 1 cm of the
  ground for at least 3 frames), p50 / p90 [deg]; and how flat a planted sole stands: its tilt from the ground plane
  on planted frames, p50 / p95 [deg], and the share of planted frames over 3 deg (the robot's rigid soles stand flat;
  retargeted human feet roll over heel and toes, ``import-bvh --flat-feet``); per motion, its root tilt from upright:
  the peak and when, the number of bends past 45 deg and the fastest forward and backward tilt rates;
* with ``--policies``: per motion, tracked once from its first frame on the nominal robot (seed 0; ``--track-seconds``
  long, default its own duration; :func:`robotmdm.learn.rl.track.simulate_tracking`), the fall time [s] or None when
  it stands, why it ended (:func:`robotmdm.learn.rl.track.describe_fall`), and the fall rate over ``--episodes``
  5-s episodes (:func:`robotmdm.learn.rl.track.evaluate_tracking`, as `evaluate tracking` prints).

``--import-variants BVH_DIR CAPTIONS OUT`` first imports the BVH files once per projection variant (default,
``no_project``, ``no_smoothing``, ``speed_accel_off``, ``rebalance``; robot/mocap/feasibility.py FeasibilityConfig)
into OUT/<variant> and adds each as a set. docs/TRACKING.md (session 27) ran (caps.tsv: the captions file of
docs/TRACKING.md "Real human motion"):

    python bench/mocap_turns.py --sets cmu131=runs/cmu cmu_train=runs/cmu_sets/train/dataset \\
        cmu_heldout=runs/cmu_sets/heldout/dataset deepmimic=runs/deepmimic \\
        --out docs/bench/mocap_turns_session27_cpu.json
    python bench/mocap_turns.py --import-variants ../shared/data/cmu_bvh caps.tsv /tmp/cmu_variants \\
        --policies shipped=checkpoints/policy.pt s27=.gpu/policy_broad.pt --episodes 256 \\
        --out docs/bench/mocap_turns_variants_session27_cpu.json

Prints a table and writes the JSON (atomically) after every set.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
MOVING_MPS = 0.2
"""Frames whose root travels faster than this [m/s] count for the travel-vs-heading angle."""
PLANTED_M = 0.01
"""A sole within this height of the ground [m] is planted (the pivot statistic)."""
TRAVEL_WINDOW_S = 1.0
"""Window [s] of the travel direction (about a gait cycle)."""
SOLE_TILTED_DEG = 3.0
"""A planted sole tilted more than this from the ground plane [deg] counts as not flat."""
BEND_DEG = 45.0
"""A root tilt past this [deg] counts as a bend (the per-motion tilt statistics)."""
DEEP_BEND_DEG = 60.0
"""Motions whose reference tilts this far [deg] are where the printed summary says how deep the robot followed."""


def tilt_stats(clips) -> dict:
    """Per motion (by clip id), its root tilt from upright (robot.motion.root_tilt_deg): the peak [deg] and when [s],
    how many times it bends past BEND_DEG, and the fastest it bends forward and rises back [deg/s]."""
    from robotmdm.robot.motion import root_tilt_deg

    out = {}
    for k, c in enumerate(clips):
        tilt = root_tilt_deg(c.features)
        rate = np.diff(tilt) * c.fps
        over = tilt > BEND_DEG
        out[str(c.meta.get("clip_id", k))] = {
            "peak_deg": float(tilt.max()),
            "peak_time_s": float(np.argmax(tilt) / c.fps),
            "bends": int(over[0]) + int((over[1:] & ~over[:-1]).sum()),
            "fastest_bend_deg_s": float(max(rate.max(), 0.0)) if len(rate) else 0.0,
            "fastest_rise_deg_s": float(max(-rate.min(), 0.0)) if len(rate) else 0.0,
        }
    return out


def followed_tilt(result, reference: np.ndarray, fps: float) -> dict:
    """How deep the robot followed a motion's bends: over the frames it tracked (up to its fall), the reference's and
    the simulated root's tilt peaks from upright [deg] (robot.motion.root_tilt_deg) and the largest gap between the
    two tilts at one frame [deg]. ``result``: a TrackResult of ``reference`` (n, 47) at ``fps``."""
    from robotmdm.robot.motion import root_tilt_deg

    n = min(len(result.features), len(reference))
    if result.fell and result.fall_time_s is not None:
        n = max(1, min(n, int(result.fall_time_s * fps)))
    ref, sim = root_tilt_deg(reference[:n]), root_tilt_deg(result.features[:n])
    return {
        "ref_peak_deg": float(ref.max()),
        "sim_peak_deg": float(sim.max()),
        "max_gap_deg": float(np.abs(ref - sim).max()),
    }


def variant_configs() -> dict:
    """The projection variants of ``--import-variants`` (FeasibilityConfig per name)."""
    from robotmdm.robot.mocap.feasibility import FeasibilityConfig

    off = 1e6  # a fraction of the limit no motion reaches: the cap is off
    return {
        "default": FeasibilityConfig(),
        "no_project": FeasibilityConfig(enabled=False),
        "no_smoothing": FeasibilityConfig(cutoff_hz=0.0),
        "speed_accel_off": FeasibilityConfig(speed_fraction=off, accel_fraction=off),
        "rebalance": FeasibilityConfig(balance=True),
    }


def heading_stats(clips) -> dict:
    """Yaw-rate, heading-range and travel-vs-heading statistics of clips (module docstring)."""
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.kinematics import forward_kinematics
    from robotmdm.robot.mocap.feasibility import sole_heights
    from robotmdm.robot.motion import heading_decompose, runs_of, states_from_features

    robot = load_robot()
    rates, off, ranges, pivots, sole_tilt = [], [], [], [], []
    for c in clips:
        st = states_from_features(c.features, c.fps)
        psi = np.unwrap(heading_decompose(st.root_quat)[0])
        frames = forward_kinematics(robot, st.root_pos, st.root_quat, st.joint_pos)
        body_quat = frames[1]
        down = sole_heights(robot, st.root_pos, st.root_quat, st.joint_pos, body_frames=frames) <= PLANTED_M  # (n, 2)
        for k, body in enumerate(robot.foot_bodies):
            foot_psi = np.unwrap(heading_decompose(body_quat[:, body])[0])
            pivots += [abs(foot_psi[b - 1] - foot_psi[a]) for a, b in runs_of(down[:, k]) if b - a >= 3]
            # The sole's tilt from the ground plane on planted frames: the angle of the foot's z axis from the
            # vertical (the robot's rigid sole stands flat; a human foot rolls over heel, edge and toes).
            qb = body_quat[down[:, k], body]  # (m, 4) w, x, y, z
            sole_tilt.append(np.arccos(np.clip(1.0 - 2.0 * (qb[:, 1] ** 2 + qb[:, 2] ** 2), -1.0, 1.0)))
        rates.append(np.abs(np.diff(psi)) * c.fps)
        ranges.append(np.degrees(psi.max() - psi.min()))
        # Travel over a gait cycle, (p(t + h) - p(t - h)) / 2h with 2h = TRAVEL_WINDOW_S: the instantaneous velocity of
        # a walk sways sideways at every step (a library walk straight ahead: 19-34 deg off its heading).
        h = max(1, int(round(TRAVEL_WINDOW_S * c.fps / 2)))
        xy = st.root_pos[:, :2]
        idx = np.arange(len(xy))
        v = (xy[np.minimum(idx + h, len(xy) - 1)] - xy[np.maximum(idx - h, 0)]) / (2 * h / c.fps)
        moving = np.linalg.norm(v, axis=1) > MOVING_MPS
        ang = np.angle(np.exp(1j * (np.arctan2(v[:, 1], v[:, 0]) - psi)))[moving]
        off.append(np.degrees(np.abs(ang)))
    r, o, pv = np.concatenate(rates), np.concatenate(off), np.degrees(np.asarray(pivots))
    st = np.degrees(np.concatenate(sole_tilt)) if sole_tilt else np.zeros(0)
    pct = lambda x, q: float(np.percentile(x, q)) if len(x) else float("nan")  # noqa: E731
    return {
        "clips": len(clips),
        "yaw_rate_radps": {"p50": pct(r, 50), "p95": pct(r, 95), "p99": pct(r, 99)},
        "travel_off_heading_deg": {"p50": pct(o, 50), "p90": pct(o, 90)},
        "heading_range_deg_median": float(np.median(ranges)),
        "stances": len(pv),
        "pivot_per_stance_deg": {"p50": pct(pv, 50), "p90": pct(pv, 90)},
        "planted_sole_tilt_deg": {"p50": pct(st, 50), "p95": pct(st, 95)},
        "planted_sole_tilted_frac": float((st > SOLE_TILTED_DEG).mean()) if len(st) else float("nan"),
    }


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", nargs="*", default=[], help="NAME=DATASET[@N] ...")
    ap.add_argument("--policies", nargs="*", default=[], help="NAME=CHECKPOINT ... (per-motion fall times)")
    ap.add_argument("--import-variants", nargs=3, metavar=("BVH_DIR", "CAPTIONS", "OUT"), default=None)
    ap.add_argument("--episodes", type=int, default=256, help="5-s episodes of each fall rate (default: 256)")
    ap.add_argument("--track-seconds", type=float, default=None,
                    help="per-motion tracking this long [s] (default: each motion's own duration)")  # fmt: skip
    ap.add_argument("--with-flagged", action="store_true",
                    help="keep the clips an import flagged (meta 'defects'), statistics and rows alike")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "docs" / "bench" / "mocap_turns_cpu.json"))
    args = ap.parse_args(argv)
    sets = name_value_pairs(args.sets, "--sets", "NAME=DATASET[@N]") if args.sets else {}
    if args.import_variants:
        from robotmdm.robot.mocap.importer import ImportConfig, import_bvh

        src, caps, root = args.import_variants
        for name, fc in variant_configs().items():
            import_bvh(src, caps, Path(root) / name, cfg=ImportConfig(progress=False, feasibility=fc))
            sets[name] = str(Path(root) / name)
    if not sets:
        raise InputError("give --sets NAME=DATASET ... or --import-variants BVH_DIR CAPTIONS OUT")
    policies = name_value_pairs(args.policies, "--policies", "NAME=CHECKPOINT") if args.policies else {}
    if policies:
        from robotmdm.learn.rl.track import check_track_seconds

        check_track_seconds(args.track_seconds, "--track-seconds")
    doc: dict = {"command": "python bench/mocap_turns.py " + " ".join(sys.argv[1:] if argv is None else argv),
                 "sets": {}}  # fmt: skip
    for name, spec in sets.items():
        path, _, n = spec.partition("@")
        clips = [c for c in load_dataset(path).split("train") if args.with_flagged or not c.meta.get("defects")]
        clips = clips[: int(n) if n else None]
        if not clips:
            which = "" if args.with_flagged else " without defects"
            raise InputError(f"--sets {name}={spec}: no train clips{which}")
        row = heading_stats(clips)
        row["root_tilt"] = tilt_stats(clips)
        if policies:
            from robotmdm.learn.rl.track import (
                EvaluateTrackingConfig,
                TrackConfig,
                describe_fall,
                evaluate_tracking,
                simulate_tracking,
            )

            fs, fps = [c.features for c in clips], clips[0].fps
            ids = [str(c.meta.get("clip_id", k)) for k, c in enumerate(clips)]
            for pol, ckpt in policies.items():
                res = simulate_tracking(ckpt, fs, fps, TrackConfig(device="cpu", seed=0, seconds=args.track_seconds))
                ev = evaluate_tracking(ckpt, fs, fps, EvaluateTrackingConfig(
                    episodes=args.episodes, episode_seconds=5.0, device="cpu", seed=0, progress=False))  # fmt: skip
                row.setdefault("policies", {})[pol] = {
                    "fall_time_s": {i: (r.fall_time_s if r.fell else None) for i, r in zip(ids, res)},
                    "why": {i: describe_fall(r, f, fps) for i, r, f in zip(ids, res, fs) if r.fell},
                    "fall_rate_5s": ev["fall_rate"],
                    "tilt_followed": {i: followed_tilt(r, f, fps) for i, r, f in zip(ids, res, fs)},
                }
        doc["sets"][name] = row
        atomic_write_json(Path(args.out), doc)
        y, o = row["yaw_rate_radps"], row["travel_off_heading_deg"]
        print(f"{name} ({row['clips']} clips): yaw rate p50/p95/p99 {y['p50']:.2f}/{y['p95']:.2f}/{y['p99']:.2f} rad/s;"
              f" travel off heading p50/p90 {o['p50']:.0f}/{o['p90']:.0f} deg; heading range median "
              f"{row['heading_range_deg_median']:.0f} deg; planted-foot pivot per stance p50/p90 "
              f"{row['pivot_per_stance_deg']['p50']:.1f}/{row['pivot_per_stance_deg']['p90']:.1f} deg; planted sole "
              f"tilt p50/p95 {row['planted_sole_tilt_deg']['p50']:.1f}/{row['planted_sole_tilt_deg']['p95']:.1f} deg, "
              f"{row['planted_sole_tilted_frac']:.2f} of planted frames over {SOLE_TILTED_DEG:g} deg")  # fmt: skip
        for pol, p in row.get("policies", {}).items():
            times = " ".join(f"{i}:{'stands' if t is None else f'{t:.2f}'}" for i, t in p["fall_time_s"].items())
            print(
                f"  {pol}: falls {p['fall_rate_5s']['mean']:.3f} +- {p['fall_rate_5s']['ci95']:.3f}; fall times {times}"
            )
            deep = [t for t in p["tilt_followed"].values() if t["ref_peak_deg"] >= DEEP_BEND_DEG]
            if deep:
                share = np.median([t["sim_peak_deg"] / t["ref_peak_deg"] for t in deep])
                gap = max(t["max_gap_deg"] for t in deep)
                print(
                    f"  {pol}: on the {len(deep)} motions bent {DEEP_BEND_DEG:g} deg or more, the robot's tilt peak is "
                    f"{share:.2f} of the reference's (median), the gap at most {gap:.0f} deg"
                )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "mocap_turns"))
