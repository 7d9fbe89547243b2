"""bench/mocap_turns.py: heading statistics against library clips whose turn is known, and its per-motion rows."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from robotmdm.robot.clip import Clip
from robotmdm.robot.dataset import write_dataset
from robotmdm.robot.errors import InputError
from robotmdm.robot.library import LibraryConfig, generate_clip

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("bench_mocap_turns", ROOT / "bench" / "mocap_turns.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)
CFG = LibraryConfig(min_duration=4.0, max_duration=4.0)


def _clip(family: str, seed: int, cid: str) -> Clip:
    g = generate_clip(family, np.random.default_rng(seed), CFG, defective=False)
    return Clip(g.solved.features, [family], "train", {"clip_id": cid}, 30.0)


def test_heading_stats_know_a_turn_from_a_stand():
    stand, turn = _clip("stand_idle", 1, "s"), _clip("turn_in_place", 1, "t")
    s, t = bench.heading_stats([stand]), bench.heading_stats([turn])
    assert s["yaw_rate_radps"]["p95"] < 1e-6 and s["heading_range_deg_median"] < 1e-3
    assert t["yaw_rate_radps"]["p95"] > 0.2 and t["heading_range_deg_median"] > 20.0
    walk = bench.heading_stats([_clip("walk_forward", 1, "w")])
    assert walk["travel_off_heading_deg"]["p50"] < 5.0  # a straight walk goes where the pelvis faces


def test_rows_per_motion_and_bad_input(tmp_path):
    clips = [_clip("stand_idle", 1, "s"), _clip("turn_in_place", 1, "t")]
    write_dataset(tmp_path / "ds", clips, {})
    out = tmp_path / "o.json"
    argv = ["--sets", f"lib={tmp_path / 'ds'}", "--policies", "p=checkpoints/policy.pt", "--episodes", "4",
            "--out", str(out)]  # fmt: skip
    assert bench.main(argv) == 0
    row = json.loads(out.read_text())["sets"]["lib"]
    assert row["clips"] == 2 and set(row["policies"]["p"]["fall_time_s"]) == {"s", "t"}
    assert 0.0 <= row["policies"]["p"]["fall_rate_5s"]["mean"] <= 1.0
    with pytest.raises(InputError, match="give --sets"):
        bench.main(["--out", str(out)])
