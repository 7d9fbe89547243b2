"""Fingerprint of a tiny fixed-seed PPO run on the tracking env: compare two checkouts bit for bit.

Prints the SHA-256 (first 16 hex digits) of the trained parameters and of the last observation,
then every metric of the last iteration. Run it under each tree and diff the outputs, e.g.

    PYTHONPATH=/tmp/a:/work/main python bench/ppo_fingerprint.py > before.txt   # /tmp/a/robotmdm -> main
    PYTHONPATH=.pkg:. python bench/ppo_fingerprint.py > after.txt
    diff before.txt after.txt

CPU only (the CPU path is deterministic); 16 worlds, 3 iterations of 8 steps, small networks.
"""

from __future__ import annotations

import hashlib
import tempfile

import numpy as np

from robotmdm.robot.errors import run_reporting_user_errors


def main() -> int:
    import torch

    from robotmdm.kernels.tracking import PROPRIO_DIM, TrackingConfig
    from robotmdm.learn.rl.ppo.algorithm import PPOConfig
    from robotmdm.learn.rl.ppo.networks import PolicyConfig
    from robotmdm.learn.rl.ppo.runner import OnPolicyRunner, RunnerConfig
    from robotmdm.learn.rl.tracking_env import make_tracking_env
    from robotmdm.robot.library import FAMILIES, generate_clip

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    clips = [generate_clip(f, rng).solved.features for f in sorted(FAMILIES)[:4]]
    env = make_tracking_env(clips, 30.0, TrackingConfig(max_episode_steps=20), 16, "cpu", True, 0)
    with tempfile.TemporaryDirectory() as d:
        cfg = RunnerConfig(
            seed=0, num_steps_per_env=8, max_iterations=3, log_dir=d, progress=False, tensorboard=False,
            save_interval=0, ppo=PPOConfig(num_mini_batches=2, num_learning_epochs=2),
            policy=PolicyConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), motion_encoder_start=PROPRIO_DIM,
                                motion_encoder_hidden=(32,), motion_latent_dim=16),
        )  # fmt: skip
        runner = OnPolicyRunner(env, cfg)
        summary = runner.learn()
    h = hashlib.sha256()
    for v in runner.actor_critic.state_dict().values():
        h.update(v.detach().cpu().numpy().tobytes())
    print("params", h.hexdigest()[:16])
    print("obs", hashlib.sha256(runner.obs.numpy().tobytes()).hexdigest()[:16])
    for k, v in sorted(summary["metrics"].items()):
        if k not in ("steps_per_s", "wall_time_s"):
            print(f"{k} {v!r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_reporting_user_errors(main, "ppo_fingerprint"))
