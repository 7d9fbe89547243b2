"""The tracking controller and its critic (DESIGN.md stages 1 and 2).

* ``ppo/``: PPO in rsl_rl's shape (runner, algorithm, storage, networks), environment-agnostic;
* ``tracking_env``: the tracking task of ``kernels.tracking`` as a batched torch VecEnv;
* ``train_policy``: the ``train-policy`` and ``train-critic`` entry points;
* ``track``: one motion or a set tracked by the frozen policy, and the Table 3 protocol;
* ``critic``: the motion critic v(m) of Alg. 1, Realism, and its validation (Spearman, AUC).

Imports: robot, kernels and the shared ``learn`` modules only (checkpoint, distributed, training).
"""
