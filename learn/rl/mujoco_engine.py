"""Sim-to-sim: the tracking task of kernels/tracking.py on MuJoCo C instead of our Warp simulator.

:class:`MujocoTrackingEnv` has the face of :class:`~robotmdm.learn.rl.tracking_env.TrackingEnv`
that :mod:`robotmdm.learn.rl.track` drives (``reset``, ``step``, ``task.start_clips``,
``task.views``, ``rollout.views``), so ``track`` and ``evaluate tracking`` run the same policy, the
same reference and the same observation on either engine. What is shared and what is MuJoCo's own:

* same: the MJCF (robot/assets/biped.xml, loaded by ``mujoco.MjModel``), its 4 ms timestep and
  implicitfast integrator, joint damping and armature, the 50 Hz policy (5 physics steps per
  action), the PD targets q_ref(t) + action_scale a, and the actuator model of kernels/actuators.py:
  MuJoCo's position servo computes tau_pd = kp (q_target - q) - kd qd (eq. 1) and clamps it to
  its force range, which is set before every physics step to +-tau_max(tau_pd, qd) of the
  torque-speed envelope (eqs. 2a-2b), so the clamp is eq. (3);
* same, re-implemented in numpy (float64) and checked against the Warp kernels by
  tests/test_mujoco_engine.py: the observation (proprioception + reference window), the reward,
  the terminations (non-foot ground contact, height and rotation error), the Table 3 error
  accumulators, reference-state initialisation and the clip switching of the task;
* MuJoCo's own: ground contact (soft constraints, pyramidal friction cone, solref 0.02 s, the
  MJCF's friction 0.8) instead of our spring-damper with anchored Coulomb friction
  (kernels/contact.py); the constraint solver. Self-collisions are off by default, as in our
  simulator (which detects but does not resolve them); ``self_collisions=True`` turns MuJoCo's on.
* not modelled here: domain randomisation, pushes and action delay (the nominal robot only).

The worlds are separate ``MjData`` stepped one after the other on the CPU; the policy runs batched
over all worlds once per policy step.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from robotmdm.kernels.tracking import ERROR_TERMS, REWARD_TERMS, ROT_WIDE_RAD, TrackingConfig
from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError
from robotmdm.robot.motion import FEATURE_DIM
from robotmdm.robot.rotations import (
    quat_conj,
    quat_from_rotvec,
    quat_from_yaw,
    quat_mul,
    quat_rotate,
    quat_to_rotvec,
    yaw_from_quat,
)


@dataclass
class MujocoEngineConfig:
    """MuJoCo C as the tracking simulator."""

    world_count: int = 1
    """Worlds (one ``MjData`` each)."""
    decimation: int = 5
    """Physics steps per policy step (5 x 4 ms -> 50 Hz, as kernels/rollout.py)."""
    seed: int = 0
    """Seed of the clip sampling at clip ends and resets."""
    self_collisions: bool = False
    """Resolve self-collisions between the robot's shapes (our simulator does not: off)."""
    torque_speed_envelope: bool = True
    """Clamp the servo torque to the torque-speed envelope of kernels/actuators.py (off: the MJCF's
    constant force range)."""
    guard_max_speed: float = 100.0
    """A world with |qvel| above this [m/s, rad/s] or a non-finite state is reset (as the NaN guard)."""
    integrator: str = "implicitfast"
    """MuJoCo integrator: implicitfast (the MJCF's, as ours), Euler, implicit or RK4 (for ablations)."""


