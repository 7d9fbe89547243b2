"""Batched, domain-randomised rollouts of W worlds: the simulator loop the controller trains in.

One policy step (50 Hz) = ``decimation`` (5) physics steps of dt = 4 ms. Each physics step:

    1. body kinematics of the current state (dynamics.compute_body_kinematics);
    2. body_f_ext <- 0; ground contact wrenches (contact.py); random pushes (randomization.py);
    3. actuators (PD, torque-speed envelope, action delay) + CRBA/RNEA + implicit integration
       (integrator.compute_dynamics_and_integrate), state_in -> state_out, swap.

After the last physics step: a NaN/Inf guard (a world whose state is not finite or blows up is
reset to the standing keyframe and counted), the body kinematics and contact flags of the final
state, and the self-collision check (one detection per world per policy step). The whole policy
step is one graph, captured at the first call: a CUDA graph on GPU, Warp's CPU graph on the CPU
(replayed in C++: no Python cost per wp.launch); there are no host round trips in
:meth:`Rollout.step`; torch tensors from :attr:`Rollout.views` alias the Warp arrays (zero copy).

Two step paths, the same equations (``RolloutConfig.solver`` / ``fused_step``):
* CUDA: one kernel per stage (1, 2, 3 above; 9 graph operations per physics step), the dense
  Cholesky solve; coalesced world-minor scratch.
* CPU: phases 1-3 in one kernel per physics step and world (integrator.physics_step_fused_kernel),
  M only on the tree's sparsity and the tree-sparse L^T D L solve (a quarter of the dense
  factorisation's work). CUDA takes this path too with ``solver='tree'`` (bench/sim_throughput.py
  times both there). It equals the separate kernels of the tree path exactly, and the CUDA path
  to float32 rounding (tests/test_sim_cpu_path.py).

Hooks for the task layer (observations, rewards, terminations): ``add_post_step_hook(fn)``
registers ``fn(rollout)`` that launches Warp kernels at the end of every policy step; it is
captured into the same graph, so it must launch only device work.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from robotmdm.kernels.contact import ContactParams, GroundContact
from robotmdm.kernels.randomization import DomainRandomization, RandomizationConfig
from robotmdm.kernels.warp_util import launch, resolve_device, wxyz_to_xyzw
from robotmdm.robot.description import RobotDescription, load_robot
from robotmdm.robot.errors import InputError

wp.set_module_options({"enable_backward": False})


@dataclass
class RolloutConfig:
    """Configuration of a batched rollout."""

    world_count: int = 1024
    """Number of parallel worlds W."""
    dt: float = 0.004
    """Physics timestep [s] (the MJCF's 4 ms)."""
    decimation: int = 5
    """Physics steps per policy step (5 x 4 ms -> 50 Hz)."""
    randomize: bool = True
    """Domain randomisation on (resampled per world at reset) or off (nominal MJCF values)."""
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    """Ranges of the randomised quantities (used when randomize is on)."""
    contact: ContactParams = field(default_factory=ContactParams)
    """Ground contact stiffness, damping, friction anchor parameters."""
    device: str | None = None
    """Warp device ('cpu', 'cuda', 'cuda:0'); None picks CUDA where present."""
    seed: int = 0
    """Seed of the per-world random streams (wp.rand_init(seed, worldid))."""
    cuda_graph: bool = True
    """Capture the policy step in a CUDA graph (CUDA devices only)."""
    cpu_graph: bool = True
    """Capture the policy step once on the CPU too (Warp's CPU graph, replayed in C++ without the
    Python cost of each wp.launch); CPU devices only."""
    solver: str = "auto"
    """Dynamics path (integrator.SOLVERS): 'dense' (the CUDA one), 'tree' (actuators fused in, M on the
    tree's sparsity, L^T D L: the CPU one) or 'auto' (tree on the CPU, dense on CUDA)."""
    fused_step: bool = True
    """With the tree solver (the CPU default; on CUDA with ``solver='tree'``): one kernel per physics
    step and world (body kinematics, contact, pushes, actuators, dynamics, integration:
    integrator.physics_step_fused_kernel)."""
    self_collision: bool = True
    """Detect self-collisions between non-adjacent shapes once per policy step."""
    self_collision_margin: float = 0.0
    """Shape pairs closer than this [m] count as self-colliding."""
    guard_max_speed: float = 100.0
    """NaN guard: a world with |root velocity| or |joint rate| above this [m/s, rad/s] is reset."""
    guard_max_distance: float = 1.0e4
    """NaN guard: a world whose root is farther than this from the origin [m] is reset."""


@dataclass
class WorldStates:
    """Generalised states of n worlds (numpy or torch, any float dtype). None: the keyframe / zero.

    Quaternions are (w, x, y, z) as in the motion files; the root angular velocity is in the
    WORLD frame here (converted to the root body frame of sim_model.State on write).
    """

    root_pos: object = None
    """Root position [m], shape (n, 3)."""
    root_quat: object = None
    """Root orientation (w, x, y, z), shape (n, 4)."""
    root_lin_vel: object = None
    """Root linear velocity, world frame [m/s], shape (n, 3)."""
    root_ang_vel: object = None
    """Root angular velocity, world frame [rad/s], shape (n, 3)."""
    joint_q: object = None
    """Joint positions [rad], shape (n, J)."""
    joint_qd: object = None
    """Joint velocities [rad/s], shape (n, J)."""


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------
@wp.kernel
def reset_worlds_kernel(
    # Inputs:
    world_ids: wp.array(dtype=wp.int32),
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_world_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=wp.float32),
    joint_qd_in: wp.array2d(dtype=wp.float32),
    # State out:
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=wp.float32),
    joint_qd_out: wp.array2d(dtype=wp.float32),
    joint_target_out: wp.array2d(dtype=wp.float32),
    world_mask_out: wp.array(dtype=wp.int32),
):
    """One thread per reset world: write its state; the PD target is the reset pose."""
    i = wp.tid()
    worldid = world_ids[i]
    q = wp.normalize(root_quat_in[i])
    root_pos_out[worldid] = root_pos_in[i]
    root_quat_out[worldid] = q
    root_lin_vel_out[worldid] = root_lin_vel_in[i]
    # sim_model.State keeps the root angular velocity in the root body frame: w_body = R^T w.
    root_ang_vel_out[worldid] = wp.quat_rotate_inv(q, root_ang_vel_world_in[i])
    for j in range(joint_q_out.shape[1]):
        joint_q_out[worldid, j] = joint_q_in[i, j]
        joint_qd_out[worldid, j] = joint_qd_in[i, j]
        joint_target_out[worldid, j] = joint_q_in[i, j]
    world_mask_out[worldid] = 1


