"""Checkpoint save/load round trip, and clear errors on corrupt, truncated or mismatched files."""

import pytest
import torch

from robotmdm.learn.checkpoint import (
    card_path,
    check_shapes,
    hardware_name,
    load_checkpoint,
    read_card,
    save_checkpoint,
)
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import sha256_file


def test_round_trip(tmp_path):
    net = torch.nn.Linear(3, 2)
    p = save_checkpoint(tmp_path / "m.pt", "critic", {"model": net.state_dict(), "step": 7}, {"config": {"a": 1}})
    state, card = load_checkpoint(p, "critic")
    assert state["step"] == 7 and card["config"] == {"a": 1} and card["kind"] == "critic"
    torch.testing.assert_close(state["model"]["weight"], net.weight.detach())
    check_shapes(p, net, state["model"])
    assert read_card(p)["bytes"] == p.stat().st_size
    assert "hardware" not in card  # no device given, nothing to name


def test_card_names_the_hardware_and_exports_keep_their_source(tmp_path):
    p = save_checkpoint(tmp_path / "m.pt", "critic", {"step": 1}, {"config": {}, "device": "cpu"})
    assert read_card(p)["hardware"] == hardware_name("cpu") and hardware_name("cpu")
    q = save_checkpoint(
        tmp_path / "s.pt", "critic", {"step": 1},
        {"config": {}, "device": "cuda", "hardware": "NVIDIA H100 80GB HBM3", "exported_from": {"file": "m.pt"}},
    )  # fmt: skip
    assert read_card(q)["hardware"] == "NVIDIA H100 80GB HBM3"
    r = save_checkpoint(tmp_path / "r.pt", "critic", {"step": 1}, {"config": {}, "device": "cuda", "exported_from": {}})
    assert "hardware" not in read_card(r)  # an export of a card without it does not guess from this machine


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
    p = save_checkpoint(tmp_path / "m.pt", "mdm", {"model": torch.nn.Linear(3, 2).state_dict()}, {"config": {}})
    state, _ = load_checkpoint(p, "mdm")
    with pytest.raises(InputError, match="has shape"):
        check_shapes(p, torch.nn.Linear(4, 2), state["model"])


def test_kill_between_torch_write_and_card_write_is_recovered(tmp_path, monkeypatch):
    import robotmdm.learn.checkpoint as ck

    p = save_checkpoint(tmp_path / "m.pt", "mdm", {"step": 1}, {"config": {}, "device": "cpu"})
    old_card = read_card(p)
    # Simulate a kill after the new torch file landed but before its card was written.
    monkeypatch.setattr(ck, "_write_card", lambda path, card: card)
    save_checkpoint(p, "mdm", {"step": 2}, {"config": {}, "device": "cpu"})
    monkeypatch.undo()
    assert read_card(p)["save_id"] == old_card["save_id"]  # the card still describes the old file
    card_text = card_path(p).read_text()
    state, card = load_checkpoint(p, "mdm")
    assert state["step"] == 2 and card["save_id"] != old_card["save_id"]
    assert card["sha256"] == sha256_file(p) and card["hardware"] == old_card["hardware"]
    assert card_path(p).read_text() == card_text  # loading is read-only: the card file is untouched


def test_tampered_file_with_same_save_is_corrupt(tmp_path):
    p = save_checkpoint(tmp_path / "m.pt", "mdm", {"w": torch.ones(10)}, {"config": {}})
    card = read_card(p)
    card["sha256"] = "0" * 64  # the card no longer matches, but the file is the same save
    card_path(p).write_text(__import__("json").dumps(card))
    with pytest.raises(InputError, match="corrupt or truncated"):
        load_checkpoint(p, "mdm")
