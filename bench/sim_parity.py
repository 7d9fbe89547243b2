"""Parity of our Warp simulator with its references, as numbers: MuJoCo C (mass matrix, forward
accelerations, body kinematics, one implicitfast step), the closed-form free fall, and standing /
drop on flat ground (robotmdm.kernels.parity; the tests assert bounds on the same figures).

    python bench/sim_parity.py --device cpu --out docs/bench/sim_parity_cpu.json

Prints a table (figure, measured, the bound the tests assert: ``parity.BOUNDS``) and writes JSON.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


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
    for name in parity.BOUNDS:
        t0 = time.perf_counter()
        results[name] = getattr(parity, name)(robot, args.device)
        results[name]["wall_s"] = time.perf_counter() - t0
    print(f"simulator parity on {args.device} ({card})")
    print(f"{'check':<24}{'figure':<36}{'measured':>12}{'test bound':>12}")
    for name, figures in results.items():
        for key, value in figures.items():
            bound = parity.BOUNDS[name].get(key)
            shown = f"{value:.3g}" if isinstance(value, float) else str(value)
            print(f"{name:<24}{key:<36}{shown:>12}{'' if bound is None else f'{bound:g}':>12}")
    if args.out is not None:
        atomic_write_json(args.out, {"device": args.device, "card": card, "results": results, "bounds": parity.BOUNDS})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "sim_parity"))
