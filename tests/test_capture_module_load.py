"""bench/capture_module_load.py: a bad device is a one-line error; on the CPU, after `import newton`, our simulator's
first two steps (the first is its graph capture)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "capture_module_load.py"


def test_bad_device_is_a_one_line_error(tmp_path):
    pytest.importorskip("newton")
    r = subprocess.run([sys.executable, str(SCRIPT), "--device", "bogus", "--out", str(tmp_path / "x.json")],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("capture_module_load: error: --device bogus")
    assert not (tmp_path / "x.json").exists()


def test_rollout_steps_after_import_newton_on_the_cpu(tmp_path):
    # --rollout-only: the forced capture compiles every Newton module on a cold kernel cache (265 s on 2 cores), too
    # long for the suite; the rollout's own capture, which no longer forces the load, is what a user meets.
    pytest.importorskip("newton")
    out = tmp_path / "cml.json"
    r = subprocess.run([sys.executable, str(SCRIPT), "--device", "cpu", "--rollout-only", "--out", str(out)],
                       capture_output=True, text=True, timeout=900)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(out.read_text())
    assert rec["rows"] == [] and rec["replays_correct"]  # the toy kernel: one eager launch, no capture
    assert rec["rollout_first_step_s"] > 0.0 and rec["rollout_second_step_s"] > 0.0
