"""Every bad input of the command line is one line on stderr and exit status 2: no traceback, no output
file left behind.

Two tables: (1) generated from the parser itself, every numeric flag of every command given nan, inf
and (for the positive ones) 0 / -1, and every --device given 'cuda' on a machine without CUDA, and
every --out given a path that cannot be written; these fail while parsing, before any heavy import;
(2) written by hand, inputs that only the library can judge (missing and corrupt files, sizes that
cannot fit, empty prompts). A last test keeps every numeric flag on the checked types of cli.py.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cli
from robotmdm.robot.devices import cuda_device_count
from robotmdm.robot.motion import FEATURE_DIM, Motion

ROOT = Path(__file__).resolve().parents[1]
NUMERIC_TYPES = {
    cli.finite_float,
    cli.positive_float,
    cli.nonneg_float,
    cli.unit_float,
    cli.positive_int,
    cli.nonneg_int,
}
POSITIVE_TYPES = {cli.positive_float, cli.positive_int}
OUTPUT_TYPES = {cli.output_file, cli.output_folder}
UNWRITABLE = "/proc/robotmdm-test/out"
"""A path under /proc: no file can be created there, whoever runs the test."""


def _commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """(argv prefix, subparser) of every leaf command."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
        return
    for name, p in subs[0].choices.items():
        yield from _commands(p, (*prefix, name))


def _required_argv(parser: argparse.ArgumentParser, tmp: Path, skip: argparse.Action) -> list[str]:
    """Values that parse for every required argument but ``skip``."""
    argv: list[str] = []
    for a in parser._actions:
        if a is skip or not (a.required or not a.option_strings) or isinstance(a, argparse._HelpAction):
            continue
        if a.choices:
            value = str(next(iter(a.choices)))
        elif a.type in NUMERIC_TYPES:
            value = "1"
        elif a.type in OUTPUT_TYPES:
            value = str(tmp / "out")
        else:
            value = str(tmp / "in")
        argv += [a.option_strings[0], value] if a.option_strings else [value]
    return argv


PARSERS = dict(_commands(cli.build_parser()))
"""argv prefix -> leaf parser, built once."""


def _flag_cases():
    cases = []
    for prefix, parser in PARSERS.items():
        for a in parser._actions:
            if not a.option_strings:
                continue
            flag = a.option_strings[0]
            bad: list[str] = []
            if a.type in NUMERIC_TYPES:
                bad = ["nan", "inf"] + (
                    ["0"] if a.type in POSITIVE_TYPES else ["-1"] if "nonneg" in a.type.__name__ else []
                )
            elif a.type is cli.device_name:
                bad = ["gpu"] + (["cuda"] if cuda_device_count() == 0 else [])
            elif a.type in OUTPUT_TYPES:
                bad = [UNWRITABLE]
            for value in bad:
                cases.append(pytest.param(prefix, a, flag, value, id=f"{' '.join(prefix)} {flag} {value}"))
    return cases


def _assert_one_line_exit_2(code: int, err: str, tmp: Path, before: set[Path]) -> None:
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("robotmdm: error:"), err
    assert "Traceback" not in err
    assert set(tmp.rglob("*")) == before, "an output file was left behind"


@pytest.mark.parametrize("prefix,action,flag,value", _flag_cases())
def test_every_flag_refuses_bad_values_while_parsing(prefix, action, flag, value, tmp_path, capfd):
    parser = PARSERS[prefix]
    skip = next(a for a in parser._actions if a.dest == action.dest)
    argv = [*prefix, *_required_argv(parser, tmp_path, skip), flag, value]
    before = set(tmp_path.rglob("*"))
    code = cli.main(argv)
    err = capfd.readouterr().err
    _assert_one_line_exit_2(code, err, tmp_path, before)
    assert flag in err or "argument" in err, err


def test_every_numeric_flag_uses_a_checked_type():
    """A float or int flag parsed by plain float()/int() would accept nan, inf or negative sizes."""
    loose = [
        f"{' '.join(prefix)} {a.option_strings[0]}"
        for prefix, parser in _commands(cli.build_parser())
        for a in parser._actions
        if a.option_strings and a.type in (float, int)
    ]
    assert not loose, f"use cli.finite_float / positive_int / ... for: {loose}"


# ----------------------------------------------------------------------------------------------
# inputs only the library can judge
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inputs")
    feats = np.zeros((10, FEATURE_DIM), np.float32)
    feats[:, 0] = 0.5
    Motion(feats, 30.0, ["a robot stands"]).save(d / "ok.npz")
    (d / "garbage.npz").write_bytes(b"not a zip file")
    (d / "garbage.pt").write_bytes(b"not a checkpoint")
    (d / "garbage.pt.json").write_text('{"kind": "ppo_policy", "version": 1, "sha256": "0"}')
    (d / "bad.json").write_text("{")
    (d / "empty").mkdir()
    (d / "good").mkdir()
    (d / "good" / "ok.npz").write_bytes((d / "ok.npz").read_bytes())
    return d