@wp.func
def _finite3(v: wp.vec3) -> bool:
    return wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])


@wp.kernel
def nan_guard_kernel(
    # Model:
    safe_root_pos: wp.vec3,
    safe_root_quat: wp.quat,
    safe_joint_q: wp.array(dtype=wp.float32),
    max_speed: float,
    max_distance: float,
    # State in/out:
    root_pos_io: wp.array(dtype=wp.vec3),
    root_quat_io: wp.array(dtype=wp.quat),
    root_lin_vel_io: wp.array(dtype=wp.vec3),
    root_ang_vel_io: wp.array(dtype=wp.vec3),
    joint_q_io: wp.array2d(dtype=wp.float32),
    joint_qd_io: wp.array2d(dtype=wp.float32),
    # Outputs:
    nan_reset_out: wp.array(dtype=wp.int32),
    nan_reset_count_out: wp.array(dtype=wp.int32),
    nan_reset_total_out: wp.array(dtype=wp.int32),
):
    """One thread per world: a world whose state is not finite (or blew up) goes back to the
    standing keyframe above its last finite horizontal position, at rest; it is flagged in
    nan_reset_out for this policy step and counted."""
    worldid = wp.tid()
    p = root_pos_io[worldid]
    q = root_quat_io[worldid]
    v = root_lin_vel_io[worldid]
    w = root_ang_vel_io[worldid]
    ok = _finite3(p) and _finite3(v) and _finite3(w)
    ok = ok and wp.isfinite(q[0]) and wp.isfinite(q[1]) and wp.isfinite(q[2]) and wp.isfinite(q[3])
    ok = ok and wp.length(v) < max_speed and wp.length(w) < max_speed and wp.length(p) < max_distance
    J = joint_q_io.shape[1]
    for j in range(J):
        qj = joint_q_io[worldid, j]
        qdj = joint_qd_io[worldid, j]
        ok = ok and wp.isfinite(qj) and wp.isfinite(qdj) and wp.abs(qdj) < max_speed
    if ok:
        nan_reset_out[worldid] = 0
        return
    x = 0.0
    y = 0.0
    if wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.abs(p[0]) < max_distance and wp.abs(p[1]) < max_distance:
        x = p[0]
        y = p[1]
    root_pos_io[worldid] = wp.vec3(x, y, safe_root_pos[2])
    root_quat_io[worldid] = safe_root_quat
    root_lin_vel_io[worldid] = wp.vec3(0.0)
    root_ang_vel_io[worldid] = wp.vec3(0.0)
    for j in range(J):
        joint_q_io[worldid, j] = safe_joint_q[j]
        joint_qd_io[worldid, j] = 0.0
    nan_reset_out[worldid] = 1
    nan_reset_count_out[worldid] = nan_reset_count_out[worldid] + 1
    wp.atomic_add(nan_reset_total_out, 0, 1)


