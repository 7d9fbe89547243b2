"""Model / State / Control of the Warp simulator (newton-like split).

* :class:`Model` holds everything that does not change during a rollout. Every field that domain
  randomisation may change has a leading world dimension ``W`` (shape ``(W, ...)``); kernels read
  it as ``field[worldid % field.shape[0]]``, so a randomised field may also be given with a leading
  dimension of 1 (shared by all worlds). Randomise by overwriting the arrays in place
  (``model.body_mass.assign(np_array)``): never replace an array while a CUDA graph that uses it
  is alive.
* :class:`State` is the dynamic state of ``W`` worlds (generalised coordinates and velocities) plus
  the body kinematics derived from them and the per-body external wrench input. Two states are
  stepped ``state_in -> state_out`` and swapped (see :func:`robotmdm.kernels.integrator.step`).
* :class:`Control` holds the actuator inputs (joint position targets), generalised applied forces
  and the action-delay ring buffer. It is not swapped.

Index conventions (see ``robot/description.py``): body 0 is the floating root (torso); hinge ``j``
moves body ``j + 1``; parents have smaller indices than their children. Generalised velocity
``qd`` has ``dof_count = 6 + joint_count`` entries in MuJoCo's free-joint convention:
``qd[0:3]`` = world-frame linear velocity of the root frame origin [m/s], ``qd[3:6]`` = root
angular velocity in the root body frame [rad/s], ``qd[6:]`` = hinge rates [rad/s]. Generalised
forces are dual: ``[0:3]`` world force at the root origin [N], ``[3:6]`` torque in the root body
frame [N m], ``[6:]`` joint torques [N m].

Spatial conventions (shared with ``kernels/contact.py``): ``body_q`` is the body frame's world
transform (``wp.transform``: position, quaternion x y z w). ``body_qd`` is a ``wp.spatial_vector``
(linear, angular): the world-frame velocity of the body frame origin [m/s] and the world-frame
angular velocity [rad/s]. ``body_f_ext`` is a ``wp.spatial_vector`` (force, torque): world-frame
force [N] and world-frame torque about the body frame origin [N m].

Quaternions in Warp arrays are (x, y, z, w); numpy / motion files use (w, x, y, z): convert with
``robotmdm.kernels.warp_util.wxyz_to_xyzw`` / ``xyzw_to_wxyz``.

Only float32 is supported (``dtype`` is checked).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import resolve_device, wxyz_to_xyzw
from robotmdm.robot.description import RobotDescription
from robotmdm.robot.errors import InputError

ROOT_DOF_COUNT = 6
"""Generalised velocity entries of the free root joint (3 linear, 3 angular)."""


class Model:
    """Static and randomisable simulation parameters of ``world_count`` copies of one robot.

    Built by :func:`build_model`. Shapes: ``W`` = world_count, ``B`` = body_count,
    ``J`` = joint_count, ``D`` = dof_count = 6 + J, ``S`` = shape_count.
    """

    def __init__(self):
        self.device: wp.context.Device | None = None
        """Warp device of every array."""
        self.world_count: int = 0
        """Number of simulated worlds W."""
        self.body_count: int = 0
        """Number of bodies B (root included)."""
        self.joint_count: int = 0
        """Number of hinge joints J (= actuators)."""
        self.dof_count: int = 0
        """Generalised velocity size D = 6 + J."""
        self.shape_count: int = 0
        """Number of collision shapes S."""

        # --- static tree and frames ---------------------------------------------------------
        self.body_parent: wp.array | None = None
        """Parent body index (-1 for the root), shape (B,), int32."""
        self.body_pos: wp.array | None = None
        """Body frame origin in the parent frame at q = 0 [m], shape (B,), vec3."""
        self.body_quat: wp.array | None = None
        """Body frame orientation in the parent frame at q = 0 (x, y, z, w), shape (B,), quat."""
        self.joint_axis: wp.array | None = None
        """Hinge axis in the child body frame (unit), shape (J,), vec3."""
        self.joint_anchor: wp.array | None = None
        """Hinge anchor point in the child body frame [m], shape (J,), vec3."""
        self.joint_lower: wp.array | None = None
        """Lower joint limit [rad], shape (J,), float32."""
        self.joint_upper: wp.array | None = None
        """Upper joint limit [rad], shape (J,), float32."""
        self.shape_body: wp.array | None = None
        """Body of each collision shape, shape (S,), int32."""
        self.shape_type: wp.array | None = None
        """GEOM_SPHERE / GEOM_CAPSULE / GEOM_BOX (robot.description), shape (S,), int32."""
        self.shape_transform: wp.array | None = None
        """Shape frame in its body frame (capsules along local z), shape (S,), transform."""
        self.shape_size: wp.array | None = None
        """Sphere (r, 0, 0); capsule (r, half length, 0); box half extents [m], shape (S,), vec3."""

        # --- randomisable (leading world dimension) ----------------------------------------
        self.gravity: wp.array | None = None
        """Gravity acceleration in the world frame [m/s^2], shape (W,), vec3 (MJCF: (0, 0, -9.81))."""
        self.body_mass: wp.array | None = None
        """Body masses [kg], shape (W, B), float32."""
        self.body_com: wp.array | None = None
        """Centre of mass in the body frame [m], shape (W, B), vec3 (numpy view (W, B, 3))."""
        self.body_inertia: wp.array | None = None
        """Principal moments of inertia about the CoM [kg m^2], shape (W, B), vec3."""
        self.body_iquat: wp.array | None = None
        """Principal inertia frame in the body frame (x, y, z, w), shape (W, B), quat."""
        self.shape_friction: wp.array | None = None
        """Sliding friction coefficient of each shape [-], shape (W, S), float32."""
        self.joint_damping: wp.array | None = None
        """Viscous joint damping [N m s/rad], shape (W, J), float32 (implicit in the integrator)."""
        self.joint_armature: wp.array | None = None
        """Reflected rotor inertia added to the mass-matrix diagonal [kg m^2], shape (W, J)."""
        self.actuator_kp: wp.array | None = None
        """PD position gain [N m/rad], shape (W, J), float32."""
        self.actuator_kd: wp.array | None = None
        """PD velocity gain [N m s/rad], shape (W, J), float32 (implicit in the integrator)."""
        self.actuator_torque_limit: wp.array | None = None
        """Peak torque tau_peak of the torque-speed envelope [N m], shape (W, J), float32."""
        self.actuator_max_speed: wp.array | None = None
        """No-load speed of the torque-speed envelope [rad/s], shape (W, J), float32."""
        self.action_delay_steps: wp.array | None = None
        """Actuation delay in physics steps, 0..max_action_delay, shape (W,), int32."""

        # --- scalars --------------------------------------------------------------------------
        self.max_action_delay: int = 0
        """Largest supported action delay [physics steps]; the ring buffer holds this + 1 targets."""
        self.joint_limit_ke: float = 0.0
        """Joint-limit penalty stiffness [N m/rad] (one-sided, integrated implicitly)."""
        self.joint_limit_kd: float = 0.0
        """Joint-limit penalty damping [N m s/rad] (active only beyond a limit, implicit)."""
        self.timestep: float = 0.0
        """The MJCF's physics timestep [s] (a default; step() takes dt explicitly)."""

        # --- dynamics scratch (one set per model: step one state pair per model at a time) ------
        # Indexed with the world LAST (world_minor): coalesced on CUDA, contiguous per world on CPU.
        self.scratch_mass: wp.array | None = None
        """Scratch: M(q), then the Cholesky factor of the implicit system matrix, shape (D, D, W)."""
        self.scratch_solution: wp.array | None = None
        """Scratch: right-hand side, then solution qdd of the implicit system, shape (D, W)."""
        self.scratch_dof_ang: wp.array | None = None
        """Scratch: angular part of the motion subspace of each dof (world), shape (D, W), vec3."""
        self.scratch_dof_lin: wp.array | None = None
        """Scratch: linear part of the motion subspace of each dof (at the root origin), (D, W)."""
        self.scratch_body_vec: wp.array | None = None
        """Scratch: per-body spatial work vectors, shape (B, 8, W), vec3."""
        self.scratch_body_mass: wp.array | None = None
        """Scratch: composite mass of each subtree [kg], shape (B, W)."""
        self.scratch_body_inertia: wp.array | None = None
        """Scratch: composite rotational inertia about the root origin, shape (B, W), mat33."""
        self.scratch_dof_kd: wp.array | None = None
        """Scratch: effective implicit velocity gain per hinge (kd + damping), shape (W, J)."""

    # ------------------------------------------------------------------------------------------
    def state(self) -> State:
        """A new State of W worlds in the standing keyframe, at rest."""
        return State(self)

    def control(self) -> Control:
        """A new Control: targets = standing keyframe joint positions, no applied forces."""
        return Control(self)


