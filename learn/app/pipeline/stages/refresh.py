"""Pipeline stage ``refresh``: critic refresh rounds beyond the paper (config.RefreshStageConfig) -> refresh/round*/,
critic_refreshed.pt, robotmdm_refreshed.pt (+ .texts.npz)."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import (
    RunDir,
    StageOutcome,
    capped_seconds,
    copy_checkpoint,
    copy_file,
    fmt,
    rel,
    steps_outcome,
    verify_checkpoint_file,
)
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_json


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    """Critic refresh rounds (:class:`RefreshStageConfig`). Each sub-step is resumable: a round's
    motions are done when ``motions.json`` lists them, its critic when ``critic.pt`` exists, its
    fine-tune when ``round.json`` exists; a budget stop inside a sub-step leaves the stage partial."""
    import numpy as np

    from robotmdm.learn.diffusion.finetune import finetune
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.learn.rl.ppo.runner import latest_checkpoint
    from robotmdm.learn.rl.train_policy import train_motion_critic
    from robotmdm.robot.dataset import load_dataset

    r = cfg.refresh
    if r.rounds < 0 or r.motions_per_model < 1:
        raise InputError(
            f"refresh: rounds must be >= 0 and motions_per_model >= 1, got {r.rounds}, {r.motions_per_model}"
        )
    if r.rounds == 0:
        return StageOutcome({}, "off (rounds = 0)")
    total_own = cfg.stage_minutes("refresh")
    scale = None if minutes is None or total_own is None or minutes >= total_own else minutes / total_own
    t0 = time.monotonic()

    def left(own_min: float | None) -> float | None:
        """This sub-step's budget: its own (scaled to fit the call), never past the stage's budget."""
        budget = own_min if scale is None or own_min is None else own_min * scale
        if minutes is None:
            return budget
        rest = max(minutes - (time.monotonic() - t0) / 60.0, 1e-3)
        return rest if budget is None else min(budget, rest)

    captions = [c.captions[0] for c in load_dataset(run.dataset).split("train") if c.captions]
    if not captions:
        raise InputError(f"{run.dataset}: the train split has no captions")
    loop = bool(r.in_the_loop)
    generator, critic = (run.mdm if loop else run.robotmdm), run.critic
    metric = ""
    loop_log: list[dict] = []
    for k in range(1, r.rounds + 1):
        rdir = run.refresh_round(k)
        done = rdir / "round.json"
        if done.is_file():
            generator, critic = rdir / "robotmdm.pt", rdir / "critic.pt"
            record = json.loads(done.read_text())
            metric = record.get("metric", "")
            if "loop" in record:
                loop_log.append(record["loop"])
            continue
        # 1. Motions from train captions (a seeded draw per round), MDM's and the current RobotMDM's.
        listing = rdir / "motions.json"
        if not listing.is_file():
            rng = np.random.default_rng(cfg.seed + k)
            prompts = [captions[i] for i in rng.integers(len(captions), size=r.motions_per_model)]
            e = cfg.evaluation
            files = []
            sources = (("generator", generator),) if loop else (("mdm", run.mdm), ("robotmdm", generator))
            new = []
            for name, ckpt in sources:
                seconds = capped_seconds(ckpt, r.seconds)
                for j, m in enumerate(
                    generate_for_prompts(ckpt, prompts, seconds, cfg.seed + k, **e.sampling(run.texts))
                ):
                    files.append(m.save(rdir / "motions" / f"r{k:02d}_{name}_{j:05d}.npz").name)
                    new.append(m.features)
                    fps = m.fps
            record = {"round": k, "files": files, "generator": rel(run, generator)}
            if loop:
                record["loop"] = loop_round_stats(new, fps, run, critic, cfg.seed + k)
                # The critic learns on every round's motions so far: the previous rounds' join this folder.
                if k > 1:
                    prev = run.refresh_round(k - 1) / "motions"
                    for f in sorted(prev.glob("*.npz")):
                        copy_file(f, rdir / "motions" / f.name)
                        record["files"].append(f.name)
            atomic_write_json(listing, record)
        # 2. The critic, warm-started, on rollouts of the clips plus those motions.
        critic_out = rdir / "critic.pt"
        if not critic_out.is_file():
            for p in sorted((rdir / "critic").glob("critic_*.pt")):
                verify_checkpoint_file(p)
            c = dataclasses.replace(
                cfg.critic, policy=str(run.policy), dataset=str(run.dataset), out=str(rdir / "critic"),
                seed=cfg.seed + k, minutes=left(r.critic_minutes), resume=True, init=str(critic),
                extra_motions=[str(rdir / "motions")], max_iterations=r.critic_iterations,
            )  # fmt: skip
            res = train_motion_critic(c)
            val = res.get("validation") or {}
            metric = f"round {k}: critic spearman {fmt(val.get('spearman'))}"
            if res["stopped_by"] == "budget" and res["iterations"] < c.max_iterations and not cfg.finish_on_budget:
                where = f"round {k} critic iteration {res['iterations']}/{c.max_iterations}"
                return StageOutcome({}, metric, True, where)
            last = latest_checkpoint(rdir / "critic", prefix="critic_")
            assert last is not None
            copy_checkpoint(last, critic_out)
        # 3. Eq. 7 again, from the pre-trained MDM, against the refreshed critic.
        # In the loop the fine-tune continues from the current generator; else from the pre-trained MDM.
        f = dataclasses.replace(
            cfg.finetune, mdm=str(generator if loop else run.mdm), critic=str(critic_out), dataset=str(run.dataset),
            out=str(rdir / "robotmdm.pt"), text_cache=str(run.texts), allow_encoder=False, seed=cfg.seed + k,
            minutes=left(r.finetune_minutes), max_steps=r.finetune_steps, resume=True,
        )  # fmt: skip
        if Path(f.out).is_file():
            verify_checkpoint_file(Path(f.out))
        res = finetune(f)
        m = res["metrics"]
        metric = f"round {k}: L_MDM {fmt(m.get('l_mdm'))}, realism {fmt(m.get('realism'))}, {res['steps']} steps"
        outcome = steps_outcome(cfg, res, f.max_steps, Path(f.out), {}, metric)
        if outcome.partial:
            return outcome
        record = {"round": k, "metric": metric, "steps": res["steps"]}
        if loop:
            stats = json.loads(listing.read_text())["loop"]
            stats.update({"round": k, "l_mdm": m.get("l_mdm"), "finetune_realism": m.get("realism")})
            record["loop"] = stats
            loop_log.append(stats)
            atomic_write_json(run.root / "refresh" / "loop.json", {"rounds": loop_log})
        atomic_write_json(done, record)
        generator, critic = Path(f.out), critic_out
    outputs = {
        "robotmdm_refreshed": copy_checkpoint(generator, run.robotmdm_refreshed),
        "critic_refreshed": copy_checkpoint(critic, run.critic_refreshed),
        "texts": copy_file(run.texts, run.root / "robotmdm_refreshed.pt.texts.npz"),
    }
    if loop and loop_log:
        last = loop_log[-1]
        metric += f"; in the loop: falls {fmt(last['fall_rate'], 2)}, critic AUC {fmt(last['critic_auc_fell'])}"
    return StageOutcome(outputs, metric)


def loop_round_stats(motions: list, fps: float, run: RunDir, critic, seed: int) -> dict:
    """A round's new motions tracked once in the randomised simulator: fall rate, the steering critic's
    AUC of ranking the fallen below the others (None when all or none fell) and their mean Realism."""
    import numpy as np

    from robotmdm.learn.rl.critic import load_critic, ranking_auc, realism_of_motions
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking

    res = simulate_tracking(str(run.policy), motions, fps, TrackConfig(randomize=True, seed=seed))
    fell = np.array([x.fell for x in res])
    scores = realism_of_motions(load_critic(critic), motions, pessimistic=True)
    auc = float(ranking_auc(scores, fell)) if 0 < fell.sum() < len(fell) else None
    return {"motions": len(motions), "fall_rate": float(fell.mean()), "critic_auc_fell": auc,
            "realism": float(np.nanmean(scores))}  # fmt: skip