@wp.kernel
def _copy_state_kernel(
    # State in:
    root_pos_in: wp.array(dtype=wp.vec3),
    root_quat_in: wp.array(dtype=wp.quat),
    root_lin_vel_in: wp.array(dtype=wp.vec3),
    root_ang_vel_in: wp.array(dtype=wp.vec3),
    joint_q_in: wp.array2d(dtype=wp.float32),
    joint_qd_in: wp.array2d(dtype=wp.float32),
    joint_tau_in: wp.array2d(dtype=wp.float32),
    # State out:
    root_pos_out: wp.array(dtype=wp.vec3),
    root_quat_out: wp.array(dtype=wp.quat),
    root_lin_vel_out: wp.array(dtype=wp.vec3),
    root_ang_vel_out: wp.array(dtype=wp.vec3),
    joint_q_out: wp.array2d(dtype=wp.float32),
    joint_qd_out: wp.array2d(dtype=wp.float32),
    joint_tau_out: wp.array2d(dtype=wp.float32),
):
    worldid = wp.tid()
    root_pos_out[worldid] = root_pos_in[worldid]
    root_quat_out[worldid] = root_quat_in[worldid]
    root_lin_vel_out[worldid] = root_lin_vel_in[worldid]
    root_ang_vel_out[worldid] = root_ang_vel_in[worldid]
    for j in range(joint_q_in.shape[1]):
        joint_q_out[worldid, j] = joint_q_in[worldid, j]
        joint_qd_out[worldid, j] = joint_qd_in[worldid, j]
        joint_tau_out[worldid, j] = joint_tau_in[worldid, j]


@wp.kernel
def _masked_fill_kernel(mask: wp.array(dtype=wp.int32), value: int, out: wp.array(dtype=wp.int32)):
    worldid = wp.tid()
    if mask[worldid] != 0:
        out[worldid] = value


