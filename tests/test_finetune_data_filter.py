"""finetune --data-filter: L_MDM on the clips without a defect label, or on those the critic rates highest."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import cli
from robotmdm.learn.checkpoint import read_card
from robotmdm.learn.diffusion.finetune import filter_training_clips, finetune
from robotmdm.learn.diffusion.generate import sample_motions
from robotmdm.learn.diffusion.text_encoder import EmbeddingCache
from robotmdm.learn.diffusion.train_mdm import clips_from_dataset, load_mdm
from robotmdm.learn.rl.critic import load_critic, realism_per_motion
from robotmdm.robot.errors import InputError
from tests.test_finetune import CAPTIONS, TINY, ft_config, tiny_setup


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
    # Unlabelled data: 'clean' keeps everything and says so on stderr.
    plain = write_dataset(tmp_path / "plain", [dataclasses.replace(r, meta={}) for r in rows], {"name": "tiny"})
    args[args.index(str(data))] = str(plain)
    assert cli.main(args + ["--data-filter", "clean", "--no-resume"]) == 0
    assert "no clip carries a defect label; all 8 kept" in capsys.readouterr().err