class State:
    """Dynamic state of W worlds. See the module docstring for frames and conventions."""

    def __init__(self, model: Model):
        W, B, J, D = model.world_count, model.body_count, model.joint_count, model.dof_count
        dev = model.device
        self.root_pos = wp.array(np.tile(model._default_root_pos, (W, 1)), dtype=wp.vec3, device=dev)
        """Root frame origin in the world [m], shape (W,), vec3 (= MuJoCo qpos[0:3])."""
        self.root_quat = wp.array(np.tile(model._default_root_quat_xyzw, (W, 1)), dtype=wp.quat, device=dev)
        """Root orientation (x, y, z, w), shape (W,), quat (= MuJoCo qpos[3:7] reordered)."""
        self.root_lin_vel = wp.zeros(W, dtype=wp.vec3, device=dev)
        """World-frame linear velocity of the root frame origin [m/s], shape (W,) (= qvel[0:3])."""
        self.root_ang_vel = wp.zeros(W, dtype=wp.vec3, device=dev)
        """Root angular velocity in the ROOT BODY frame [rad/s], shape (W,) (= qvel[3:6])."""
        self.joint_q = wp.array(np.tile(model._default_joint_pos, (W, 1)), dtype=wp.float32, device=dev)
        """Hinge angles [rad], shape (W, J)."""
        self.joint_qd = wp.zeros((W, J), dtype=wp.float32, device=dev)
        """Hinge rates [rad/s], shape (W, J)."""

        self.body_q = wp.zeros((W, B), dtype=wp.transform, device=dev)
        """Output of compute_body_kinematics: body frame world transforms, shape (W, B)."""
        self.body_qd = wp.zeros((W, B), dtype=wp.spatial_vector, device=dev)
        """Output of compute_body_kinematics: (linear velocity of the body frame origin [m/s],
        angular velocity [rad/s]), world frame, shape (W, B)."""
        self.body_com_world = wp.zeros((W, B), dtype=wp.vec3, device=dev)
        """Output of compute_body_kinematics: body CoM positions in the world [m], shape (W, B)."""

        self.body_f_ext = wp.zeros((W, B), dtype=wp.spatial_vector, device=dev)
        """Input: external wrench on each body, (force [N], torque about the BODY FRAME ORIGIN
        [N m]), world frame, shape (W, B). Filled by contact / disturbances between
        compute_body_kinematics and compute_dynamics_and_integrate; not cleared by step():
        call :meth:`clear_forces` before accumulating."""

        self.joint_tau = wp.zeros((W, J), dtype=wp.float32, device=dev)
        """Output of the step that produced this state: actuator torque applied [N m], (W, J)."""
        self.qacc = wp.zeros((W, D), dtype=wp.float32, device=dev)
        """Output: generalised acceleration of the step that produced this state (the implicit one;
        with dt = 0 it is MuJoCo's mj_forward qacc), [m/s^2, rad/s^2], shape (W, D)."""
        self.bias = wp.zeros((W, D), dtype=wp.float32, device=dev)
        """Output of the step that produced this state: bias force of that step's input state
        (Coriolis, centrifugal, gravity, joint damping, minus the projected external wrenches;
        M qacc = tau - bias explicitly), shape (W, D)."""

    def clear_forces(self) -> None:
        """Zero the external body wrenches (call once per step before accumulating)."""
        self.body_f_ext.zero_()

    def assign_from(self, other: State) -> None:
        """Copy the generalised state (pose, velocities) of ``other`` into this state."""
        for name in ("root_pos", "root_quat", "root_lin_vel", "root_ang_vel", "joint_q", "joint_qd"):
            wp.copy(getattr(self, name), getattr(other, name))


