"""Wall-clock times of what a new user runs first: ``robotmdm --help``, ``robotmdm demo`` and
``robotmdm pipeline --config tiny``, each a fresh process as from a shell. Prints a table and writes
docs/bench/cli_timings.json with the machine (CPU model, cores) and the load average around each run
(other jobs on a shared machine slow these down: the load says how much).

    python bench/cli_timings.py                      # --help x5, demo x2, tiny pipeline x1
    python bench/cli_timings.py --skip-pipeline --demo-runs 3

The README's timing sentences quote this file. Runs use this checkout's cli.py (with the
``.pkg/robotmdm`` link when the checkout has one, else the installed package) and a temporary output
folder; the Warp kernel cache (~/.cache/warp) is whatever this machine has (warm after one run: a first
run on a fresh machine also compiles the kernels, which the ``cold`` note of the JSON says it did not
measure unless the cache was empty).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from robotmdm.robot.errors import run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "bench" / "cli_timings.json"


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ, **(extra or {}))
    pkg = ROOT / ".pkg"
    if (pkg / "robotmdm").exists():
        env["PYTHONPATH"] = os.pathsep.join([str(pkg), str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _load() -> float | None:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(argv: list[str], env: dict[str, str] | None = None) -> dict:
    """One run of ``cli.py argv``: wall time [s], the CPU time it used [s] (user + system, all its
    threads and processes: on a loaded machine the wall time grows, the CPU time much less), the load
    average before and after, and its stderr line count (quiet output: progress lines only)."""
    load_before, cpu0 = _load(), _child_cpu_s()
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, str(ROOT / "cli.py"), *argv], capture_output=True, text=True, env=_env(env))
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return {
        "wall_s": round(wall, 2),
        "cpu_s": round(_child_cpu_s() - cpu0, 2),
        "load_before": load_before,
        "load_after": _load(),
        "stderr_lines": len(p.stderr.splitlines()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--help-runs", type=int, default=5, help="runs of --help (the median is reported)")
    ap.add_argument("--demo-runs", type=int, default=2, help="runs of the demo (the first with an empty cache)")
    ap.add_argument("--skip-pipeline", action="store_true", help="do not time the tiny pipeline")
    ap.add_argument("--out", default=str(OUT), help="JSON file to write")
    args = ap.parse_args()

    warp_cache = Path.home() / ".cache" / "warp"
    record: dict = {
        "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "python": platform.python_version()},
        "warp_cache_warm": warp_cache.is_dir() and any(warp_cache.rglob("*.o")),
        "measured_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "runs": {},
    }
    runs = record["runs"]
    runs["help"] = [timed(["--help"]) for _ in range(args.help_runs)]
    with tempfile.TemporaryDirectory() as tmp:
        # A fresh per-user cache: the first demo embeds its prompt with the sentence encoder, the next
        # ones find it in the cache (what a user sees the first time and afterwards).
        cache = {"ROBOTMDM_CACHE": f"{tmp}/cache"}
        runs["demo_first"] = [timed(["demo", "--out", f"{tmp}/demo0"], cache)]
        runs["demo_next"] = [timed(["demo", "--out", f"{tmp}/demo{k}"], cache) for k in range(1, args.demo_runs)]
        if not args.skip_pipeline:
            runs["pipeline_tiny"] = [timed(["pipeline", "--config", "tiny", "--out", f"{tmp}/tiny"])]
    record["runs"] = runs = {k: v for k, v in runs.items() if v}
    summary = {name: statistics.median(r["wall_s"] for r in rs) for name, rs in runs.items()}
    cpu = {name: statistics.median(r["cpu_s"] for r in rs) for name, rs in runs.items()}
    record["median_wall_s"], record["median_cpu_s"] = summary, cpu
    print(f"{'command':<34}{'median wall [s]':>16}{'CPU [s]':>9}{'runs':>6}{'load 1 min':>14}")
    names = {"help": "robotmdm --help", "demo_first": "robotmdm demo (first)", "demo_next": "robotmdm demo (next)"}
    names["pipeline_tiny"] = "robotmdm pipeline --config tiny"
    for name, rs in runs.items():
        loads = [r["load_before"] for r in rs if r["load_before"] is not None]
        load = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "?"
        print(f"{names[name]:<34}{summary[name]:>16.2f}{cpu[name]:>9.1f}{len(rs):>6}{load:>14}")
    print(f"machine: {record['machine']['cpu']}, {record['machine']['cores']} cores")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "cli_timings"))
