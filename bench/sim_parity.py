"""Parity of our Warp simulator with its references, as numbers: MuJoCo C (mass matrix, forward
accelerations, body kinematics, one implicitfast step), the closed-form free fall, and standing /
drop on flat ground (robotmdm.kernels.parity; the tests assert bounds on the same figures).

    python bench/sim_parity.py --device cpu --out docs/bench/sim_parity_cpu.json

Prints a table (figure, measured, bound asserted by the tests) and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BOUNDS = {
    "mass_matrix_and_qacc": {
        "mass_matrix_rel": 1e-4, "qacc_rel": 1e-4, "body_pos_m": 1e-5, "body_quat_dot_err": 1e-5,
        "body_ang_vel_radps": 1e-4, "body_lin_vel_mps": 1e-4,
    },
    "one_step_implicitfast": {
        "torque_nm": 1e-4, "qvel_rel": 1e-4, "joint_q_rad": 1e-5, "root_pos_m": 1e-5, "root_quat_dot_err": 1e-5,
        "max_torque_fraction_of_limit": 1.0,
    },
    "free_fall": {"z_vs_euler_m": 2e-4, "vz_mps": 1e-4, "joint_q_rad": 1e-5, "xy_m": 1e-6},
    "standing_and_drop": {
        "nan_resets": 0, "stand_drift_m": 0.01, "stand_drift_after_6s_m": 2e-3, "stand_penetration_m": 5e-3,
        "stand_joint_speed_after_2s_radps": 0.2, "drop_speed_after_5s_mps": 0.05,
        "drop_joint_speed_after_5s_radps": 0.5, "drop_movement_after_5s_m": 0.01, "drop_penetration_after_5s_m": 0.03,
    },
}  # fmt: skip
"""The bounds the tests assert (upper bounds; for the robot's standing height a lower one, 0.45 m)."""


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    import warp as wp

    from robotmdm.kernels import parity
    from robotmdm.robot.description import load_robot
    from robotmdm.robot.fileio import atomic_write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", help="Warp device (cpu or cuda:0)")
    ap.add_argument("--out", type=Path, default=None, help="JSON output")
    args = ap.parse_args(argv)
    wp.config.quiet = True
    wp.init()
    robot = load_robot()
    card = wp.get_device(args.device).name if args.device.startswith("cuda") else platform.processor() or "cpu"
    results = {}
    for name in BOUNDS:
        t0 = time.perf_counter()
        results[name] = getattr(parity, name)(robot, args.device)
        results[name]["wall_s"] = time.perf_counter() - t0
    print(f"simulator parity on {args.device} ({card})")
    print(f"{'check':<24}{'figure':<36}{'measured':>12}{'test bound':>12}")
    for name, figures in results.items():
        for key, value in figures.items():
            bound = BOUNDS[name].get(key)
            shown = f"{value:.3g}" if isinstance(value, float) else str(value)
            print(f"{name:<24}{key:<36}{shown:>12}{'' if bound is None else f'{bound:g}':>12}")
    if args.out is not None:
        atomic_write_json(args.out, {"device": args.device, "card": card, "results": results, "bounds": BOUNDS})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