class Control:
    """Actuator inputs of W worlds."""

    def __init__(self, model: Model):
        W, D = model.world_count, model.dof_count
        dev = model.device
        target = np.tile(model._default_joint_pos, (W, 1)).astype(np.float32)
        self.joint_target = wp.array(target, dtype=wp.float32, device=dev)
        """Joint position targets of the PD actuators [rad], shape (W, J)."""
        self.dof_f_applied = wp.zeros((W, D), dtype=wp.float32, device=dev)
        """Extra generalised forces added every step (root: world force at the root origin [N],
        root-frame torque [N m]; hinges [N m]), shape (W, D). Zero by default."""
        K = model.max_action_delay + 1
        self.target_history = wp.array(np.repeat(target[:, None, :], K, axis=1), dtype=wp.float32, device=dev)
        """Ring buffer of past targets for the action delay [rad], shape (W, max_action_delay + 1, J)."""
        self.history_head = wp.zeros(W, dtype=wp.int32, device=dev)
        """Ring-buffer slot written by the next step, shape (W,), int32."""

    def reset_history(self) -> None:
        """Fill every world's delay buffer with its current joint_target (call after resets)."""
        from robotmdm.kernels.actuators import reset_target_history

        reset_target_history(self, None)


def world_minor(inner: tuple[int, ...], world_count: int, dtype, device) -> wp.array:
    """A zeroed array of shape (*inner, world_count), indexed ``a[..., worldid]``.

    One thread steps one world. On CUDA the world index is the fastest-varying address, so the 32
    threads of a warp (32 consecutive worlds) touch one 128-byte line per access (coalesced)
    instead of 32 lines. On the CPU a thread loops over its own world's data, so there the array
    is a transposed view of a world-major allocation: one world's entries stay contiguous.
    """
    dev = wp.get_device(device)
    if dev.is_cuda:
        return wp.zeros((*inner, world_count), dtype=dtype, device=dev)
    base = wp.zeros((world_count, *inner), dtype=dtype, device=dev)
    return base.transpose((*range(1, len(inner) + 1), 0))


