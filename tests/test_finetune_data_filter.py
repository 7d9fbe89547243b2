"""finetune --data-filter: L_MDM on the clips without a defect label, or on those the critic or one simulated
tracking with the policy ranks highest."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from test_finetune import CAPTIONS, TINY, ft_config, tiny_setup

import cli
from robotmdm.learn.checkpoint import read_card
from robotmdm.learn.diffusion.finetune import filter_training_clips, finetune
from robotmdm.learn.diffusion.generate import sample_motions
from robotmdm.learn.diffusion.text_encoder import EmbeddingCache
from robotmdm.learn.diffusion.train_mdm import clips_from_dataset, load_mdm
from robotmdm.learn.rl.critic import load_critic, realism_per_motion
from robotmdm.robot.errors import InputError

POLICY = Path(__file__).resolve().parents[1] / "checkpoints" / "policy.pt"


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    return tiny_setup(tmp_path_factory.mktemp("ftf"), n_clips=8, steps=120)


def test_filters_keep_what_they_say(base):
    tmp, clips, _ = base
    labelled = [dataclasses.replace(c, defects=("too_fast",) if k % 3 == 0 else ()) for k, c in enumerate(clips)]
    kept, info = filter_training_clips(labelled, "clean")
    assert [c.defects for c in kept] == [()] * 5 and info == {"mode": "clean", "of": 8, "kept": 5}
    assert filter_training_clips(labelled, "all")[1]["kept"] == 8
    # 'critic': the ceil(0.3 * 8) = 3 clips of highest Realism, in dataset order, against realism_per_motion here.
    critic = load_critic(tmp / "critic.pt")
    r = [float(realism_per_motion(critic, torch.from_numpy(c.features[None]))[0]) for c in clips]
    kept, info = filter_training_clips(clips, "critic", critic, TINY.max_frames, 0.3)
    best = sorted(np.argsort(r)[::-1][:3])
    assert [id(c) for c in kept] == [id(clips[i]) for i in best]
    assert info["kept"] == 3 and info["min_realism"] == pytest.approx(sorted(r)[-3], abs=1e-5)
    with pytest.raises(InputError, match="data_filter"):
        filter_training_clips(clips, "best")
    # 'tracked': ranked by what the tracker measured on the model's frames: no fall first, then the reward.
    seen = []
    fell = np.array([k % 4 == 1 for k in range(8)])
    reward = np.array([0.9, 0.99, 0.5, 0.8, 0.95, 0.2, 0.7, 0.6])

    def tracker(motions):
        seen.extend(m.shape[0] for m in motions)
        return fell, reward

    kept, info = filter_training_clips(clips, "tracked", max_frames=70, keep_fraction=0.5, tracker=tracker)
    # Standing clips by reward: 4 (0.95), 0 (0.9), 3 (0.8), 6 (0.7); clip 1 (0.99) fell, so it ranks after them.
    assert [id(c) for c in kept] == [id(clips[i]) for i in (0, 3, 4, 6)]
    assert info == {"mode": "tracked", "of": 8, "kept": 4, "keep_fraction": 0.5, "fell": 2, "min_reward": 0.7}
    assert seen == [min(c.features.shape[0], 70) for c in clips]
    kept, _ = filter_training_clips(clips, "tracked", max_frames=70, keep_fraction=0.85, tracker=tracker)
    assert [id(c) for c in kept] == [id(clips[i]) for i in (0, 1, 2, 3, 4, 6, 7)]  # 7 of 8: the fallen 1 by reward
    with pytest.raises(InputError, match="needs a tracking policy"):
        filter_training_clips(clips, "tracked")


def test_the_filter_reaches_training(base, tmp_path):
    """Without the critic term (beta 0), L_MDM on the two gentlest clips alone makes the model's predictions gentler
    than the same fine-tune on every clip: the filter changes what the generator learns, not only the card."""
    tmp, clips, cfg = base
    critic = load_critic(tmp / "critic.pt")

    def realism_after(name, **kw):
        ft = ft_config(tmp_path / name, cfg, tmp / "critic.pt", max_steps=40, beta=0.0, **kw)
        finetune(ft, clips=clips)
        model, sched, _ = load_mdm(ft.out)
        cache = EmbeddingCache(cfg.text_cache)
        text = torch.from_numpy(np.stack([cache.get(c) for c in CAPTIONS])).repeat_interleave(2, 0)
        with torch.no_grad():
            gen = sample_motions(model, sched, text, 60, 2.5, torch.Generator().manual_seed(1), steps=10)
        return float(realism_per_motion(critic, gen).mean()), read_card(ft.out)

    r_all, card_all = realism_after("all")
    r_kept, card = realism_after("critic", data_filter="critic", data_keep_fraction=0.25)
    assert card["data_filter"]["kept"] == 2 and card["train_clips"] == 2 and card_all["train_clips"] == 8
    assert card["data_filter"]["mode"] == "critic" and card_all["data_filter"]["mode"] == "all"
    assert r_kept > r_all + 0.05, (r_all, r_kept)


def test_cli_data_filter(base, tmp_path, capsys):
    from robotmdm.robot.clip import Clip
    from robotmdm.robot.dataset import write_dataset

    tmp, clips, cfg = base
    rows = [Clip(c.features, c.captions, "train", {"defects": ["jitter"]} if k < 3 else {}, 30.0)
            for k, c in enumerate(clips)]  # fmt: skip
    data = write_dataset(tmp_path / "ds", rows, {"name": "tiny"})
    assert [c.defects for c in clips_from_dataset(data)[0][:4]] == [("jitter",)] * 3 + [()]
    out = tmp_path / "rm.pt"
    args = ["finetune", "--mdm", cfg.out, "--critic", str(tmp / "critic.pt"), "--dataset", str(data)]
    args += ["--out", str(out), "--text-cache", cfg.text_cache, "--no-encoder", "--max-steps", "1", "--batch-size", "4"]
    assert cli.main(args + ["--data-filter", "clean"]) == 0
    assert read_card(out)["data_filter"] == {"mode": "clean", "of": 8, "kept": 5}
    # Resuming under another filter is another data set: refused, nothing overwritten.
    assert cli.main(args + ["--max-steps", "2"]) == 2
    assert "fine-tuned on other data" in capsys.readouterr().err
    assert cli.main(args + ["--data-filter", "critic", "--data-keep-fraction", "0", "--no-resume"]) == 2
    assert "data_keep_fraction must be in (0, 1]" in capsys.readouterr().err
    assert cli.main(args + ["--data-filter", "tracked", "--no-resume"]) == 2
    assert "needs a tracking policy (--policy)" in capsys.readouterr().err
    if POLICY.is_file():  # the shipped policy tracks the 8 clips once on the CPU and the better half is kept
        tracked = ["--data-filter", "tracked", "--policy", str(POLICY), "--data-keep-fraction", "0.5", "--no-resume"]
        assert cli.main(args + tracked + ["--device", "cpu"]) == 0
        f = read_card(out)["data_filter"]
        assert f["mode"] == "tracked" and f["kept"] == 4 and f["of"] == 8 and len(f["policy"]["sha256"]) == 64
    # Unlabelled data: 'clean' keeps everything and says so on stderr.
    plain = write_dataset(tmp_path / "plain", [dataclasses.replace(r, meta={}) for r in rows], {"name": "tiny"})
    args[args.index(str(data))] = str(plain)
    assert cli.main(args + ["--data-filter", "clean", "--no-resume"]) == 0
    assert "no clip carries a defect label; all 8 kept" in capsys.readouterr().err


@pytest.mark.skipif(not POLICY.is_file(), reason="shipped checkpoints/policy.pt is needed")
def test_policy_tracker_is_simulate_tracking():
    """The 'tracked' filter's tracker is simulate_tracking's fall flags and rewards, chunked into batches of worlds."""
    from robotmdm.learn.diffusion.finetune import policy_tracker
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.library import LibraryConfig, generate_clip

    lib = LibraryConfig(min_duration=2.0, max_duration=2.0)
    names = [("stand_idle", False), ("walk_forward", False), ("jump_up", True)]
    motions = [
        generate_clip(n, np.random.default_rng(k), lib, defective=d).solved.features for k, (n, d) in enumerate(names)
    ]
    expected = simulate_tracking(str(POLICY), motions, config=TrackConfig(device="cpu"))
    fell, reward = policy_tracker(str(POLICY), "cpu", batch=2)(motions)
    assert fell.tolist() == [r.fell for r in expected] and not fell[0]  # the robot stands
    # Other batch sizes round the float32 simulation (and the policy's matrix products) differently: 1e-6 relative on
    # the motions the robot stands through, 2e-4 on the defective jump it falls on (rounding grows along a fall).
    want = np.array([r.mean_reward for r in expected])
    stands = ~fell
    np.testing.assert_allclose(reward[stands], want[stands], rtol=1e-5)
    np.testing.assert_allclose(reward[~stands], want[~stands], rtol=2e-3)
