"""User errors of the benchmark scripts: one line on stderr and status 2, as in cli.py (robot/errors.py)."""

from __future__ import annotations

import ast
import errno
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_bench

from robotmdm.robot.errors import InputError, name_value_pairs, run_reporting_user_errors

ROOT = Path(__file__).resolve().parents[1]


def test_run_reporting_user_errors(capsys):
    assert run_reporting_user_errors(lambda: 3, "x") == 3
    assert run_reporting_user_errors(lambda: None, "x") == 0

    def bad_input():
        raise InputError("--dataset d: dataset folder not found")

    assert run_reporting_user_errors(bad_input, "prog") == 2
    assert capsys.readouterr().err == "prog: error: --dataset d: dataset folder not found\n"

    def missing_file():
        raise FileNotFoundError(errno.ENOENT, "No such file or directory", "runs/a.pt")

    assert run_reporting_user_errors(missing_file, "prog") == 2
    assert capsys.readouterr().err == "prog: error: runs/a.pt: No such file or directory\n"

    def interrupted():
        raise KeyboardInterrupt

    assert run_reporting_user_errors(interrupted, "prog") == 130
    assert capsys.readouterr().err == "prog: interrupted\n"

    def bug():
        raise OSError("device lost")  # no file named: a real failure keeps its traceback

    with pytest.raises(OSError, match="device lost"):
        run_reporting_user_errors(bug, "prog")
    with pytest.raises(ZeroDivisionError):
        run_reporting_user_errors(lambda: 1 / 0, "prog")


def _main_block_calls(path: Path) -> list[str]:
    """Names of the functions called in the script's ``if __name__ == "__main__":`` block."""
    tree = ast.parse(path.read_text())
    names = []
    for node in tree.body:
        if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
            for sub in ast.walk(node):
                if isinstance(sub, ast.Call) and isinstance(sub.func, ast.Name):
                    names.append(sub.func.id)
    return names


def test_every_bench_script_reports_user_errors_in_one_line():
    scripts = [p for p in sorted((ROOT / "bench").glob("*.py")) if '__name__ == "__main__"' in p.read_text()]
    assert len(scripts) > 20
    # roofline.py takes no arguments and reads no file: it only prints the estimate.
    checked = [p for p in scripts if p.name != "roofline.py"]
    missing = [p.name for p in checked if "run_reporting_user_errors" not in _main_block_calls(p)]
    assert not missing, missing


@pytest.mark.parametrize(
    "script",
    ["table3_protocols.py", "paraphrase_eval.py", "fid_floor.py", "data_filters.py", "family_features.py",
     "side_accuracy.py", "critic_gradient_share.py", "held_out_loss.py"],
)  # fmt: skip
def test_bench_script_bad_dataset_is_one_line(script, tmp_path):
    missing = tmp_path / "no_such_dataset"
    res = subprocess.run(
        [sys.executable, str(ROOT / "bench" / script), "--dataset", str(missing)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{Path(script).stem}: error: ") and str(missing) in lines[0]


def test_name_value_pairs():
    assert name_value_pairs(["B=y", "A=x=1"], "--models") == {"B": "y", "A": "x=1"}
    assert list(name_value_pairs(["B=y", "A=x"], "--models")) == ["B", "A"]  # the order given
    for bad in (["mdm.pt"], ["=x"], ["A="]):
        with pytest.raises(InputError, match="expected NAME=CHECKPOINT"):
            name_value_pairs(bad, "--models", "NAME=CHECKPOINT")
    with pytest.raises(InputError, match="'A' is given twice"):
        name_value_pairs(["A=x", "A=y"], "--models")


def test_bench_script_bad_name_checkpoint_is_one_line(tmp_path):
    argv = [sys.executable, str(ROOT / "bench" / "tracking_real.py"), "--policies", "checkpoints/policy.pt"]
    res = subprocess.run([*argv, "--sets", "a=b"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert res.returncode == 2
    assert res.stderr.strip() == "tracking_real: error: --policies 'checkpoints/policy.pt': expected NAME=CHECKPOINT"


def test_mdm_recipe_ab_reads_its_arms_and_refuses_bad_ones(tmp_path):

    mod = load_bench("mdm_recipe_ab")
    assert mod.parse_arm("32:1500") == (32, 1500)
    for bad in ("32", "a:b", "0:10", "32:1500:2"):
        with pytest.raises(InputError, match="--arms"):
            mod.parse_arm(bad)
    res = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "mdm_recipe_ab.py"), "--dataset", str(tmp_path / "none"),
         "--text-cache", str(tmp_path / "t.npz")],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert res.returncode == 2
    assert res.stderr.strip() == f"mdm_recipe_ab: error: --dataset {tmp_path / 'none'}: not found"