def _per_world(x: np.ndarray, W: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    return np.ascontiguousarray(np.broadcast_to(x, (W,) + x.shape))


def build_model(
    robot: RobotDescription,
    world_count: int = 1,
    device=None,
    dtype=wp.float32,
    max_action_delay: int = 0,
    joint_limit_ke: float = 1000.0,
    joint_limit_kd: float = 2.0,
) -> Model:
    """Build the simulation Model of ``world_count`` copies of ``robot``.

    Args:
        robot: the description (``robot.description.load_robot()``).
        world_count: W, number of parallel worlds (>= 1).
        device: Warp device or name ('cpu', 'cuda:0'); None picks CUDA where present.
        dtype: scalar type; only ``wp.float32`` is supported.
        max_action_delay: ring-buffer depth of the action delay [physics steps]; the per-world
            delay ``model.action_delay_steps`` (initially 0) must stay <= this.
        joint_limit_ke: joint-limit penalty stiffness [N m/rad].
        joint_limit_kd: joint-limit penalty damping [N m s/rad].
    """
    if dtype != wp.float32:
        raise InputError(f"build_model: dtype {dtype} not supported (float32 only)")
    if world_count < 1:
        raise InputError(f"build_model: world_count must be >= 1, got {world_count}")
    if max_action_delay < 0:
        raise InputError(f"build_model: max_action_delay must be >= 0, got {max_action_delay}")
    dev = resolve_device(device)
    W, B, J, S = world_count, robot.body_count, robot.joint_count, robot.shape_count
    if np.any(robot.joint_body != np.arange(1, J + 1)) or np.any(robot.body_parent[1:] >= np.arange(1, B)):
        raise InputError(f"{robot.mjcf_path}: joint j must move body j + 1 and parents precede children")
    D = 6 + J
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)

    m = Model()
    m.device = dev
    m.world_count, m.body_count, m.joint_count, m.dof_count, m.shape_count = W, B, J, D, S
    m._default_root_pos = f32(robot.default_root_pos)
    m._default_root_quat_xyzw = f32(wxyz_to_xyzw(robot.default_root_quat))
    m._default_joint_pos = f32(robot.default_joint_pos)

    m.body_parent = wp.array(robot.body_parent.astype(np.int32), dtype=wp.int32, device=dev)
    m.body_pos = wp.array(f32(robot.body_pos), dtype=wp.vec3, device=dev)
    m.body_quat = wp.array(f32(wxyz_to_xyzw(robot.body_quat)), dtype=wp.quat, device=dev)
    m.joint_axis = wp.array(f32(robot.joint_axis), dtype=wp.vec3, device=dev)
    m.joint_anchor = wp.array(f32(robot.joint_pos), dtype=wp.vec3, device=dev)
    m.joint_lower = wp.array(f32(robot.joint_range[:, 0]), dtype=wp.float32, device=dev)
    m.joint_upper = wp.array(f32(robot.joint_range[:, 1]), dtype=wp.float32, device=dev)
    m.shape_body = wp.array(robot.shape_body.astype(np.int32), dtype=wp.int32, device=dev)
    m.shape_type = wp.array(robot.shape_type.astype(np.int32), dtype=wp.int32, device=dev)
    shape_tf = np.concatenate([robot.shape_pos, wxyz_to_xyzw(robot.shape_quat)], axis=-1)
    m.shape_transform = wp.array(f32(shape_tf), dtype=wp.transform, device=dev)
    m.shape_size = wp.array(f32(robot.shape_size), dtype=wp.vec3, device=dev)

    gravity = np.array([0.0, 0.0, -9.81])
    try:
        gravity = np.array(robot.mujoco_model().opt.gravity, dtype=np.float64)
    except Exception:  # pragma: no cover - mujoco is a dependency of the description anyway
        pass
    m.gravity = wp.array(_per_world(gravity, W), dtype=wp.vec3, device=dev)
    m.body_mass = wp.array(_per_world(robot.body_mass, W), dtype=wp.float32, device=dev)
    m.body_com = wp.array(_per_world(robot.body_com, W), dtype=wp.vec3, device=dev)
    m.body_inertia = wp.array(_per_world(robot.body_inertia, W), dtype=wp.vec3, device=dev)
    m.body_iquat = wp.array(_per_world(wxyz_to_xyzw(robot.body_iquat), W), dtype=wp.quat, device=dev)
    m.shape_friction = wp.array(_per_world(robot.shape_friction, W), dtype=wp.float32, device=dev)
    m.joint_damping = wp.array(_per_world(robot.joint_damping, W), dtype=wp.float32, device=dev)
    m.joint_armature = wp.array(_per_world(robot.joint_armature, W), dtype=wp.float32, device=dev)
    m.actuator_kp = wp.array(_per_world(robot.actuator_kp, W), dtype=wp.float32, device=dev)
    m.actuator_kd = wp.array(_per_world(robot.actuator_kd, W), dtype=wp.float32, device=dev)
    m.actuator_torque_limit = wp.array(_per_world(robot.actuator_torque_limit, W), dtype=wp.float32, device=dev)
    m.actuator_max_speed = wp.array(_per_world(robot.actuator_max_speed, W), dtype=wp.float32, device=dev)
    m.action_delay_steps = wp.zeros(W, dtype=wp.int32, device=dev)

    m.max_action_delay = int(max_action_delay)
    m.joint_limit_ke = float(joint_limit_ke)
    m.joint_limit_kd = float(joint_limit_kd)
    m.timestep = float(robot.timestep)

    m.scratch_mass = world_minor((D, D), W, wp.float32, dev)
    m.scratch_solution = world_minor((D,), W, wp.float32, dev)
    m.scratch_dof_ang = world_minor((D,), W, wp.vec3, dev)
    m.scratch_dof_lin = world_minor((D,), W, wp.vec3, dev)
    m.scratch_body_vec = world_minor((B, 8), W, wp.vec3, dev)
    m.scratch_body_mass = world_minor((B,), W, wp.float32, dev)
    m.scratch_body_inertia = world_minor((B,), W, wp.mat33, dev)
    m.scratch_dof_kd = wp.zeros((W, J), dtype=wp.float32, device=dev)
    return m
