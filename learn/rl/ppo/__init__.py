"""PPO for the tracking controller (DESIGN.md stage 1), in rsl_rl's shape.

``env_api.VecEnv`` (what the runner drives) -> ``runner.OnPolicyRunner`` (rollouts, logs,
checkpoints, exact resume) -> ``algorithm.PPO`` (``act``, ``process_env_step``,
``compute_returns``, ``update``) -> ``storage.RolloutStorage`` (transitions, GAE) and
``networks.ActorCritic`` (Gaussian actor, critic, observation normaliser).
Nothing here knows about the robot: the code is environment-agnostic torch.
"""

from robotmdm.learn.rl.ppo.algorithm import PPO, PPOConfig
from robotmdm.learn.rl.ppo.env_api import VecEnv
from robotmdm.learn.rl.ppo.networks import MLP, ActorCritic, EmpiricalNormalizer, PolicyConfig
from robotmdm.learn.rl.ppo.runner import OnPolicyRunner, RunnerConfig, latest_checkpoint, load_policy
from robotmdm.learn.rl.ppo.storage import RolloutStorage, compute_gae

__all__ = [
    "MLP",
    "PPO",
    "ActorCritic",
    "EmpiricalNormalizer",
    "OnPolicyRunner",
    "PPOConfig",
    "PolicyConfig",
    "RolloutStorage",
    "RunnerConfig",
    "VecEnv",
    "compute_gae",
    "latest_checkpoint",
    "load_policy",
]