class ReferenceTable:
    """The reference clips concatenated, and linear interpolation in them (``ref_value`` of
    kernels/tracking.py, vectorised over worlds)."""

    def __init__(self, clips: list[np.ndarray], fps: float):
        if not clips:
            raise InputError("tracking: no reference clips given")
        for i, c in enumerate(clips):
            if c.ndim != 2 or c.shape[1] != FEATURE_DIM or c.shape[0] < 2:
                raise InputError(f"tracking: clip {i} must have shape (n >= 2, {FEATURE_DIM}), got {c.shape}")
        self.length = np.array([c.shape[0] for c in clips], dtype=np.int64)
        self.start = np.concatenate([[0], np.cumsum(self.length)[:-1]]).astype(np.int64)
        # float32 values, as the Warp reference array, interpolated in float64.
        self.features = np.concatenate(clips).astype(np.float32).astype(np.float64)
        self.count, self.fps = len(clips), float(fps)

    def at(self, clip: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Features of clip ``clip[w]`` at time ``t[w]`` [s], shape (W, 47): f = t fps,
        x = (1 - a) x[i0] + a x[i1], i0 = min(floor f, n - 1), i1 = min(i0 + 1, n - 1), clamped."""
        n = self.length[clip]
        f = np.maximum(t * self.fps, 0.0)
        i0 = np.minimum(np.floor(f).astype(np.int64), n - 1)
        i1 = np.minimum(i0 + 1, n - 1)
        a = np.minimum(f - i0, 1.0)[:, None]
        s = self.start[clip]
        return (1.0 - a) * self.features[s + i0] + a * self.features[s + i1]


@dataclass
class ObserveOutput:
    """What ``observe_kernel`` writes, for W worlds."""

    obs: np.ndarray
    """Observation, shape (W, obs_dim)."""
    reward: np.ndarray
    """Tracking reward, shape (W,)."""
    reward_terms: np.ndarray
    """The eight reward terms, shape (W, 8)."""
    cause: np.ndarray
    """Termination bits (``TERMINATION_CAUSES`` order), shape (W,), int."""
    errors: np.ndarray
    """This step's Table 3 errors (added to the accumulators), shape (W, 5)."""


def observe(
    refs: ReferenceTable,
    task: TrackingConfig,
    robot: RobotDescription,
    clip: np.ndarray,
    time: np.ndarray,
    root_pos: np.ndarray,
    root_quat: np.ndarray,
    root_lin_vel: np.ndarray,
    root_ang_vel_body: np.ndarray,
    joint_q: np.ndarray,
    joint_qd: np.ndarray,
    joint_tau: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    nonfoot_contact: np.ndarray,
    nan_reset: np.ndarray,
) -> ObserveOutput:
    """Observation, reward, termination bits and errors of kernels/tracking.py ``observe_kernel``.

    States: root_pos (W, 3) [m], root_quat (W, 4) (w, x, y, z), root_lin_vel (W, 3) world [m/s],
    root_ang_vel_body (W, 3) root frame [rad/s], joint_q / joint_qd / joint_tau (W, J), actions (W, J).
    """
    W, J = joint_q.shape
    F = FEATURE_DIM
    fps = refs.fps
    obs = np.zeros((W, task.obs_dim))
    obs[:, 0:3] = quat_rotate(quat_conj(root_quat), np.array([0.0, 0.0, -1.0]))
    obs[:, 3:6] = root_ang_vel_body
    obs[:, 6 : 6 + J] = joint_q
    obs[:, 6 + J : 6 + 2 * J] = joint_qd
    obs[:, 6 + 2 * J : 6 + 3 * J] = action
    base = 6 + 3 * J
    for k in range(task.window_frames):
        obs[:, base + k * F : base + (k + 1) * F] = refs.at(clip, time + k * task.window_stride / fps)

    # Simulated root motion in the heading frame.
    q_yaw_inv = quat_from_yaw(-yaw_from_quat(root_quat))
    q_rel = quat_mul(q_yaw_inv, root_quat)
    v_h = quat_rotate(q_yaw_inv, root_lin_vel)
    w_h = quat_rotate(q_yaw_inv, quat_rotate(root_quat, root_ang_vel_body))
    ref = refs.at(clip, time)
    ref1 = refs.at(clip, time + 1.0 / fps)
    # Reference angular velocity: yaw rate about z plus the finite-difference rate of the rotvec.
    w_ref = (ref1[:, 4:7] - ref[:, 4:7]) * fps
    w_ref[:, 2] += ref[:, 3]
    at_end = time * fps >= refs.length[clip] - 1
    w_ref[at_end] = np.stack([np.zeros(at_end.sum()), np.zeros(at_end.sum()), ref[at_end, 3]], axis=1)
    dq = quat_mul(quat_conj(quat_from_rotvec(ref[:, 4:7])), q_rel)
    theta = np.linalg.norm(quat_to_rotvec(dq), axis=-1)
    w_rot = task.rot_reward_wide

    dqj = joint_q - ref[:, 7 : 7 + J]
    dqdj = joint_qd - ref[:, 7 + J : 7 + 2 * J]
    upper = np.zeros(J, dtype=bool)
    upper[robot.upper_body_dofs] = True
    e_upper = np.abs(dqj[:, upper]).sum(1) / max(upper.sum(), 1)
    e_lower = np.abs(dqj[:, ~upper]).sum(1) / max((~upper).sum(), 1)
    tau_n = joint_tau / robot.actuator_torque_limit
    dh = root_pos[:, 2] - ref[:, 0]
    dv = v_h[:, :2] - ref[:, 1:3]
    dw = w_h - w_ref
    terms = np.stack(
        [
            0.35 * np.exp(-(dqj**2).sum(1) / 1.0),
            0.10 * np.exp(-(dqdj**2).sum(1) / 40.0),
            0.10 * np.exp(-(dh**2) / 0.05**2),
            0.15 * ((1.0 - w_rot) * np.exp(-(theta**2) / 0.3**2) + w_rot * np.exp(-(theta**2) / ROT_WIDE_RAD**2)),
            0.15 * np.exp(-(dv**2).sum(1) / 0.3**2),
            0.15 * np.exp(-(dw**2).sum(1) / 0.7**2),
            -0.01 * ((action - prev_action) ** 2).sum(1),
            -0.01 * (tau_n**2).sum(1),
        ],
        axis=1,
    )
    assert terms.shape[1] == len(REWARD_TERMS)
    cause = (
        (nonfoot_contact != 0) * 1
        + (nan_reset != 0) * 2
        + (np.abs(dh) > task.max_height_error) * 4
        + (theta > task.max_rot_error) * 8
    ).astype(np.int64)
    reward = np.where(nan_reset != 0, 0.0, terms.sum(1))
    errors = np.stack(
        [
            np.linalg.norm(dv, axis=1),
            np.linalg.norm(dw, axis=1),
            np.degrees(theta),
            np.degrees(e_upper),
            np.degrees(e_lower),
        ],
        axis=1,
    )
    return ObserveOutput(obs, reward, terms, cause, errors)


def envelope_limit(
    tau_pd: np.ndarray, qd: np.ndarray, tau_peak: np.ndarray, max_speed: np.ndarray, on: bool = True
) -> np.ndarray:
    """tau_max of kernels/actuators.py eqs. (2a)-(2b): tau_peak, or tau_peak max(0, 1 - |qd| / max_speed)
    when motoring (tau_pd qd > 0) and max_speed > 0."""
    if not on:
        return tau_peak
    motoring = (tau_pd * qd > 0.0) & (max_speed > 0.0)
    safe = np.where(max_speed > 0.0, max_speed, 1.0)
    return np.where(motoring, tau_peak * np.maximum(0.0, 1.0 - np.abs(qd) / safe), tau_peak)


class _Namespace:
    """``env.task`` / ``env.rollout`` of the Warp env, both this engine."""


class MujocoTrackingEnv:
    """W MuJoCo worlds tracking reference clips with the task of kernels/tracking.py (module docstring)."""

    def __init__(
        self,
        clips: list[np.ndarray],
        fps: float,
        task: TrackingConfig | None = None,
        config: MujocoEngineConfig | None = None,
    ):
        import mujoco

        self.task_config = task or TrackingConfig()
        self.config = cfg = config or MujocoEngineConfig()
        self.robot = robot = load_robot()
        self.refs = ReferenceTable(list(clips), fps)
        self.model = m = robot.mujoco_model()
        integrators = {"euler": 0, "rk4": 1, "implicit": 2, "implicitfast": 3}
        if cfg.integrator.lower() not in integrators:
            raise InputError(f"integrator: unknown {cfg.integrator!r}, expected one of {', '.join(integrators)}")
        m.opt.integrator = integrators[cfg.integrator.lower()]
        floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        robot_geoms = np.flatnonzero(m.geom_bodyid > 0)
        if not cfg.self_collisions:
            # contype 2 / conaffinity 1 on the robot, 1 / 1 on the floor: (c_i & a_j) | (c_j & a_i)
            # is 0 between two robot geoms and 1 between the robot and the floor.
            m.geom_contype[robot_geoms] = 2
            m.geom_conaffinity[robot_geoms] = 1
        self._floor = floor
        foot_bodies = set((robot.foot_bodies + 1).tolist())  # our body b is MuJoCo body b + 1
        self._nonfoot_geom = np.array([g > 0 and m.geom_bodyid[g] not in foot_bodies for g in range(m.ngeom)])
        self._mujoco = mujoco
        W, J = cfg.world_count, robot.joint_count
        self.num_envs, self.num_obs, self.num_actions = W, self.task_config.obs_dim, J
        self.device = torch.device("cpu")
        self.policy_dt = cfg.decimation * m.opt.timestep
        self.data = [mujoco.MjData(m) for _ in range(W)]
        self.rng = np.random.default_rng(cfg.seed)
        self.clip = np.zeros(W, dtype=np.int64)
        self.time = np.zeros(W)
        self.episode_step = np.zeros(W, dtype=np.int64)
        self.action = np.zeros((W, J))
        self.prev_action = np.zeros((W, J))
        self.nan_reset = np.zeros(W, dtype=np.int64)
        self.nonfoot_contact = np.zeros(W, dtype=np.int64)
        self.joint_tau = np.zeros((W, J))
        # Torch views (CPU), the names track.py reads from the Warp env.
        self.views = {
            "obs": torch.zeros(W, self.num_obs),
            "reward": torch.zeros(W),
            "reward_terms": torch.zeros(W, len(REWARD_TERMS)),
            "terminated": torch.zeros(W, dtype=torch.int32),
            "termination_cause": torch.zeros(W, dtype=torch.int32),
            "time_out": torch.zeros(W, dtype=torch.int32),
            "error_sum": torch.zeros(W, len(ERROR_TERMS), dtype=torch.float64),
            "error_count": torch.zeros(W, dtype=torch.int64),
        }
        self.state_views = {
            "root_pos": torch.zeros(W, 3, dtype=torch.float64),
            "root_quat_xyzw": torch.zeros(W, 4, dtype=torch.float64),
            "joint_q": torch.zeros(W, J, dtype=torch.float64),
            "joint_qd": torch.zeros(W, J, dtype=torch.float64),
        }
        self.task = _Namespace()
        self.task.views = self.views
        self.task.start_clips = self.start_clips
        self.task.clear_errors = self.clear_errors
        self.rollout = _Namespace()
        self.rollout.views = self.state_views
        self.rollout.policy_dt = self.policy_dt

    # -- the TrackingEnv face -----------------------------------------------------------------------
    def reset(self) -> torch.Tensor:
        """RSI for every world (random clip; random frame / heading as the task config says)."""
        self._rsi(np.ones(self.num_envs, dtype=bool), fixed=None)
        self._observe(compute_reward=False)
        return self.views["obs"].clone()

    def start_clips(self, clip_ids) -> None:
        """World i at the first frame of clip ``clip_ids[i]``, heading 0, at the origin."""
        ids = np.asarray(clip_ids, dtype=np.int64).reshape(-1)
        if ids.shape[0] != self.num_envs or ids.min() < 0 or ids.max() >= self.refs.count:
            raise InputError(f"start_clips: need {self.num_envs} clip ids in [0, {self.refs.count})")
        for d in self.data:
            d.qpos[:2] = 0.0
        self._rsi(np.ones(self.num_envs, dtype=bool), fixed=ids)
        self._observe(compute_reward=False)

    def clear_errors(self) -> None:
        self.views["error_sum"].zero_()
        self.views["error_count"].zero_()

    def step(self, actions: torch.Tensor):
        """One policy step: PD targets, ``decimation`` MuJoCo steps per world, advance, observe, reset."""
        tc, robot, m = self.task_config, self.robot, self.model
        self.action = actions.detach().cpu().double().clamp(-10.0, 10.0).numpy().copy()
        target = self.refs.at(self.clip, self.time)[:, 7 : 7 + robot.joint_count] + tc.action_scale * self.action
        kp, kd = robot.actuator_kp, robot.actuator_kd
        peak, speed = robot.actuator_torque_limit, robot.actuator_max_speed
        fr = m.actuator_forcerange
        mj = self._mujoco
        self.nan_reset[:] = 0
        for w, d in enumerate(self.data):
            d.ctrl[:] = target[w]
            for _ in range(self.config.decimation):
                q, qd = d.qpos[7:], d.qvel[6:]
                tau_pd = kp * (target[w] - q) - kd * qd  # eq. (1), MuJoCo's servo force before the clamp
                lim = envelope_limit(tau_pd, qd, peak, speed, self.config.torque_speed_envelope)
                fr[:, 0], fr[:, 1] = -lim, lim  # eq. (3): MuJoCo clamps to the force range
                mj.mj_step(m, d)
            self.joint_tau[w] = d.actuator_force
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()) or np.abs(d.qvel).max() > (
                self.config.guard_max_speed
            ):
                self._keyframe(d)
                self.nan_reset[w] = 1
            # Contacts of the final state (as our rollout's flags after the last physics step).
            mj.mj_kinematics(m, d)
            mj.mj_collision(m, d)
            self.nonfoot_contact[w] = int(self._touches_nonfoot(d))
        # advance: t += policy_dt; past a clip's end jump to a random clip's first frame.
        self.time += self.policy_dt
        over = self.time * self.refs.fps > self.refs.length[self.clip] - 1
        self.clip[over] = self.rng.integers(0, self.refs.count, over.sum())
        self.time[over] = 0.0
        self.episode_step += 1
        self._observe(compute_reward=True)
        self.prev_action = self.action.copy()
        done = (self.views["terminated"] | self.views["time_out"]).bool()
        time_outs = self.views["time_out"].bool().clone()
        obs, reward = self.views["obs"].clone(), self.views["reward"].clone()
        if tc.auto_reset and bool(done.any()):
            self._rsi(done.numpy(), fixed=None)
            self._observe(compute_reward=False)
            obs = self.views["obs"].clone()
        return obs, reward, done, {"time_outs": time_outs, "log": {}}

    def tracking_errors(self) -> dict[str, float]:
        s = self.views["error_sum"].sum(0)
        n = max(int(self.views["error_count"].sum()), 1)
        return {name: float(s[k]) / n for k, name in enumerate(ERROR_TERMS)}

    # -- internals ----------------------------------------------------------------------------------
    def _touches_nonfoot(self, d) -> bool:
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if c.dist < 0.0 and self._floor in (g1, g2) and (self._nonfoot_geom[g1] or self._nonfoot_geom[g2]):
                return True
        return False

    def _keyframe(self, d) -> None:
        r = self.robot
        self._mujoco.mj_resetData(self.model, d)
        d.qpos[:3], d.qpos[3:7], d.qpos[7:] = r.default_root_pos, r.default_root_quat, r.default_joint_pos

    def _rsi(self, mask: np.ndarray, fixed: np.ndarray | None) -> None:
        """Reference-state initialisation (``reset_done_kernel``) of the worlds in ``mask``."""
        tc, refs, J = self.task_config, self.refs, self.robot.joint_count
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return
        n = idx.size
        clip = self.rng.integers(0, refs.count, n) if fixed is None else fixed[idx]
        frame = np.zeros(n, dtype=np.int64)
        psi = np.zeros(n)
        if fixed is None and tc.rsi_random_frame:
            frame = self.rng.integers(0, np.maximum(refs.length[clip] - 1, 1))
        if fixed is None and tc.rsi_random_heading:
            psi = self.rng.uniform(-np.pi, np.pi, n)
        t = frame / refs.fps
        f0, f1 = refs.at(clip, t), refs.at(clip, t + 1.0 / refs.fps)
        q_yaw = quat_from_yaw(psi)
        quat = quat_mul(q_yaw, quat_from_rotvec(f0[:, 4:7]))
        v_h = np.stack([f0[:, 1], f0[:, 2], (f1[:, 0] - f0[:, 0]) * refs.fps], axis=1)
        v_world = quat_rotate(q_yaw, v_h)
        w_body = quat_rotate(quat_conj(quat), np.stack([np.zeros(n), np.zeros(n), f0[:, 3]], axis=1))
        for k, w in enumerate(idx):
            d = self.data[w]
            xy = d.qpos[:2].copy()
            if not np.isfinite(xy).all():
                xy[:] = 0.0
            self._mujoco.mj_resetData(self.model, d)
            d.qpos[:2] = xy
            d.qpos[2] = f0[k, 0] + tc.rsi_height_clearance
            d.qpos[3:7] = quat[k]
            d.qpos[7:] = f0[k, 7 : 7 + J]
            d.qvel[:3] = v_world[k]
            d.qvel[3:6] = w_body[k]
            d.qvel[6:] = f0[k, 7 + J : 7 + 2 * J]
            d.ctrl[:] = f0[k, 7 : 7 + J]
            self._mujoco.mj_forward(self.model, d)
        self.joint_tau[idx] = 0.0
        self.clip[idx], self.time[idx], self.episode_step[idx] = clip, t, 0
        self.action[idx] = 0.0
        self.prev_action[idx] = 0.0
        self.nonfoot_contact[idx] = 0
        self.nan_reset[idx] = 0

    def _states(self) -> dict[str, np.ndarray]:
        qpos = np.stack([d.qpos for d in self.data])
        qvel = np.stack([d.qvel for d in self.data])
        return {"qpos": qpos, "qvel": qvel}

    def _observe(self, compute_reward: bool) -> None:
        s = self._states()
        qpos, qvel = s["qpos"], s["qvel"]
        out = observe(
            self.refs,
            self.task_config,
            self.robot,
            self.clip,
            self.time,
            qpos[:, :3],
            qpos[:, 3:7],
            qvel[:, :3],
            qvel[:, 3:6],
            qpos[:, 7:],
            qvel[:, 6:],
            self.joint_tau,
            self.action,
            self.prev_action,
            self.nonfoot_contact,
            self.nan_reset,
        )
        v = self.views
        v["obs"].copy_(torch.from_numpy(out.obs))
        sv = self.state_views
        sv["root_pos"].copy_(torch.from_numpy(qpos[:, :3]))
        sv["root_quat_xyzw"].copy_(torch.from_numpy(qpos[:, [4, 5, 6, 3]]))
        sv["joint_q"].copy_(torch.from_numpy(qpos[:, 7:]))
        sv["joint_qd"].copy_(torch.from_numpy(qvel[:, 6:]))
        if not compute_reward:
            return
        terminated = out.cause != 0
        v["reward"].copy_(torch.from_numpy(out.reward))
        v["reward_terms"].copy_(torch.from_numpy(out.reward_terms))
        v["terminated"].copy_(torch.from_numpy(terminated.astype(np.int32)))
        v["termination_cause"].copy_(torch.from_numpy(out.cause.astype(np.int32)))
        time_out = ~terminated & (self.episode_step >= self.task_config.max_episode_steps)
        v["time_out"].copy_(torch.from_numpy(time_out.astype(np.int32)))
        v["error_sum"] += torch.from_numpy(out.errors)
        v["error_count"] += 1


def make_mujoco_tracking_env(
    motions: list[np.ndarray],
    fps: float,
    task: TrackingConfig,
    world_count: int,
    seed: int,
    config: MujocoEngineConfig | None = None,
) -> MujocoTrackingEnv:
    """The MuJoCo counterpart of :func:`robotmdm.learn.rl.tracking_env.make_tracking_env` (no
    randomisation); ``config``'s other fields are kept, its world count and seed replaced."""
    cfg = dataclasses.replace(config or MujocoEngineConfig(), world_count=world_count, seed=seed)
    return MujocoTrackingEnv(list(motions), fps, task, cfg)