CASES = {
    # files that are missing, of the wrong kind, or corrupt
    "render missing": ["render", "--motion", "{d}/nope.npz", "--out", "{t}/a.webm"],
    "render garbage": ["render", "--motion", "{d}/garbage.npz", "--out", "{t}/a.webm"],
    "render gif": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.gif"],
    "render fps 1e9": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.webm", "--fps", "1e9"],
    "render width 1e6": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.png", "--width", "1000000"],
    "render sheet 1e5": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.png", "--sheet", "100000"],
    "compare still-frames": ["compare", "--prompt", "a", "--out", "{t}/c.png", "--still-frames", "100000"],
    "render frame": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.png", "--frame", "999"],
    "render sim+ghost": ["render", "--motion", "{d}/ok.npz", "--out", "{t}/a.png", "--sim", "x", "--ghost", "y"],
    "render --out is a folder": ["render", "--motion", "{d}/ok.npz", "--out", "{d}/empty"],
    "export-usd obj": ["export-usd", "--motion", "{d}/ok.npz", "--out", "{t}/a.obj"],
    "export-usd sim garbage": [
        "export-usd",
        "--motion",
        "{d}/ok.npz",
        "--out",
        "{t}/a.usda",
        "--sim",
        "{d}/garbage.pt",
    ],
    "export-csv txt": ["export-csv", "--motion", "{d}/ok.npz", "--out", "{t}/a.txt"],
    "export-csv rate 1e9": ["export-csv", "--motion", "{d}/ok.npz", "--out", "{t}/a.csv", "--rate", "1e9"],
    "track missing policy": ["track", "--motion", "{d}/ok.npz", "--policy", "{d}/nope.pt"],
    "track garbage policy": ["track", "--motion", "{d}/ok.npz", "--policy", "{d}/garbage.pt", "--out", "{t}/s.npz"],
    "track seconds 1e9": ["track", "--motion", "{d}/ok.npz", "--seconds", "1e9", "--out", "{t}/s.npz"],
    "generate blank prompt": ["generate", "--prompt", "  ", "--out", "{t}/gen"],
    "generate missing checkpoint": ["generate", "--checkpoint", "{d}/nope.pt", "--prompt", "a", "--out", "{t}/g"],
    "generate samples 100000": ["generate", "--prompt", "a", "--samples", "100000", "--out", "{t}/gen"],
    "compare missing mdm": ["compare", "--prompt", "a", "--out", "{t}/c.webm", "--mdm", "{d}/nope.pt"],
    "compare avi": ["compare", "--prompt", "a", "--out", "{t}/c.avi"],
    "demo missing policy": ["demo", "--out", "{t}/demo", "--policy", "{d}/nope.pt"],
    "figures bad json": ["figures", "--realism", "{d}/bad.json", "--out", "{t}/fig"],
    "embed-texts nothing": ["embed-texts", "--out", "{t}/t.npz"],
    "dataset stats missing": ["dataset", "stats", "{d}/nope"],
    "import-bvh missing": ["dataset", "import-bvh", "{d}/nope", "--captions", "{d}/nope.csv", "--out", "{t}/ds"],
    "finetune value-cap nan": ["finetune", "--mdm", "a", "--critic", "b", "--dataset", "c", "--value-cap", "nan"],
    "evaluate tracking empty": ["evaluate", "tracking", "--motions", "{d}/empty", "--out", "{t}/e.json"],
    "evaluate tracking seconds": ["evaluate", "tracking", "--motions", "{d}/good", "--seconds", "1e9"],
    "pipeline config": ["pipeline", "--config", "nope"],
    "export-model missing": ["export-model", "{d}/nope.pt", "--out", "{t}/m.pt"],
    "robot info bad mjcf": ["robot", "info", "--mjcf", "{d}/bad.json"],
}


@pytest.mark.parametrize("name", list(CASES))
def test_library_errors_are_one_line(name, files, tmp_path, capfd):
    argv = [a.format(d=files, t=tmp_path) for a in CASES[name]]
    before = set(tmp_path.rglob("*"))
    code = cli.main(argv)
    err = capfd.readouterr().err
    _assert_one_line_exit_2(code, err, tmp_path, before)


def test_a_real_process_prints_one_line_and_exits_2(tmp_path):
    """Through the interpreter, as a user runs it: stderr is exactly one line (no Warp or encoder noise)."""
    env = {"PYTHONPATH": f"{ROOT / '.pkg'}:{ROOT}", "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    for argv in (["track", "--motion", "x.npz", "--seconds", "nan"], ["profile", "--device", "cuda:7"]):
        count = cuda_device_count()
        if argv[-1] == "cuda:7" and (count is None or count > 7):
            continue
        p = subprocess.run([sys.executable, str(ROOT / "cli.py"), *argv], capture_output=True, text=True, env=env)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_help_imports_neither_torch_nor_warp():
    code = "import sys, cli; cli.build_parser().format_help(); print(sorted({'torch', 'warp'} & set(sys.modules)))"
    env = {"PYTHONPATH": f"{ROOT / '.pkg'}:{ROOT}", "PATH": "/usr/bin:/bin"}
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == "[]", p.stdout + p.stderr


def test_demo_prompt_in_help_is_the_demo_default():
    from robotmdm.learn.app.demo import DEMO_PROMPT

    assert cli.DEMO_PROMPT_HELP == DEMO_PROMPT


def test_gpu_minded_scripts_sample_on_the_card_where_there_is_one(monkeypatch):
    """bench/table3_protocols.py and the other sampling scripts default --device to robot.devices.default_device():
    cuda where the driver finds a card (session 33 lost a GPU call sampling Table 3 on the card's host CPU)."""
    import robotmdm.robot.devices as devices

    monkeypatch.setattr(devices, "cuda_device_count", lambda: 0)
    assert devices.default_device() == "cpu"
    monkeypatch.setattr(devices, "cuda_device_count", lambda: 2)
    assert devices.default_device() == "cuda"
    monkeypatch.setattr(devices, "cuda_device_count", lambda: None)  # a driver, no /proc listing
    assert devices.default_device() == "cuda"
    for script in ("table3_protocols", "critic_robustness", "generate_verified", "paraphrase_eval", "prompt_check"):
        text = (ROOT / "bench" / f"{script}.py").read_text()
        assert '"--device", default=default_device()' in text, script
