"""Checkpoint save/load round trip, and clear errors on corrupt, truncated or mismatched files."""

import pytest
import torch

from robotmdm.learn.checkpoint import card_path, check_shapes, load_checkpoint, read_card, save_checkpoint
from robotmdm.robot.errors import InputError


def test_round_trip(tmp_path):
    net = torch.nn.Linear(3, 2)
    p = save_checkpoint(
        tmp_path / "m.pt", "critic", {"model": net.state_dict(), "step": 7}, {"config": {"a": 1}}
    )
    state, card = load_checkpoint(p, "critic")
    assert state["step"] == 7 and card["config"] == {"a": 1} and card["kind"] == "critic"
    torch.testing.assert_close(state["model"]["weight"], net.weight.detach())
    check_shapes(p, net, state["model"])
    assert read_card(p)["bytes"] == p.stat().st_size


def test_truncated_and_wrong_kind(tmp_path):
    p = save_checkpoint(tmp_path / "m.pt", "policy", {"x": torch.zeros(1000)}, {"config": {}})
    with pytest.raises(InputError, match="expected 'critic'"):
        load_checkpoint(p, "critic")
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(InputError, match="corrupt or truncated"):
        load_checkpoint(p, "policy")
    card_path(p).unlink()
    with pytest.raises(InputError, match="card missing"):
        load_checkpoint(p, "policy")


def test_shape_mismatch(tmp_path):
    p = save_checkpoint(
        tmp_path / "m.pt", "mdm", {"model": torch.nn.Linear(3, 2).state_dict()}, {"config": {}}
    )
    state, _ = load_checkpoint(p, "mdm")
    with pytest.raises(InputError, match="has shape"):
        check_shapes(p, torch.nn.Linear(4, 2), state["model"])
