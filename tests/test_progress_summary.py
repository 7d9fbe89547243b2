"""bench/progress_summary.py: the numbers it reports from a PPO progress.csv, checked by hand, and its bad inputs."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_bench

from robotmdm.robot.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
bench = load_bench("progress_summary")
summarize = bench.summarize

COLUMNS = ["iteration", "env_steps", "wall_time_s", "steps_per_s", "episode/fall_rate"]


def _write(path: Path, rows: list[list]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        w.writerows(rows)
    return path


def test_summary_by_hand(tmp_path):
    # A resumed run: iterations 11-15 of 100 env-steps each (1,000 before it); no episode ended at iteration 12.
    rows = [[10 + k, 1000 + 100 * k, k, 50.0 * k, "" if k == 2 else 0.1 * k] for k in range(1, 6)]
    r = summarize(_write(tmp_path / "p.csv", rows), window=2)
    assert (r["first_iteration"], r["last_iteration"], r["iterations"]) == (11, 15, 5)
    assert r["env_steps_added"] == 500
    assert r["steps_per_s_median_last"] == pytest.approx(225.0)  # median of 200, 250
    assert r["fall_rate_first"] == pytest.approx(0.2)  # iterations 11 and 13: 0.1, 0.3
    assert r["fall_rate_last"] == pytest.approx(0.45)  # 0.4, 0.5


def test_bad_inputs(tmp_path):
    with pytest.raises(InputError, match="two rows or more"):
        summarize(_write(tmp_path / "one.csv", [[1, 100, 1, 10, 0.5]]), window=5)
    run = [sys.executable, str(ROOT / "bench" / "progress_summary.py")]
    p = subprocess.run([*run, f"a={tmp_path / 'none.csv'}"], capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "none.csv: cannot read" in p.stderr
    ok = _write(tmp_path / "ok.csv", [[1, 100, 1, 10, 0.5], [2, 200, 2, 20, 0.25]])
    out = tmp_path / "s.json"
    p = subprocess.run([*run, f"a={ok}", "--window", "1", "--out", str(out)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert json.loads(out.read_text())["runs"]["a"]["fall_rate_last"] == 0.25
    p = subprocess.run([*run, f"a={ok}", "--window", "0"], capture_output=True, text=True)
    assert p.returncode == 2 and "--window must be >= 1" in p.stderr
