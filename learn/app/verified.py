"""Physics-verified generation (issue #16 scope 5): best-of-N sampling ranked by the critic, and with
``verify`` the simulator as the judge.

For every request (a prompt, or with :func:`generate_composed_verified` a timeline or a constrained prompt):

1. sample N candidate motions with the real sampler (:func:`robotmdm.learn.diffusion.generate.generate`,
   or for timelines and constraints :func:`robotmdm.learn.diffusion.timeline.generate_composed`; unchanged:
   classifier-free guidance, all diffusion steps unless told otherwise);
2. rank them by the critic's pessimistic Realism, (1 / n_w) sum_t [mean_e v_e(m_t) - kappa std_e v_e(m_t)]
   (:func:`robotmdm.learn.rl.critic.realism_of_motions`; for a single critic simply its Realism);
3. without ``verify``: return the top-ranked one;
   with ``verify``: track the top k of every request with the frozen policy in our simulator, all
   requests' candidates in one batch of worlds (:func:`robotmdm.learn.rl.track.simulate_tracking`),
   and return the best-ranked candidate that did not fall, with its certificate. When all k fell,
   the one that stood longest is returned, its certificate names the failure, and the result's
   ``failures`` holds one line for the caller to print.

The certificate (``meta["certificate"]``, so it travels into the .npz, USD and CSV exports): fell,
fall time and cause, the five Table 3 tracking errors, the mean reward, the lowest point of any
non-foot shape over the simulated rollout [m], and the frame rates of joint-limit violations and
self-collisions of the generated motion and of the simulated one (kernels/motion_checks.py).

Steps 2-3 are :func:`select_candidates`, shared by both samplers (and by ``bench/timeline.py --track-candidates``).
With ``rounds`` R > 1 (``generate --verify-rounds R``, :func:`select_in_rounds`), a request none of whose tracked
candidates stood is sampled again, N fresh candidates at a time, up to R rounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import Motion

if TYPE_CHECKING:
    from robotmdm.learn.diffusion.timeline import ComposeConfig


@dataclass
class SelectConfig:
    """How one of N candidates per request is chosen: the critic's ranking and, with ``verify``, the simulator
    (:func:`select_candidates`)."""

    candidates: int = 16
    """N: motions sampled per request (a prompt or a timeline)."""
    verify: bool = False
    """Track the best ``top_k`` candidates of every request in the simulator and keep one that did not fall."""
    top_k: int = 4
    """Candidates per request tracked with ``verify`` (the critic's best k)."""
    critic: str | None = None
    """Critic checkpoint that ranks the candidates (None: the shipped checkpoints/critic.pt)."""
    kappa: float | None = None
    """Pessimism of an ensemble critic's ranking value (None: the critic's own kappa)."""
    policy: str | None = None
    """Tracking policy of ``verify`` (None: the shipped checkpoints/policy.pt)."""
    device: str = "cpu"
    """Torch device of sampling and ranking."""
    sim_device: str | None = None
    """Warp device of the verification rollouts (None: CUDA where present)."""
    randomize: bool = False
    """Verify on the domain-randomised robot with pushes (off: the nominal robot)."""
    draws: int = 1
    """Randomised robots each tracked candidate must stand on (``randomize`` only): the candidate is tracked in
    ``draws`` worlds, each with its own masses, frictions, actuators and pushes, and its certificate is the worst
    draw's (the first to fall, else the lowest mean reward), with the count that stood."""
    seed: int = 0
    """Seed of the simulator's streams (and, in :class:`VerifiedGenerateConfig`, of the sampling noise)."""
    rounds: int = 1
    """With ``verify``: sampling rounds per request at most (:func:`select_in_rounds`). A request none of whose
    tracked candidates stood gets ``candidates`` fresh ones (new sampling noise) in the next round; the first
    round's pick that passes is returned, else the one that stood longest over all rounds."""


ROUND_SEED_STRIDE = 1000
"""Round k samples with seed + k * ROUND_SEED_STRIDE (fresh noise, reproducible)."""


@dataclass(kw_only=True)
class VerifiedGenerateConfig(SelectConfig):
    """``robotmdm generate --candidates N [--verify]`` (single prompts; timelines and constraints:
    :func:`generate_composed_verified`)."""

    checkpoint: str
    """MDM / RobotMDM checkpoint that samples the candidates."""
    prompts: list[str] = field(default_factory=list)
    """Text prompts; one motion is returned per prompt."""
    seconds: float = 10.0
    """Length of every motion [s]."""
    guidance: float = 2.5
    """Classifier-free guidance scale."""
    guidance_interval: tuple[float, float] | None = None
    """Noise fractions (lo, hi] where the guidance applies (generate's ``guidance_interval``; None: every step)."""
    steps: int | None = None
    """Sampling steps (None: all diffusion steps)."""
    sampler: str | None = None
    """'ddpm' or 'ddim' (None: the model's)."""
    text_cache: str | None = None
    """Embedding cache (None: the one beside the checkpoint)."""
    use_ema: bool = True
    """Sample with the EMA weights."""
    allow_encoder: bool = True
    """Load the sentence encoder for prompts missing from the cache."""
    plant_feet: bool = False
    """Re-derive each candidate's root path from its planted feet before ranking (robot/plant_feet.py)."""
    project_limits: bool | None = None
    """Project each candidate onto the robot's joint limits before ranking (generate's ``project_limits``; None: the
    model card's recommendation, else off)."""
    bf16: bool = False
    """Sample under bfloat16 autocast (generate's ``bf16``)."""


@dataclass
class VerifiedResult:
    """What :func:`select_candidates` (and so :func:`generate_verified`, :func:`generate_composed_verified`) returns."""

    motions: list[Motion]
    """One motion per request, its ``meta['selection']`` (and with verify ``meta['certificate']``) filled in."""
    failures: list[str]
    """One line per request none of whose tracked candidates stayed up."""
    timings_s: dict[str, float]
    """Wall time of sampling, ranking and verification [s]."""
    picks: list[int] = field(default_factory=list)
    """Per request, the index of the returned motion in the candidate list (request-major)."""


def certificates(
    motions: list[np.ndarray],
    fps: float,
    policy: str,
    *,
    device: str | None = None,
    randomize: bool = False,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Track every (n_i, 47) motion in its own world and certify it (see the module docstring)."""
    from robotmdm.kernels.motion_checks import check_motions
    from robotmdm.learn.rl.track import TrackConfig, simulate_tracking
    from robotmdm.robot.description import load_robot

    robot = load_robot()
    results = simulate_tracking(policy, motions, fps, TrackConfig(device=device, randomize=randomize, seed=seed))
    ref = check_motions(robot, motions, fps)["per_clip"]
    sims = check_motions(robot, [r.features for r in results], fps)
    low = sims["nonfoot_lowest_point"]
    starts, lengths = sims["clip_start"], sims["clip_length"]
    out = []
    for i, r in enumerate(results):
        out.append(
            {
                "fell": r.fell,
                "fall_time_s": r.fall_time_s,
                "failure": (
                    f"fell at {r.fall_time_s:.2f} s ({', '.join(r.fall_causes) or 'termination'})" if r.fell else None
                ),  # fmt: skip
                "tracking_errors": dict(r.errors),
                "mean_reward": r.mean_reward,
                "nonfoot_clearance_m": float(low[starts[i] : starts[i] + lengths[i]].min()),
                "joint_limit_frame_rate": float(ref["frac_joint_limit"][i]),
                "self_collision_frame_rate": float(ref["frac_self_collision"][i]),
                "simulated_joint_limit_frame_rate": float(sims["per_clip"]["frac_joint_limit"][i]),
                "simulated_self_collision_frame_rate": float(sims["per_clip"]["frac_self_collision"][i]),
                "simulated_seconds": float((lengths[i] - 1) / fps),
                "policy": str(policy),
                "randomized_robot": bool(randomize),
            }
        )
    return out


def select_verified(ranked: list[int], certs: dict[int, dict]) -> tuple[int, bool]:
    """The first of ``ranked`` (best first) whose certificate did not fall, and True; when all fell,
    the one that stood longest (ties: the ranking's order), and False."""
    ok = [i for i in ranked if not certs[i]["fell"]]
    if ok:
        return ok[0], True
    # None stood: the one that stood on the most robots (several draws), then the longest.
    return max(ranked, key=lambda i: (certs[i].get("stood_draws", 0), certs[i]["fall_time_s"] or 0.0)), False


def worst_draw(draws: list[dict[str, Any]]) -> dict[str, Any]:
    """One certificate from a candidate's draws (one per randomised robot): the worst one (the earliest fall,
    else the lowest mean reward), with ``draws`` and ``stood_draws`` (how many of them did not fall)."""
    fell = [c for c in draws if c["fell"]]
    if len(draws) == 1:
        worst = draws[0]
    else:
        worst = min(fell, key=lambda c: c["fall_time_s"]) if fell else min(draws, key=lambda c: c["mean_reward"])
    return {**worst, "draws": len(draws), "stood_draws": len(draws) - len(fell)}


def check_select(config: SelectConfig) -> tuple[str, str]:
    """InputError for bad counts or missing checkpoints; returns the critic's and the policy's paths."""
    from robotmdm.learn.checkpoint import shipped

    cfg = config
    if cfg.candidates < 1:
        raise InputError(f"--candidates: must be >= 1, got {cfg.candidates}")
    if cfg.draws < 1:
        raise InputError(f"--verify-draws: must be >= 1, got {cfg.draws}")
    if cfg.draws > 1 and not (cfg.verify and cfg.randomize):
        raise InputError("--verify-draws: several robots need --verify --randomize (the nominal robot is one robot)")
    if cfg.verify and cfg.top_k < 1:
        raise InputError(f"--verify-top: must be >= 1, got {cfg.top_k}")
    if cfg.rounds < 1:
        raise InputError(f"--verify-rounds: must be >= 1, got {cfg.rounds}")
    if cfg.rounds > 1 and not cfg.verify:
        raise InputError("--verify-rounds: further rounds re-sample what failed verification; they need --verify")
    critic_path = cfg.critic or shipped("critic.pt")
    policy_path = cfg.policy or shipped("policy.pt")
    for p, flag in ((critic_path, "--critic"), (policy_path if cfg.verify else None, "--policy")):
        if p is not None and not Path(p).exists():
            raise InputError(f"{flag} {p}: no such checkpoint")
    return str(critic_path), str(policy_path)


def select_candidates(
    motions: list[Motion], labels: list[str], config: SelectConfig, sample_s: float = 0.0
) -> VerifiedResult:
    """One motion per request from ``config.candidates`` candidates each (module docstring, steps 2-3).

    ``motions``: len(labels) * N candidates, request-major (request r's are ``motions[r * N : (r + 1) * N]``);
    ``labels``: one name per request for the failure lines (a quoted prompt, a timeline); ``sample_s``: the
    sampling's wall time [s], reported in the timings. The chosen motions' meta gets ``selection`` (and with
    ``verify`` ``certificate``); all requests' tracked candidates run in one batch of worlds.
    """
    from robotmdm.learn.rl.critic import load_critic, realism_of_motions

    cfg = config
    critic_path, policy_path = check_select(cfg)
    n, n_req = cfg.candidates, len(labels)
    if len(motions) != n * n_req:
        raise ValueError(f"select_candidates: {len(motions)} motions for {n_req} requests of {n} candidates")
    t1 = time.perf_counter()
    critic = load_critic(critic_path, cfg.device)
    if cfg.kappa is not None:
        critic.kappa = float(cfg.kappa)
    feats = [m.features for m in motions]
    mean_r = realism_of_motions(critic, feats)
    pess_r = realism_of_motions(critic, feats, pessimistic=True)
    # Rank each request's candidates best first (NaN last; ties keep the sampling order).
    order = [r * n + np.argsort(-np.nan_to_num(pess_r[r * n : (r + 1) * n], nan=-np.inf), kind="stable")
             for r in range(n_req)]  # fmt: skip
    t2 = time.perf_counter()
    certs: dict[int, dict] = {}
    if cfg.verify:
        tracked = [int(i) for o in order for i in o[: cfg.top_k]]
        # Draw d of every tracked candidate runs in world d * len(tracked) + j: its own randomised robot.
        runs = certificates([feats[i] for _ in range(cfg.draws) for i in tracked], motions[0].fps, policy_path,
                            device=cfg.sim_device, randomize=cfg.randomize, seed=cfg.seed)  # fmt: skip
        for j, i in enumerate(tracked):
            certs[i] = worst_draw(runs[j :: len(tracked)])
    t3 = time.perf_counter()
    chosen, failures, picks = [], [], []
    for r, o in enumerate(order):
        pick, passed = int(o[0]), None
        if cfg.verify:
            tried = [int(i) for i in o[: cfg.top_k]]
            pick, passed = select_verified(tried, certs)
            if not passed:
                failures.append(
                    f"generate --verify: none of the {len(tried)} tracked candidates for {labels[r]} "
                    f"stayed up; returning the one that stood longest ({certs[pick]['failure']})"
                )
        m = motions[pick]
        m.meta["selection"] = {
            "candidates": n,
            "rank_by": "critic pessimistic realism (mean - kappa std over the ensemble)",
            "critic": str(critic_path),
            "kappa": critic.kappa,
            "members": critic.num_members,
            "critic_rank": int(np.flatnonzero(o == pick)[0]),
            "realism": float(mean_r[pick]),
            "realism_pessimistic": float(pess_r[pick]),
            "candidate_realism_pessimistic": [float(pess_r[i]) for i in o],
        }
        if cfg.verify:
            m.meta["selection"]["verified"] = len(o[: cfg.top_k])
            m.meta["certificate"] = {**certs[pick], "passed": passed}
        chosen.append(m)
        picks.append(pick)
    timings = {"sample_s": sample_s, "rank_s": t2 - t1, "verify_s": t3 - t2, "total_s": sample_s + t3 - t1}
    return VerifiedResult(chosen, failures, timings, picks)


def select_in_rounds(sample, labels: list[str], config: SelectConfig) -> VerifiedResult:
    """:func:`select_candidates` in up to ``config.rounds`` rounds. ``sample(requests, k)`` returns round k's
    candidates: ``config.candidates`` motions for each listed request (indices into ``labels``), request-major,
    with fresh sampling noise per round. Round k + 1 samples again only for the requests whose pick failed
    verification in round k. A request keeps the first pick that passes, else the one that stood longest over
    all its rounds (:func:`select_verified`'s rule). The motions' ``meta['selection']`` gets ``round`` (which
    round's candidate it is) and ``rounds`` (how many the request used); ``picks`` index the candidates of all
    rounds in the order they were sampled. ``rounds`` = 1 is :func:`select_candidates` on ``sample(all, 0)``."""
    cfg = config
    t0 = time.perf_counter()
    first = sample(list(range(len(labels))), 0)
    res = select_candidates(first, labels, cfg, sample_s=time.perf_counter() - t0)
    chosen, picks, timings = list(res.motions), list(res.picks), dict(res.timings_s)
    used = [1] * len(labels)
    for m in chosen:
        m.meta["selection"]["round"] = 1
    failed = [r for r, m in enumerate(chosen) if cfg.verify and not m.meta["certificate"]["passed"]]
    offset, k = len(first), 1
    while failed and k < cfg.rounds:
        t0 = time.perf_counter()
        fresh = sample(failed, k)
        again = select_candidates(fresh, [labels[r] for r in failed], cfg, sample_s=time.perf_counter() - t0)
        for key, v in again.timings_s.items():
            timings[key] = timings.get(key, 0.0) + v
        still = []
        for j, r in enumerate(failed):
            m = again.motions[j]
            m.meta["selection"]["round"] = k + 1
            used[r] = k + 1
            best, _ = select_verified([0, 1], {0: chosen[r].meta["certificate"], 1: m.meta["certificate"]})
            if best == 1:  # it passed (the old one had not), or stood longer
                chosen[r], picks[r] = m, offset + again.picks[j]
            if not m.meta["certificate"]["passed"]:
                still.append(r)
        offset += len(fresh)
        failed, k = still, k + 1
    failures = list(res.failures) if cfg.rounds == 1 else [
        f"generate --verify: none of the {min(cfg.top_k, cfg.candidates) * used[r]} tracked candidates for "
        f"{labels[r]} ({used[r]} round{'s' if used[r] > 1 else ''} of {cfg.candidates}) stayed up; returning the "
        f"one that stood longest ({chosen[r].meta['certificate']['failure']})"
        for r in failed
    ]  # fmt: skip
    for r, m in enumerate(chosen):
        m.meta["selection"]["rounds"] = used[r]
    return VerifiedResult(chosen, failures, timings, picks)


def generate_verified(config: VerifiedGenerateConfig) -> VerifiedResult:
    """Best-of-N generation ranked by the critic, optionally verified in simulation (module docstring)."""
    from robotmdm.learn.diffusion.generate import generate

    cfg = config
    check_select(cfg)

    def sample(requests: list[int], k: int) -> list[Motion]:
        return generate(
            cfg.checkpoint, [cfg.prompts[r] for r in requests], seconds=cfg.seconds, samples=cfg.candidates,
            seed=cfg.seed + k * ROUND_SEED_STRIDE, guidance=cfg.guidance, device=cfg.device,
            text_cache=cfg.text_cache, steps=cfg.steps, sampler=cfg.sampler, use_ema=cfg.use_ema,
            allow_encoder=cfg.allow_encoder, plant_feet=cfg.plant_feet, guidance_interval=cfg.guidance_interval,
            project_limits=cfg.project_limits, bf16=cfg.bf16,
        )  # fmt: skip

    return select_in_rounds(sample, [repr(p) for p in cfg.prompts], cfg)


def generate_composed_verified(compose: ComposeConfig, select: SelectConfig) -> VerifiedResult:
    """:func:`generate_verified` for a timeline and/or constraints: the candidates are
    :func:`robotmdm.learn.diffusion.timeline.generate_composed` with ``samples`` = ``select.candidates``
    (its output is request-major: the timeline's N samples, or N per prompt), then :func:`select_candidates`."""
    from dataclasses import replace

    from robotmdm.learn.diffusion.timeline import generate_composed

    check_select(select)

    def sample(requests: list[int], k: int) -> list[Motion]:
        cfg = replace(compose, samples=select.candidates, seed=compose.seed + k * ROUND_SEED_STRIDE)
        if compose.timeline is None:
            cfg = replace(cfg, prompts=[compose.prompts[r] for r in requests])
        return generate_composed(cfg)

    if compose.timeline is not None:
        labels = [f"the timeline {compose.timeline!r}"]
    else:
        labels = [repr(p) for p in compose.prompts]
    return select_in_rounds(sample, labels, select)


def write_verified(res: VerifiedResult, out: str | Path) -> list[Path]:
    """The motions of ``res`` (``NNN_<prompt>_<sample>.npz``, the selection and certificate in their meta) and
    ``out/verification.json`` (the same records, one per request), atomically."""
    from robotmdm.learn.diffusion.generate import save_motions
    from robotmdm.robot.fileio import atomic_write_json

    paths = save_motions(res.motions, out)
    records = [
        {"file": p.name, "prompt": m.meta.get("prompt"), "timeline": m.meta.get("timeline"),
         "selection": m.meta["selection"], "certificate": m.meta.get("certificate")}
        for p, m in zip(paths, res.motions, strict=True)
    ]  # fmt: skip
    atomic_write_json(Path(out) / "verification.json", {"motions": records, "failures": res.failures,
                                                        "timings_s": res.timings_s})  # fmt: skip
    return paths


def generate_verified_to_folder(config: VerifiedGenerateConfig, out: str | Path) -> tuple[list[Path], VerifiedResult]:
    """:func:`generate_verified`, then :func:`write_verified`."""
    res = generate_verified(config)
    return write_verified(res, out), res