# ----------------------------------------------------------------------------------------------
# rollout
# ----------------------------------------------------------------------------------------------
class Rollout:
    """W worlds of the robot stepped together at the policy rate. See the module docstring.

    Attributes (device arrays; ``views`` has torch aliases of the same memory):
        model, state (current, after :meth:`step`), control, contact, randomization.
        nan_reset: 1 where the NaN guard reset the world in the last step, shape (W,), int32.
        nan_reset_count: NaN-guard resets per world since construction, shape (W,), int32.
        nan_reset_total: the sum of nan_reset_count, shape (1,), int32.
        self_collision_count: self-colliding shape pairs at the last step, shape (W,), int32.
        self_collision_body: 1 for bodies in a self-colliding pair, shape (W, B), int32.
        self_collision_min_dist: smallest self-collision pair distance [m] (exact below the
            margin, else a lower bound), shape (W,).
    """

    def __init__(self, config: RolloutConfig | None = None, robot: RobotDescription | None = None):
        from robotmdm.kernels.sim_model import build_model

        self.config = cfg = config or RolloutConfig()
        if cfg.world_count < 1:
            raise InputError(f"world_count must be >= 1, got {cfg.world_count}")
        if cfg.decimation < 1:
            raise InputError(f"decimation must be >= 1, got {cfg.decimation}")
        if not cfg.dt > 0.0:
            raise InputError(f"dt must be > 0, got {cfg.dt}")
        from robotmdm.kernels.integrator import SOLVERS, resolve_solver

        if cfg.solver not in SOLVERS:
            raise InputError(f"solver must be one of {SOLVERS}, got {cfg.solver!r}")
        self.robot = robot if robot is not None else load_robot()
        self.device = d = resolve_device(cfg.device)
        # The fused step needs the tree solver: the CPU default ('auto'), on CUDA only when asked for.
        self._fused = bool(cfg.fused_step and resolve_solver(cfg.solver, d) == "tree")
        W = self.world_count = int(cfg.world_count)
        rcfg = cfg.randomization if cfg.randomize else RandomizationConfig(enabled=False)
        self.model = build_model(
            self.robot, W, device=d, max_action_delay=max(int(rcfg.max_action_delay), 0) if rcfg.enabled else 0
        )
        self.state = self.model.state()
        self._state_tmp = self.model.state()
        self.control = self.model.control()
        self.contact = GroundContact(self.robot, W, device=d, params=cfg.contact)
        self.randomization = DomainRandomization(self.robot, self.model, rcfg, seed=cfg.seed)

        B = self.robot.body_count
        self.nan_reset = wp.zeros(W, dtype=wp.int32, device=d)
        self.nan_reset_count = wp.zeros(W, dtype=wp.int32, device=d)
        self.nan_reset_total = wp.zeros(1, dtype=wp.int32, device=d)
        self.self_collision_count = wp.zeros(W, dtype=wp.int32, device=d)
        self.self_collision_body = wp.zeros((W, B), dtype=wp.int32, device=d)
        self.self_collision_min_dist = wp.zeros(W, dtype=wp.float32, device=d)
        self._world_mask = wp.zeros(W, dtype=wp.int32, device=d)
        self._safe_joint_q = wp.array(self.robot.default_joint_pos.astype(np.float32), dtype=wp.float32, device=d)
        self._safe_root_pos = wp.vec3(*[float(x) for x in self.robot.default_root_pos])
        self._safe_root_quat = wp.quat(*[float(x) for x in wxyz_to_xyzw(self.robot.default_root_quat)])
        self._kin = None
        if cfg.self_collision:
            from robotmdm.kernels.fk import kinematics_model

            self._kin = kinematics_model(self.robot, d)
            # World frames of the collision shapes (the pair test reads shapes, not bodies).
            self._shape_tf = wp.zeros((W, self.robot.shape_count), dtype=wp.transform, device=d)
            from robotmdm.kernels.self_collision import pair_contact_scratch

            # The two-pass test's candidate list (CUDA), allocated here because the test runs in the graph.
            self._pair_scratch = pair_contact_scratch(self._kin, W) if d.is_cuda else None

        self._post_step_hooks: list[Callable[[Rollout], None]] = []
        # On the CPU, a numpy view of the PD targets (the same memory; _set_targets writes it).
        self._joint_target_host = self.control.joint_target.numpy() if d.is_cpu else None
        self._graph = None
        self._timer: dict[str, list[float]] | None = None
        self._replay = False
        self.profile_graphs: list[tuple[str, object, int]] = []
        self.views = None
        self.steps_taken = 0

        # All worlds start in the keyframe with freshly sampled randomisation.
        self.reset(np.arange(W))
        self.views = self._make_views()

    # -- public API ------------------------------------------------------------------------------
    @property
    def physics_dt(self) -> float:
        return float(self.config.dt)

    @property
    def policy_dt(self) -> float:
        """Policy period [s] (dt x decimation = 20 ms)."""
        return float(self.config.dt * self.config.decimation)

    def add_post_step_hook(self, fn: Callable[[Rollout], None]) -> None:
        """Run ``fn(self)`` (device launches only) at the end of every policy step, in the graph."""
        self._post_step_hooks.append(fn)
        self._graph = None  # re-capture with the hook

    def reset(self, world_ids, states: WorldStates | None = None) -> None:
        """Put the worlds ``world_ids`` (n,) into ``states`` (default: the standing keyframe at the
        origin, at rest), resample their randomisation, forget their friction anchors, refill their
        action-delay buffers with the new pose and leave every other world untouched."""
        ids = np.asarray(_to_numpy(world_ids), dtype=np.int64).reshape(-1)
        n = ids.shape[0]
        if n == 0:
            return
        if ids.min() < 0 or ids.max() >= self.world_count:
            raise InputError(f"reset: world ids must lie in [0, {self.world_count}), got {ids.min()}..{ids.max()}")
        s = states or WorldStates()
        r, J, d = self.robot, self.robot.joint_count, self.device

        def rows(x, default, width, name):
            a = np.broadcast_to(default, (n, width)) if x is None else np.asarray(_to_numpy(x), dtype=np.float64)
            if a.ndim == 1 and n == 1:
                a = a[None]
            if a.shape != (n, width):
                raise InputError(f"reset: {name} must have shape ({n}, {width}), got {a.shape}")
            return np.ascontiguousarray(a, dtype=np.float32)

        root_pos = rows(s.root_pos, r.default_root_pos, 3, "root_pos")
        root_quat = wxyz_to_xyzw(rows(s.root_quat, r.default_root_quat, 4, "root_quat"))
        lin = rows(s.root_lin_vel, np.zeros(3), 3, "root_lin_vel")
        ang = rows(s.root_ang_vel, np.zeros(3), 3, "root_ang_vel")
        jq = rows(s.joint_q, r.default_joint_pos, J, "joint_q")
        jqd = rows(s.joint_qd, np.zeros(J), J, "joint_qd")

        self._world_mask.zero_()
        st = self.state
        launch(
            reset_worlds_kernel,
            dim=n,
            inputs=[
                wp.array(ids.astype(np.int32), dtype=wp.int32, device=d),
                wp.array(root_pos, dtype=wp.vec3, device=d),
                wp.array(np.ascontiguousarray(root_quat, dtype=np.float32), dtype=wp.quat, device=d),
                wp.array(lin, dtype=wp.vec3, device=d),
                wp.array(ang, dtype=wp.vec3, device=d),
                wp.array(jq, dtype=wp.float32, device=d),
                wp.array(jqd, dtype=wp.float32, device=d),
            ],
            outputs=[
                st.root_pos,
                st.root_quat,
                st.root_lin_vel,
                st.root_ang_vel,
                st.joint_q,
                st.joint_qd,
                self.control.joint_target,
                self._world_mask,
            ],
            device=d,
        )
        self.randomization.resample(self._world_mask)
        self.forget_worlds(self._world_mask)
        launch(_masked_fill_kernel, dim=self.world_count, inputs=[self._world_mask, 0, self.nan_reset], device=d)
        self.refresh_observables()

    def step(self, targets=None) -> None:
        """One policy step: ``decimation`` physics steps with PD targets ``targets`` [rad] (W, J).

        ``targets``: a torch tensor or Warp array on the rollout's device, or None to use
        ``control.joint_target`` as it is (e.g. written through ``views['joint_target']``).
        Device work only: no host synchronisation.
        """
        if targets is not None:
            self._set_targets(targets)
        cfg = self.config
        use_graph = self._timer is None and (cfg.cuda_graph if self.device.is_cuda else cfg.cpu_graph)
        if use_graph:
            if self._graph is None:
                # Warp's own rule for the modules (force_module_load=None): CPU graphs and CUDA drivers >= 12.3 load
                # what the step launches as it is captured; forced (True), a capture first loads every imported
                # module with Warp code, e.g. all of Newton's solvers when a script imported newton: the first step
                # then took 0.56 s instead of 0.02 s on the CPU with a warm kernel cache, and the forced load took 265 s
                # on a cold one (bench/capture_module_load.py; docs/GPU.md, session 35).
                with wp.ScopedCapture(device=self.device) as capture:
                    self._policy_step()
                self._graph = capture.graph
            wp.capture_launch(self._graph)
        else:
            self._policy_step()
        self.steps_taken += 1

    def numpy_states(self) -> dict[str, np.ndarray]:
        """Host copies of the current generalised state (root quaternion (w, x, y, z); root angular
        velocity in the root body frame, as sim_model.State)."""
        from robotmdm.kernels.warp_util import xyzw_to_wxyz

        st = self.state
        return {
            "root_pos": st.root_pos.numpy().copy(),
            "root_quat": xyzw_to_wxyz(st.root_quat.numpy()),
            "root_lin_vel": st.root_lin_vel.numpy().copy(),
            "root_ang_vel": st.root_ang_vel.numpy().copy(),
            "joint_q": st.joint_q.numpy().copy(),
            "joint_qd": st.joint_qd.numpy().copy(),
        }

    @contextlib.contextmanager
    def profiling(self, replay: bool = False):
        """Within the block, steps run uncaptured and each stage is timed: yields a dict stage name ->
        list of durations [ms].

        replay False: each stage synchronised with wp.ScopedTimer (its wp.launch calls from Python and
        its kernels). replay True (CPU only): each stage is recorded into a CPU graph of its own and
        run from it; ``self.profile_graphs`` gets (stage, graph, graph operations = kernel launches +
        memsets) in the order of the policy step, so that replaying them in turn is a policy step
        without the Python cost of wp.launch (:func:`profile_text` times them so); the yielded
        durations are then those of each first replay."""
        if replay and not self.device.is_cpu:
            raise ValueError("profiling(replay=True) is a CPU mode")
        self._timer = {}
        self._replay = bool(replay)
        self.profile_graphs = []
        try:
            yield self._timer
        finally:
            self._timer = None
            self._replay = False

    @property
    def fused_step_active(self) -> bool:
        """True when each physics step is the one fused kernel (tree solver and ``fused_step``)."""
        return self._fused

    # -- internals -------------------------------------------------------------------------------
    def _stage(self, name: str):
        if self._timer is None:
            return contextlib.nullcontext()
        if self._replay:
            return self._replayed_stage(name)
        return wp.ScopedTimer(name, print=False, dict=self._timer, synchronize=True)

    @contextlib.contextmanager
    def _replayed_stage(self, name: str):
        """Record the stage's device work into a CPU graph, keep it, then run it once."""
        import time

        with wp.ScopedCapture(device=self.device) as capture:
            yield
        t0 = time.perf_counter()
        wp.capture_launch(capture.graph)
        self._timer.setdefault(name, []).append((time.perf_counter() - t0) * 1e3)
        apic = getattr(capture.graph, "_apic_capture", None)  # Warp 1.19's CPU graph: its op count
        self.profile_graphs.append((name, capture.graph, int(getattr(apic, "operation_count", -1))))

    def _set_targets(self, targets) -> None:
        if self.device.is_cpu and not (isinstance(targets, wp.array) and not targets.device.is_cpu):
            # CPU: the targets array is host memory, written through a numpy view (no Warp array per
            # step: wp.array(numpy) + wp.copy cost ~35 us, about a policy step of one world).
            host = _to_numpy(targets)
            if np.shape(host) != (self.world_count, self.robot.joint_count):
                raise InputError(f"step: targets must have shape ({self.world_count}, {self.robot.joint_count})")
            np.copyto(self._joint_target_host, host, casting="same_kind")
            return
        if isinstance(targets, wp.array):
            src = targets
        else:
            try:
                import torch
            except ImportError:  # pragma: no cover - torch is a dependency
                torch = None
            if torch is not None and isinstance(targets, torch.Tensor):
                src = wp.from_torch(targets.contiguous().to(dtype=torch.float32))
            else:
                src = wp.array(np.ascontiguousarray(targets, dtype=np.float32), dtype=wp.float32, device=self.device)
        if tuple(src.shape) != (self.world_count, self.robot.joint_count):
            raise InputError(f"step: targets must have shape ({self.world_count}, {self.robot.joint_count})")
        wp.copy(self.control.joint_target, src)

    def _physics_step(self, state_in, state_out) -> None:
        from robotmdm.kernels import dynamics, integrator

        dt = self.config.dt
        if self._fused:
            with self._stage("physics_step_fused"):
                self._fused_physics_step(state_in, state_out)
            return
        with self._stage("body_kinematics"):
            dynamics.compute_body_kinematics(self.model, state_in)
        with self._stage("contact"):
            state_in.clear_forces()
            self.contact.apply(state_in.body_q, state_in.body_qd, state_in.body_f_ext, self.model.shape_friction)
        with self._stage("pushes"):
            self.randomization.apply_pushes(state_in.body_f_ext, dt)
        with self._stage("actuators_dynamics_integrate"):
            integrator.compute_dynamics_and_integrate(
                self.model, state_in, state_out, self.control, dt, self.config.solver
            )

    def _fused_physics_step(self, state_in, state_out) -> None:
        """The CPU path (and CUDA's with ``solver='tree'``): one launch, one thread per world
        (integrator.physics_step_fused_kernel)."""
        from robotmdm.kernels.integrator import physics_step_fused_kernel

        m, c, ctl, rnd = self.model, self.contact, self.control, self.randomization
        p, rc = c.params, rnd.config
        launch(
            physics_step_fused_kernel,
            dim=self.world_count,
            inputs=[
                c.shape_start, c.point_body, c.point_local, c.point_radius, c.shape_is_foot, m.shape_friction,
                p.stiffness, p.damping, p.friction_stiffness, p.friction_damping, p.margin,
                int(rc.enabled and rc.push), rc.push_interval, rc.push_force[0], rc.push_force[1],
                rc.push_duration[0], rc.push_duration[1],
                c.anchor, c.anchor_active, rnd.push_rng, rnd.push_timer, rnd.push_left, rnd.push_force,
                rnd.push_count, c.shape_contact, c.nonfoot_contact, c.penetration,
                m.body_pos, m.body_quat, m.body_com,
                float(self.config.dt), m.joint_limit_ke, m.joint_limit_kd, m.body_parent, m.joint_axis,
                m.joint_anchor, m.joint_lower, m.joint_upper, m.gravity, m.body_mass, m.body_inertia, m.body_iquat,
                m.joint_damping, m.joint_armature, m.actuator_kp, m.actuator_kd, m.actuator_torque_limit,
                m.actuator_max_speed, m.action_delay_steps,
                state_in.root_pos, state_in.root_quat, state_in.root_lin_vel, state_in.root_ang_vel,
                state_in.joint_q, state_in.joint_qd, state_in.body_q, state_in.body_qd, state_in.body_com_world,
                state_in.body_f_ext,
                ctl.joint_target, ctl.dof_f_applied, ctl.history_head, ctl.target_history,
                m.scratch_dof_kd, m.scratch_dof_ang, m.scratch_dof_lin, m.scratch_body_vec, m.scratch_body_mass,
                m.scratch_body_inertia, m.scratch_mass, m.scratch_solution,
                state_out.joint_tau, state_out.bias, state_out.qacc, state_out.root_pos, state_out.root_quat,
                state_out.root_lin_vel, state_out.root_ang_vel, state_out.joint_q, state_out.joint_qd,
            ],
            device=self.device,
        )  # fmt: skip

    def _policy_step(self) -> None:
        a, b = self.state, self._state_tmp
        for _ in range(self.config.decimation):
            self._physics_step(a, b)
            a, b = b, a
        if a is not self.state:
            # Odd decimation: the last step wrote the scratch state; copy it back so that
            # self.state (and the torch views) always hold the current state.
            with self._stage("copy_state"):
                self._copy_state(a, self.state)
        self._guard_and_observe()
        for hook in self._post_step_hooks:
            with self._stage(f"hook:{getattr(hook, '__name__', 'hook')}"):
                hook(self)

    def _copy_state(self, src, dst) -> None:
        launch(
            _copy_state_kernel,
            dim=self.world_count,
            inputs=[
                src.root_pos,
                src.root_quat,
                src.root_lin_vel,
                src.root_ang_vel,
                src.joint_q,
                src.joint_qd,
                src.joint_tau,
            ],
            outputs=[
                dst.root_pos,
                dst.root_quat,
                dst.root_lin_vel,
                dst.root_ang_vel,
                dst.joint_q,
                dst.joint_qd,
                dst.joint_tau,
            ],
            device=self.device,
        )

    def _guard_and_observe(self) -> None:
        st, cfg = self.state, self.config
        with self._stage("nan_guard"):
            launch(
                nan_guard_kernel,
                dim=self.world_count,
                inputs=[
                    self._safe_root_pos,
                    self._safe_root_quat,
                    self._safe_joint_q,
                    float(cfg.guard_max_speed),
                    float(cfg.guard_max_distance),
                    st.root_pos,
                    st.root_quat,
                    st.root_lin_vel,
                    st.root_ang_vel,
                    st.joint_q,
                    st.joint_qd,
                ],
                outputs=[self.nan_reset, self.nan_reset_count, self.nan_reset_total],
                device=self.device,
            )
            self.forget_worlds(self.nan_reset)
        self.refresh_observables()

    def forget_worlds(self, mask) -> None:
        """Friction anchors and action-delay history of the masked worlds start afresh."""
        from robotmdm.kernels.actuators import reset_target_history

        self.contact.reset_worlds(mask)
        reset_target_history(self.control, mask)

    def refresh_observables(self) -> None:
        """Body kinematics, ground-contact flags and self-collision of the current state."""
        from robotmdm.kernels import dynamics

        st = self.state
        with self._stage("observe_kinematics"):
            dynamics.compute_body_kinematics(self.model, st)
        with self._stage("contact_flags"):
            # Flags and penetration of the final state (the wrenches go to the scratch state's
            # buffer, which the next physics step clears).
            self._state_tmp.clear_forces()
            self.contact.apply(st.body_q, st.body_qd, self._state_tmp.body_f_ext, self.model.shape_friction)
        if self._kin is not None:
            from robotmdm.kernels.fk import shape_transforms_warp
            from robotmdm.kernels.self_collision import pair_contacts_warp

            with self._stage("self_collision"):
                shape_transforms_warp(self._kin, st.body_q, self._shape_tf)
                pair_contacts_warp(
                    self._kin,
                    self._shape_tf,
                    float(self.config.self_collision_margin),
                    self.self_collision_count,
                    self.self_collision_min_dist,
                    self.self_collision_body,
                    self._pair_scratch,
                )

    def _make_views(self) -> dict:
        """Zero-copy torch views (``wp.to_torch``) of the state and statistics arrays."""
        try:
            import torch  # noqa: F401
        except ImportError:  # pragma: no cover
            return {}
        st = self.state
        arrays = {
            "root_pos": st.root_pos,
            "root_quat_xyzw": st.root_quat,
            "root_lin_vel": st.root_lin_vel,
            "root_ang_vel_body": st.root_ang_vel,
            "joint_q": st.joint_q,
            "joint_qd": st.joint_qd,
            "joint_tau": st.joint_tau,
            "joint_target": self.control.joint_target,
            "body_q": st.body_q,
            "body_qd": st.body_qd,
            "shape_contact": self.contact.shape_contact,
            "nonfoot_contact": self.contact.nonfoot_contact,
            "penetration": self.contact.penetration,
            "self_collision_count": self.self_collision_count,
            "self_collision_body": self.self_collision_body,
            "nan_reset": self.nan_reset,
            "nan_reset_count": self.nan_reset_count,
            "nan_reset_total": self.nan_reset_total,
            "push_count": self.randomization.push_count,
        }
        return {k: wp.to_torch(v, requires_grad=False) for k, v in arrays.items()}


