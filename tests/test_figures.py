"""Paper Fig. 3 and Tables 2/3 from hand-made evaluation JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest

import cli
from robotmdm.render.figures import (
    FALL_CAUSE_COLUMNS,
    TABLE2_COLUMNS,
    TABLE3_COLUMNS,
    ccdf,
    histograms,
    load_realism,
    make_figures,
    parse_cell,
    table2_markdown,
    table3_markdown,
)
from robotmdm.robot.errors import InputError


def write(path, obj) -> str:
    path.write_text(json.dumps(obj) if not isinstance(obj, str) else obj)
    return str(path)


def realism_json(tmp_path):
    rng = np.random.default_rng(0)
    sets = {"MDM": rng.normal(5.0, 1.0, 300).tolist(), "RobotMDM": rng.normal(6.5, 0.7, 300).tolist()}
    return write(tmp_path / "realism.json", {"sets": sets}), sets


TABLE2 = {
    "rows": {
        "Dataset": {"r_precision_top3": {"mean": 0.797, "ci95": 0.002}, "fid": {"mean": 0.002, "ci95": 0.0001}},
        "MDM": {
            "r_precision_top3": [0.611, 0.007],
            "fid": {"mean": 0.544, "ci95": 0.044},
            "multimodal_dist": {"mean": 5.566, "ci95": 0.027},
            "diversity": {"mean": 9.559, "ci95": 0.086},
            "multimodality": "not run",
            "realism": {"mean": 5.123, "ci95": 0.05},
        },
        "PhysDiff": "not run",
        "RobotMDM": {"realism": {"mean": 6.789, "ci95": None}, "fid": None},
        "RobotMDM beta=0.01": {"realism": {"mean": 7.001, "ci95": 0.01}},
    },
    "note": "20 replications.",
}
TABLE3 = {
    "rows": {
        "MDM": {"root_lin_vel_mps": {"mean": 0.151, "ci95": 0.004}, "fall_rate": {"mean": 0.125, "ci95": 0.01}},
        "RobotMDM": {"root_lin_vel_mps": {"mean": 0.092, "ci95": 0.003}, "lower_dof_deg": [4.321, 0.123]},
    },
    "fall_rate_by_cause": {"MDM": {"nonfoot_contact": {"mean": 0.109, "ci95": 0.008}}},
}


def test_ccdf_is_monotone_and_exact():
    x, p = ccdf([3.0, 1.0, 2.0, 2.0])
    np.testing.assert_array_equal(x, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(p, [1.0, 0.75, 0.25])
    v = np.random.default_rng(1).normal(size=1000)
    x, p = ccdf(v)
    assert np.all(np.diff(x) > 0) and np.all(np.diff(p) < 0) and p[0] == 1.0 and p[-1] == pytest.approx(1e-3)
    edges, dens = histograms({"a": v, "b": v + 1}, bins=20)
    assert edges.shape == (21,) and edges[0] == v.min() and edges[-1] == pytest.approx(v.max() + 1)
    for d in dens.values():
        assert np.sum(d * np.diff(edges)) == pytest.approx(1.0)


def test_fig3_png_has_the_right_size(tmp_path):
    import cv2

    path, sets = realism_json(tmp_path)
    assert set(load_realism(path)) == {"MDM", "RobotMDM"}
    out = make_figures(tmp_path / "out", realism=path, width=640, height=240)
    assert [p.name for p in out] == ["fig3_realism.png"]
    img = cv2.imread(str(out[0]))
    assert img.shape == (240, 640, 3)
    assert img.std() > 10  # something is drawn


def test_tables_contain_the_numbers(tmp_path):
    t2 = table2_markdown(write(tmp_path / "t2.json", TABLE2))
    lines = t2.splitlines()
    header = next(line for line in lines if line.startswith("| |"))
    assert all(h in header for _, h in TABLE2_COLUMNS)
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| |")]
    assert [r.split("|")[1].strip() for r in rows] == ["Dataset", "MDM", "PhysDiff", "RobotMDM", "RobotMDM beta=0.01"]
    mdm = rows[1]
    for s in ["0.611 ± 0.007", "0.544 ± 0.044", "5.566 ± 0.027", "9.559 ± 0.086", "not run", "5.123 ± 0.050"]:
        assert s in mdm
    assert rows[2].count("not run") == len(TABLE2_COLUMNS)  # PhysDiff row 'not run' (as learn/table2 writes it)
    assert "| 6.789 |" in rows[3] and "20 replications." in t2
    t3 = table3_markdown(write(tmp_path / "t3.json", TABLE3))
    assert all(h in t3 for _, h in TABLE3_COLUMNS)
    assert "0.151 ± 0.004" in t3 and "0.125 ± 0.010" in t3 and "4.321 ± 0.123" in t3 and "0.092 ± 0.003" in t3
    causes = t3[t3.index("Falls by cause") :]
    assert all(h in causes for _, h in FALL_CAUSE_COLUMNS) and "0.109 ± 0.008" in causes
    assert "0.109" not in t3[: t3.index("Falls by cause")]


def test_cli_figures_end_to_end(tmp_path, capsys):
    path, _ = realism_json(tmp_path)
    t2, t3 = write(tmp_path / "t2.json", TABLE2), write(tmp_path / "t3.json", TABLE3)
    code = cli.main(["figures", "--realism", path, "--table2", t2, "--table3", t3, "--out", str(tmp_path / "f")])
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "f").iterdir()) == ["fig3_realism.png", "table2.md", "table3.md"]
    assert "0.611 ± 0.007" in (tmp_path / "f" / "table2.md").read_text()
    assert capsys.readouterr().out.count("wrote") == 3


@pytest.mark.parametrize(
    "flag, content, match",
    [
        ("--realism", "{not json", "not a readable JSON"),
        ("--realism", {"sets": {}}, "at least one set"),
        ("--realism", {"sets": {"MDM": [1.0, "x"]}}, "list of numbers"),
        ("--realism", {"sets": {"MDM": [1.0, float("nan")]}}, "finite"),
        ("--table2", {"MDM": {}}, "no 'rows'"),
        ("--table2", {"rows": {"MDM": {"fidd": [1, 2]}}}, "unknown column"),
        ("--table2", {"rows": {"MDM": {"fid": {"mean": "high"}}}}, "finite number"),
        ("--table3", {"rows": {"MDM": {"fall_rate": [1, 2, 3]}}}, "expected"),
        ("--table3", [1, 2], "JSON object"),
    ],
)
def test_bad_json_exit_2_naming_the_file(tmp_path, capsys, flag, content, match):
    bad = write(tmp_path / "bad.json", content if isinstance(content, str) else json.dumps(content, allow_nan=True))
    assert cli.main(["figures", flag, bad, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.json" in err and match in err
    assert not (tmp_path / "o").exists()  # nothing written on bad input


def test_missing_inputs(tmp_path, capsys):
    assert cli.main(["figures", "--realism", str(tmp_path / "nope.json"), "--out", str(tmp_path)]) == 2
    assert "nope.json: realism file not found" in capsys.readouterr().err
    with pytest.raises(InputError, match="at least one"):
        make_figures(tmp_path)
    assert parse_cell(None, "x").text() == "not run" and parse_cell(2, "x").text() == "2.000"


def test_action_frames_and_library_sheet(tmp_path):
    import cv2

    from robotmdm.render.figures import action_frames, library_sheet
    from robotmdm.robot.motion import FEATURE_DIM, JOINT_POS

    f = np.zeros((50, FEATURE_DIM))
    f[20:, JOINT_POS.start] = np.minimum(np.arange(30), 10) / 10.0  # moves from frame 21, peaks at 30
    idx = action_frames(f, 3)  # 25 % of the peak at frame 23, started 3 frames earlier
    np.testing.assert_array_equal(idx, [20, 25, 30])
    out = library_sheet(tmp_path / "s.png", families=("wave_one_hand",), frames=2, width=48, height=32)
    assert cv2.imread(str(out)).shape == (32, 2 * 48 + 4, 3)
    with pytest.raises(InputError, match="unknown"):
        library_sheet(tmp_path / "x.png", families=("moonwalk",))
