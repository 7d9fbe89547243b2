"""Pipeline stage ``table3``: Table 3 on generated motions (learn.rl.track.evaluate_tracking) and their Realism (Fig.
3) -> eval/table3.json, eval/realism.json; one part file per model so that a cut-short call resumes."""

from __future__ import annotations

import dataclasses
import json
import time

from robotmdm.learn.app.pipeline.config import PipelineConfig
from robotmdm.learn.app.pipeline.rundir import RunDir, StageOutcome, capped_seconds, fmt, refreshed_robotmdm
from robotmdm.robot.errors import InputError
from robotmdm.robot.fileio import atomic_write_json, sha256_file


def run(cfg: PipelineConfig, run: RunDir, minutes: float | None) -> StageOutcome:
    import numpy as np

    from robotmdm.kernels.tracking import ERROR_TERMS
    from robotmdm.learn.diffusion.generate import generate_for_prompts
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions
    from robotmdm.learn.rl.track import evaluate_tracking
    from robotmdm.robot.dataset import load_dataset

    e = cfg.evaluation
    run.eval_dir.mkdir(parents=True, exist_ok=True)
    # Table 3 and Fig. 3: motions generated from test captions (cycled), tracked in simulation.
    test = load_dataset(run.dataset).split("test")
    captions = [c.captions[0] for c in test if c.captions]
    if not captions:
        raise InputError(f"{run.dataset}: the test split has no captions")
    prompts = [captions[k % len(captions)] for k in range(e.motions_per_model)]
    critic = load_critic(run.critic, e.device)
    rows, sets, causes = {}, {}, {}
    seconds = e.seconds
    refreshed = refreshed_robotmdm(cfg, run)
    models = [("MDM", run.mdm), ("RobotMDM", run.robotmdm)] + ([("RobotMDM+refresh", refreshed)] if refreshed else [])
    timings = {}
    for name, ckpt in models:
        # One part file per model: a call cut short keeps the models it finished (a rerun skips them).
        part = run.eval_dir / "table3_parts" / f"{name.replace('+', '_')}.json"
        digest = sha256_file(ckpt)
        if part.is_file():
            done = json.loads(part.read_text())
            if done.get("checkpoint_sha256") == digest and done.get("motions") == e.motions_per_model:
                rows[name], causes[name], sets[name] = done["row"], done["causes"], done["realism"]
                seconds, timings[name] = done["seconds"], done["timing_s"]
                continue
        seconds = capped_seconds(ckpt, e.seconds)
        t0 = time.monotonic()
        motions = generate_for_prompts(ckpt, prompts, seconds, cfg.seed, **e.sampling(run.texts))
        feats = [m.features for m in motions]
        r = realism_of_motions(critic, feats, e.batch_size)
        sets[name] = [float(v) for v in r if np.isfinite(v)]
        t1 = time.monotonic()
        track = dataclasses.replace(e.tracking, seed=cfg.seed)
        res = evaluate_tracking(run.policy, feats, motions[0].fps, track)
        rows[name] = {k: res[k] for k in (*ERROR_TERMS, "fall_rate")}
        causes[name] = res["fall_rate_by_cause"]
        timings[name] = {"generate_and_realism": t1 - t0, "track": time.monotonic() - t1}
        print(
            f"table3: {name}: {len(feats)} motions generated and scored in {t1 - t0:.1f} s, "
            f"tracked in {timings[name]['track']:.1f} s, falls {rows[name]['fall_rate']['mean']:.4f}",
            flush=True,
        )
        atomic_write_json(
            part,
            {"checkpoint_sha256": digest, "motions": e.motions_per_model, "seconds": seconds, "row": rows[name],
             "causes": causes[name], "realism": sets[name], "timing_s": timings[name]},
        )  # fmt: skip
    note = (
        f"{e.motions_per_model} generated motions of {seconds:g} s per model from test captions, "
        f"{e.tracking.episodes} episodes of {e.tracking.episode_seconds:g} s"
        + (", randomised" if e.tracking.randomize else "")
    )
    table3 = atomic_write_json(
        run.eval_dir / "table3.json",
        {"rows": rows, "fall_rate_by_cause": causes, "note": note, "policy": str(run.policy), "timing_s": timings},
    )
    realism = atomic_write_json(run.eval_dir / "realism.json", {"sets": sets})
    names = [n for n, _ in models]
    metric = (
        f"Realism {' / '.join(names)} {' / '.join(fmt(np.mean(sets[n])) for n in names)}; "
        f"falls {' / '.join(fmt(rows[n]['fall_rate']['mean'], 2) for n in names)}"
    )
    return StageOutcome({"table3": table3, "realism": realism}, metric)