def _to_numpy(x):
    if hasattr(x, "detach"):
        return x.detach().cpu().numpy()
    if isinstance(x, wp.array):
        return x.numpy()
    return x


def profile_text(
    device: str | None = None, world_count: int = 64, steps: int = 20, per_kernel_path: bool = False
) -> str:
    """``robotmdm profile``: time each stage of the policy step (uncaptured) and, on CUDA, each kernel
    (wp.timing_begin / timing_end); on the CPU, each stage's kernels replayed from a CPU graph (no
    Python launch cost), the graph operations (launches + memsets) per stage and the captured policy
    step that :meth:`Rollout.step` runs. ``per_kernel_path``: the CUDA path (dense solver, one kernel
    per stage, no CPU graph) instead of the CPU default (one fused kernel per physics step)."""
    import time

    if world_count < 1 or steps < 1:
        raise InputError(f"profile: --worlds and --steps must be >= 1, got {world_count}, {steps}")
    if device not in (None, "cpu") and not str(device).startswith("cuda"):
        raise InputError(f"profile: --device must be cpu or cuda, got {device!r}")
    dev = resolve_device("cuda:0" if device == "cuda" else device)
    path = dict(solver="dense", fused_step=False, cpu_graph=False) if per_kernel_path else {}
    sim = Rollout(RolloutConfig(world_count=world_count, device=str(dev), **path))
    sim.step()  # compile
    with sim.profiling() as times:
        for _ in range(steps):
            sim.step()
    total = sum(sum(v) for v in times.values())
    if sim.fused_step_active:
        name = "fused (one kernel per physics step and world, tree solver)"
    else:
        name = f"per-kernel ({integrator_solver(sim)} solver)"
    graph = (sim.config.cuda_graph if dev.is_cuda else sim.config.cpu_graph) and "graph" or "no graph"
    lines = [
        f"device {dev}, {world_count} worlds, {steps} policy steps x {sim.config.decimation} physics steps; "
        f"step path: {name}, {graph}",
        "",
        "Stages, uncaptured and synchronised (kernels + the Python cost of each wp.launch):",
        f"{'stage':<32}{'calls':>8}{'total [ms]':>12}{'per call [ms]':>15}{'share':>8}",
    ]
    for stage, v in sorted(times.items(), key=lambda kv: -sum(kv[1])):
        lines.append(f"{stage:<32}{len(v):>8}{sum(v):>12.2f}{sum(v) / len(v):>15.3f}{sum(v) / total:>8.1%}")
    env_steps = steps * world_count / (total / 1e3)
    lines.append(f"{'total':<32}{'':>8}{total:>12.2f}   ({env_steps:,.0f} env-steps/s uncaptured, synchronised)")
    if dev.is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        for _ in range(steps):
            sim._policy_step()
        results = wp.timing_end()
        per_kernel: dict[str, list[float]] = {}
        for r in results:
            per_kernel.setdefault(r.name, []).append(r.elapsed)
        lines += ["", f"{'CUDA kernel':<56}{'calls':>8}{'total [ms]':>12}"]
        for name, v in sorted(per_kernel.items(), key=lambda kv: -sum(kv[1])):
            lines.append(f"{name:<56}{len(v):>8}{sum(v):>12.3f}")
        return "\n".join(lines)

    # CPU: each stage's kernels alone: the policy step recorded as one CPU graph per stage, then
    # replayed stage by stage (the first replay is a warm-up), timing each graph launch.
    with sim.profiling(replay=True):
        sim._policy_step()
    graphs = sim.profile_graphs
    kernel_times: dict[str, list[float]] = {}
    ops: dict[str, list[int]] = {}
    for rep in range(steps + 1):
        for stage, graph, n_ops in graphs:
            t0 = time.perf_counter()
            wp.capture_launch(graph)
            if rep > 0:
                kernel_times.setdefault(stage, []).append((time.perf_counter() - t0) * 1e3)
                ops.setdefault(stage, []).append(n_ops)
    ktotal = sum(sum(v) for v in kernel_times.values())
    lines += [
        "",
        "Kernels per stage, replayed from one CPU graph per stage (no Python launch cost; ~1 us per graph",
        "launch included); ops = graph operations (kernel launches + memsets) per call:",
        f"{'stage':<32}{'calls':>8}{'ops/call':>10}{'total [ms]':>12}{'per call [ms]':>15}{'share':>8}",
    ]
    for stage, v in sorted(kernel_times.items(), key=lambda kv: -sum(kv[1])):
        lines.append(
            f"{stage:<32}{len(v):>8}{max(ops[stage]):>10}{sum(v):>12.2f}{sum(v) / len(v):>15.3f}{sum(v) / ktotal:>8.1%}"
        )
    per_policy = sum(sum(o) for o in ops.values()) / steps
    dec = sim.config.decimation
    # The stages of _physics_step run decimation times per policy step, the others once.
    physics = sum(sum(o) for o in ops.values() if len(o) == dec * steps) / (dec * steps)
    lines.append(
        f"{'total':<32}{'':>8}{per_policy:>10.0f}{ktotal:>12.2f}   "
        f"(graph ops per policy step {per_policy:.0f}, per physics step {physics:.0f})"
    )
    # What Rollout.step runs: the whole policy step as one CPU graph (when cpu_graph is on).
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(steps):
            sim.step()
        wp.synchronize_device(dev)
        best = min(best, time.perf_counter() - t0)
    rate = steps * world_count / best
    how = "one CPU graph replay" if sim.config.cpu_graph else "uncaptured"
    lines.append(
        f"Rollout.step ({how}): {best / steps * 1e3:.3f} ms per policy step, {rate:,.0f} env-steps/s, "
        f"{rate * dec:,.0f} world-steps/s (best of 3 x {steps})"
    )
    return "\n".join(lines)


def integrator_solver(sim: Rollout) -> str:
    """The dynamics path a rollout's physics steps take ('dense' or 'tree')."""
    from robotmdm.kernels.integrator import resolve_solver

    return resolve_solver(sim.config.solver, sim.device)
