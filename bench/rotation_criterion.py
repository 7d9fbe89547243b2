"""The tracking task's rotation criterion beside a twist-free one, on the same rollouts (issue #17, session 33).

The task ends an episode when theta, the angle between the robot's and the reference's heading-free root rotations
(q_rel = q_yaw(-psi) q, psi the heading of the root's x axis on the ground; kernels/tracking.py), passes 1 rad. In a
deep bend that x axis points nearly down, psi turns fast with small rolls, and theta grows by the heading's error
(on the held-out CMU subject 02_06 at 1.73 s: 55 deg where the twist-free angle is 40). This script tracks each motion
once (learn.rl.track.simulate_tracking: nominal robot, from the first frame, the robot simulated on past its first
termination) and reports per motion, from the recorded states at the motion's frames:

* ``kernel_s``: the first termination and its causes, as the task saw them;
* ``heading_free_s``: when theta passes the limit, recomputed from the features (checks the recomputation);
* ``swing_s``: when the angle between the two twist-free rotations (the swing of q about the world's z axis, which
  keeps the tilt from upright and drops every turn about the vertical) passes it;
* ``height_s``: when the root height is off the reference's by more than the task's limit;
* ``alternative_s``: the first of swing_s, height_s and the kernel's termination when it was not the rotation or
  came past the reference's last frame (``past_reference_end``: nothing to recompute there); a lower bound on the
  time with the swing criterion: contacts of bodies other than the feet after a rotation termination are not
  re-checked.

    python bench/rotation_criterion.py --sets cmu_heldout=runs/cmu_sets/heldout/dataset \\
        --policies s9=checkpoints/policy.pt --seconds 5 --out docs/bench/rotation_criterion_session33_cpu.json

Prints the falls within the episode under each reading and writes the per-motion times (JSON, atomically).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors
from robotmdm.robot.motion import ROOT_HEIGHT, ROOT_ROT
from robotmdm.robot.rotations import quat_conj, quat_from_rotvec, quat_mul, quat_normalize, quat_to_rotvec


def swing(q: np.ndarray) -> np.ndarray:
    """The twist-free part s of (n, 4) rotations q = t s with t a turn about the world's z axis (q's own w and z
    components, normalised) and s a rotation about a horizontal axis: t^-1 q. s keeps q's tilt from upright."""
    t = np.zeros_like(q)
    t[:, 0], t[:, 3] = q[:, 0], q[:, 3]
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    t = np.where(norm > 1e-9, t / np.maximum(norm, 1e-12), np.array([1.0, 0.0, 0.0, 0.0]))
    return quat_normalize(quat_mul(quat_conj(t), q))


def rotation_errors(sim: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(theta, theta_swing) (n,) [rad] per frame of two (n, 47) motions: the angle between their heading-free root
    rotations (ROOT_ROT), what the task compares, and between those rotations' swings."""
    qs = quat_from_rotvec(sim[:, ROOT_ROT].astype(np.float64))
    qr = quat_from_rotvec(ref[:, ROOT_ROT].astype(np.float64))
    angle = lambda q: np.linalg.norm(quat_to_rotvec(q), axis=1)  # noqa: E731
    return angle(quat_mul(quat_conj(qr), qs)), angle(quat_mul(quat_conj(swing(qr)), swing(qs)))


def _first(mask: np.ndarray, fps: float) -> float | None:
    idx = np.flatnonzero(mask)
    return None if len(idx) == 0 else float(idx[0] / fps)


def motion_times(result, reference: np.ndarray, fps: float, task) -> dict:
    """The per-motion times of the module docstring for one TrackResult of ``reference`` (n, 47) at ``fps``."""
    n = min(len(result.features), len(reference))
    sim, ref = result.features[:n], reference[:n]
    theta, theta_sw = rotation_errors(sim, ref)
    height = np.abs(sim[:, ROOT_HEIGHT] - ref[:, ROOT_HEIGHT]) > task.max_height_error
    out = {
        "kernel_s": result.fall_time_s if result.fell else None,
        "kernel_causes": list(result.fall_causes),
        "heading_free_s": _first(theta > task.max_rot_error, fps),
        "swing_s": _first(theta_sw > task.max_rot_error, fps),
        "height_s": _first(height, fps),
    }
    # Past the reference's last frame the task compares against the frame it holds; the features end there, so a
    # termination then is kept as the task saw it, whatever its cause.
    out["past_reference_end"] = out["kernel_s"] is not None and out["kernel_s"] * fps >= n - 1
    keep = out["past_reference_end"] or "rotation_error" not in out["kernel_causes"]
    other = out["kernel_s"] if out["kernel_s"] is not None and keep else None
    times = [t for t in (out["swing_s"], out["height_s"], other) if t is not None]
    out["alternative_s"] = min(times) if times else None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", nargs="+", required=True, help="NAME=DATASET ... (its 'train' split)")
    ap.add_argument("--policies", nargs="+", required=True, help="NAME=CHECKPOINT ...")
    ap.add_argument("--seconds", type=float, default=5.0, help="episode length [s]")
    ap.add_argument("--out", default="docs/bench/rotation_criterion.json")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.seconds) and args.seconds > 0.0):
        raise InputError(f"--seconds {args.seconds}: give a positive number of seconds")
    sets = name_value_pairs(args.sets, "--sets", "NAME=DATASET")
    policies = name_value_pairs(args.policies, "--policies", "NAME=CHECKPOINT")

    from robotmdm.kernels.tracking import TrackingConfig
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.dataset import load_dataset
    from robotmdm.robot.fileio import atomic_write_json

    task = TrackingConfig()
    given = sys.argv[1:] if argv is None else argv
    doc = {"command": "python bench/rotation_criterion.py " + " ".join(given), "sets": {}}
    for set_name, folder in sets.items():
        clips = load_dataset(folder).split("train")
        if not clips:
            raise InputError(f"--sets {set_name}={folder}: no clips in its 'train' split")
        fs, fps = [c.features for c in clips], clips[0].fps
        ids = [str(c.meta.get("clip_id", k)) for k, c in enumerate(clips)]
        for pol, ckpt in policies.items():
            res = simulate_tracking(ckpt, fs, fps, TrackConfig(device="cpu", seed=0, seconds=args.seconds))
            rows = {i: motion_times(r, f, fps, task) for i, r, f in zip(ids, res, fs)}
            falls = {
                k: sum(r[k] is not None and r[k] < args.seconds for r in rows.values()) / len(rows)
                for k in ("kernel_s", "heading_free_s", "alternative_s")
            }
            doc["sets"].setdefault(set_name, {})[pol] = {"motions": rows, "falls": falls}
            print(
                f"{set_name} / {pol}: falls within {args.seconds:g} s of {len(rows)} motions: the task's "
                f"{falls['kernel_s']:.3f}, its criterion recomputed {falls['heading_free_s']:.3f}, with the twist-free "
                f"criterion {falls['alternative_s']:.3f}"
            )
    atomic_write_json(Path(args.out), doc)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "rotation_criterion"))
