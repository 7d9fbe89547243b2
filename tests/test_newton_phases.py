"""bench/newton_phases.py: its bad arguments, and on a machine with newton and mujoco_warp the phases it times."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "newton_phases.py"


@pytest.mark.parametrize("args", [["--configs", "bogus"], ["--worlds", "0"], ["--steps", "0"]])
def test_bad_arguments_are_one_line_errors(args):
    r = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.startswith("newton_phases: error:") and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_phases_on_the_cpu(tmp_path):
    pytest.importorskip("newton")
    pytest.importorskip("mujoco_warp")
    out = tmp_path / "phases.json"
    args = ["--device", "cpu", "--worlds", "2", "--steps", "2", "--configs", "floor_only", "--out", str(out)]
    r = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    (row,) = json.loads(out.read_text())["rows"]
    assert row["config"] == "floor_only" and row["world_count"] == 2 and "error" not in row
    for phase in ("add_mjcf", "replicate", "finalize", "solver_init", "first_step"):
        assert row[f"{phase}_s"] >= 0.0
    assert row["eager_world_steps_per_s"] > 0.0 and row["world_steps_per_s"] > 0.0
    assert row["cuda_graph"] is False and "graph_capture_s" not in row  # the CPU has no CUDA graph to capture
