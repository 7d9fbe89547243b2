"""Domain randomisation, in one place (DESIGN.md stage 1: masses, friction, disturbance forces,
actuator models). Every distribution is written where it is sampled.

Each world owns two counter-based random streams, seeded once as ``wp.rand_init(seed, worldid)``
(resets) and ``wp.rand_init(seed, world_count + worldid)`` (pushes); the stream state is stored
back after every draw, so a world's samples depend only on the seed, its id and how often it has
been reset or pushed -- never on the other worlds or on the device.

Parameters are resampled per world at reset (:meth:`DomainRandomization.resample`), straight
into the per-world fields of kernels/sim_model.py's Model (nominal MJCF value x scale, + offset).
Pushes are sampled while stepping (:meth:`DomainRandomization.apply_pushes`), once per physics step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from robotmdm.kernels.warp_util import launch

wp.set_module_options({"enable_backward": False})


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the randomised quantities (uniform unless stated)."""

    enabled: bool = True
    """Sample the ranges below; False keeps every world at the nominal MJCF values."""
    mass_scale: tuple[float, float] = (0.9, 1.1)
    """Per-body mass (and rotational inertia) scale."""
    com_offset: float = 0.01
    """Per-body centre-of-mass offset, each axis U(-x, x) [m]."""
    root_com_offset: float = 0.02
    """Torso centre-of-mass offset, each axis U(-x, x) [m]."""
    friction: tuple[float, float] = (0.4, 1.0)
    """Floor friction coefficient."""
    kp_scale: tuple[float, float] = (0.9, 1.1)
    """Per-joint PD stiffness scale."""
    kd_scale: tuple[float, float] = (0.9, 1.1)
    """Per-joint PD damping scale."""
    torque_limit_scale: tuple[float, float] = (0.9, 1.1)
    """Per-joint torque-limit scale."""
    max_action_delay: int = 1
    """Action delay in physics steps, U{0, ..., max} (0 disables)."""
    push: bool = True
    """Random pushes on the root."""
    push_interval: float = 4.0
    """Mean time between pushes [s]; the waiting time is exponential (a Poisson process)."""
    push_force: tuple[float, float] = (10.0, 50.0)
    """Push force magnitude [N], horizontal, uniform direction."""
    push_duration: tuple[float, float] = (0.05, 0.2)
    """Push duration [s]."""


@wp.kernel
def init_rng_kernel(
    # Inputs:
    seed: int,
    world_count: int,
    # Outputs:
    rng_out: wp.array(dtype=wp.uint32),
    push_rng_out: wp.array(dtype=wp.uint32),
):
    worldid = wp.tid()
    rng_out[worldid] = wp.rand_init(seed, worldid)
    push_rng_out[worldid] = wp.rand_init(seed, world_count + worldid)


@wp.kernel
def resample_kernel(
    # Inputs:
    world_mask: wp.array(dtype=wp.int32),
    enabled: int,
    mass_lo: float,
    mass_hi: float,
    com_offset: float,
    root_com_offset: float,
    friction_lo: float,
    friction_hi: float,
    kp_lo: float,
    kp_hi: float,
    kd_lo: float,
    kd_hi: float,
    tau_lo: float,
    tau_hi: float,
    max_delay: int,
    push_enabled: int,
    push_interval: float,
    # Model (nominal, from the MJCF):
    nominal_mass: wp.array(dtype=wp.float32),
    nominal_com: wp.array(dtype=wp.vec3),
    nominal_inertia: wp.array(dtype=wp.vec3),
    nominal_friction: wp.array(dtype=wp.float32),
    nominal_kp: wp.array(dtype=wp.float32),
    nominal_kd: wp.array(dtype=wp.float32),
    nominal_tau: wp.array(dtype=wp.float32),
    # State in/out:
    rng_io: wp.array(dtype=wp.uint32),
    push_rng_io: wp.array(dtype=wp.uint32),
    # Outputs (randomised model fields, leading world dimension):
    body_mass_out: wp.array2d(dtype=wp.float32),
    body_com_out: wp.array2d(dtype=wp.vec3),
    body_inertia_out: wp.array2d(dtype=wp.vec3),
    shape_friction_out: wp.array2d(dtype=wp.float32),
    actuator_kp_out: wp.array2d(dtype=wp.float32),
    actuator_kd_out: wp.array2d(dtype=wp.float32),
    actuator_torque_limit_out: wp.array2d(dtype=wp.float32),
    action_delay_steps_out: wp.array(dtype=wp.int32),
    push_timer_out: wp.array(dtype=wp.float32),
    push_left_out: wp.array(dtype=wp.float32),
):
    """One thread per world; only worlds with world_mask != 0 are resampled.

    With enabled == 0 the world gets the nominal values (and no delay, no pushes).
    """
    worldid = wp.tid()
    if world_mask[worldid] == 0:
        return
    push_left_out[worldid] = 0.0
    push_timer_out[worldid] = 1.0e30
    on = enabled != 0
    state = rng_io[worldid]
    for b in range(body_mass_out.shape[1]):
        # Body mass and rotational inertia: x U(0.9, 1.1), the same factor for both.
        scale = 1.0
        offset = wp.vec3(0.0)
        if on:
            scale = wp.randf(state, mass_lo, mass_hi)
            # CoM offset in the body frame: each axis U(-0.01, 0.01) m (torso: U(-0.02, 0.02) m).
            r = com_offset
            if b == 0:
                r = root_com_offset
            offset = wp.vec3(wp.randf(state, -r, r), wp.randf(state, -r, r), wp.randf(state, -r, r))
        body_mass_out[worldid, b] = nominal_mass[b] * scale
        body_inertia_out[worldid, b] = nominal_inertia[b] * scale
        body_com_out[worldid, b] = nominal_com[b] + offset
    for j in range(actuator_kp_out.shape[1]):
        kp_scale = 1.0
        kd_scale = 1.0
        tau_scale = 1.0
        if on:
            # Actuator model: kp x U(0.9, 1.1), kd x U(0.9, 1.1), torque limit x U(0.9, 1.1), per joint.
            kp_scale = wp.randf(state, kp_lo, kp_hi)
            kd_scale = wp.randf(state, kd_lo, kd_hi)
            tau_scale = wp.randf(state, tau_lo, tau_hi)
        actuator_kp_out[worldid, j] = nominal_kp[j] * kp_scale
        actuator_kd_out[worldid, j] = nominal_kd[j] * kd_scale
        actuator_torque_limit_out[worldid, j] = nominal_tau[j] * tau_scale
    delay = int(0)
    if on:
        # Floor friction: =U(0.4, 1.0), the same for every shape of the world.
        mu = wp.randf(state, friction_lo, friction_hi)
        for s in range(shape_friction_out.shape[1]):
            shape_friction_out[worldid, s] = mu
        # Action delay: =U{0, ..., max_delay} physics steps.
        delay = int(wp.randu(state) % wp.uint32(max_delay + 1))
    else:
        for s in range(shape_friction_out.shape[1]):
            shape_friction_out[worldid, s] = nominal_friction[s]
    action_delay_steps_out[worldid] = delay
    rng_io[worldid] = state
    if on and push_enabled != 0:
        # First push after an exponential waiting time with mean push_interval (Poisson process).
        pstate = push_rng_io[worldid]
        push_timer_out[worldid] = -push_interval * wp.log(wp.max(1.0 - wp.randf(pstate), 1.0e-7))
        push_rng_io[worldid] = pstate


@wp.func
def push_world(
    worldid: int,
    # Inputs:
    dt: float,
    push_interval: float,
    force_lo: float,
    force_hi: float,
    duration_lo: float,
    duration_hi: float,
    root_body: int,
    # State in/out:
    push_rng_io: wp.array(dtype=wp.uint32),
    push_timer_io: wp.array(dtype=wp.float32),
    push_left_io: wp.array(dtype=wp.float32),
    push_force_io: wp.array(dtype=wp.vec3),
    push_count_io: wp.array(dtype=wp.int32),
    # Outputs:
    body_f_ext_out: wp.array2d(dtype=wp.spatial_vector),
):
    """Count down to the next push of world ``worldid``, start it, apply it while it lasts.

    The push is a force at the root's frame origin (zero torque about it), world frame.
    """
    timer = push_timer_io[worldid] - dt
    if timer <= 0.0:
        state = push_rng_io[worldid]
        # Push direction: horizontal, angle U(0, 2 pi); magnitude U(10, 50) N; duration U(0.05, 0.2) s.
        angle = wp.randf(state, 0.0, 2.0 * wp.pi)
        magnitude = wp.randf(state, force_lo, force_hi)
        push_force_io[worldid] = wp.vec3(magnitude * wp.cos(angle), magnitude * wp.sin(angle), 0.0)
        push_left_io[worldid] = wp.randf(state, duration_lo, duration_hi)
        # Next push: exponential waiting time with mean push_interval.
        timer = -push_interval * wp.log(wp.max(1.0 - wp.randf(state), 1.0e-7))
        push_rng_io[worldid] = state
        push_count_io[worldid] = push_count_io[worldid] + 1
    push_timer_io[worldid] = timer
    left = push_left_io[worldid]
    if left > 0.0:
        f = push_force_io[worldid]
        wp.atomic_add(body_f_ext_out, worldid, root_body, wp.spatial_vector(f, wp.vec3(0.0)))
        push_left_io[worldid] = left - dt


@wp.kernel
def push_kernel(
    # Inputs:
    dt: float,
    push_interval: float,
    force_lo: float,
    force_hi: float,
    duration_lo: float,
    duration_hi: float,
    root_body: int,
    # State in/out:
    push_rng_io: wp.array(dtype=wp.uint32),
    push_timer_io: wp.array(dtype=wp.float32),
    push_left_io: wp.array(dtype=wp.float32),
    push_force_io: wp.array(dtype=wp.vec3),
    push_count_io: wp.array(dtype=wp.int32),
    # Outputs:
    body_f_ext_out: wp.array2d(dtype=wp.spatial_vector),
):
    """One thread per world: :func:`push_world`."""
    worldid = wp.tid()
    push_world(
        worldid, dt, push_interval, force_lo, force_hi, duration_lo, duration_hi, root_body, push_rng_io, push_timer_io,
        push_left_io, push_force_io, push_count_io, body_f_ext_out,
    )  # fmt: skip


class DomainRandomization:
    """Per-world randomisation of a :class:`robotmdm.kernels.sim_model.Model`, on its device.

    ``resample(mask)`` overwrites the randomised model fields of the masked worlds in place
    (``body_mass``, ``body_com``, ``body_inertia``, ``shape_friction``, ``actuator_kp``,
    ``actuator_kd``, ``actuator_torque_limit``, ``action_delay_steps``), so CUDA graphs that read
    them stay valid.
    """

    def __init__(self, robot, model, config: RandomizationConfig | None = None, seed: int = 0):
        self.robot = robot
        self.model = model
        self.config = config or RandomizationConfig()
        if self.config.enabled and self.config.max_action_delay > model.max_action_delay:
            raise ValueError(
                f"max_action_delay {self.config.max_action_delay} > model.max_action_delay "
                f"{model.max_action_delay}: build the model with a deeper delay buffer"
            )
        self.world_count = W = int(model.world_count)
        self.seed = int(seed)
        self.device = d = model.device
        f32 = lambda x, dt=wp.float32: wp.array(np.ascontiguousarray(x, dtype=np.float32), dtype=dt, device=d)
        self.nominal_mass = f32(robot.body_mass)
        self.nominal_com = f32(robot.body_com, wp.vec3)
        self.nominal_inertia = f32(robot.body_inertia, wp.vec3)
        self.nominal_friction = f32(robot.shape_friction)
        self.nominal_kp = f32(robot.actuator_kp)
        self.nominal_kd = f32(robot.actuator_kd)
        self.nominal_tau = f32(robot.actuator_torque_limit)
        self.rng = wp.zeros(W, dtype=wp.uint32, device=d)
        """Reset stream state, shape (world_count,)."""
        self.push_rng = wp.zeros(W, dtype=wp.uint32, device=d)
        """Push stream state, shape (world_count,)."""
        self.push_timer = wp.full(W, 1.0e30, dtype=wp.float32, device=d)
        """Time to the next push [s], shape (world_count,)."""
        self.push_left = wp.zeros(W, dtype=wp.float32, device=d)
        """Remaining duration of the current push [s], shape (world_count,)."""
        self.push_force = wp.zeros(W, dtype=wp.vec3, device=d)
        """Force of the current push [N], world frame, shape (world_count,)."""
        self.push_count = wp.zeros(W, dtype=wp.int32, device=d)
        """Pushes started since construction, shape (world_count,)."""
        launch(init_rng_kernel, dim=W, inputs=[self.seed, W], outputs=[self.rng, self.push_rng], device=d)

    def resample(self, world_mask: wp.array) -> None:
        """Draw new parameters for the worlds where world_mask (W,) int32 is non-zero."""
        c, m = self.config, self.model
        launch(
            resample_kernel,
            dim=self.world_count,
            inputs=[
                world_mask,
                int(c.enabled),
                c.mass_scale[0],
                c.mass_scale[1],
                c.com_offset,
                c.root_com_offset,
                c.friction[0],
                c.friction[1],
                c.kp_scale[0],
                c.kp_scale[1],
                c.kd_scale[0],
                c.kd_scale[1],
                c.torque_limit_scale[0],
                c.torque_limit_scale[1],
                int(c.max_action_delay),
                int(c.push),
                c.push_interval,
                self.nominal_mass,
                self.nominal_com,
                self.nominal_inertia,
                self.nominal_friction,
                self.nominal_kp,
                self.nominal_kd,
                self.nominal_tau,
                self.rng,
                self.push_rng,
            ],
            outputs=[
                m.body_mass,
                m.body_com,
                m.body_inertia,
                m.shape_friction,
                m.actuator_kp,
                m.actuator_kd,
                m.actuator_torque_limit,
                m.action_delay_steps,
                self.push_timer,
                self.push_left,
            ],
            device=self.device,
        )

    def apply_pushes(self, body_f_ext: wp.array, dt: float) -> None:
        """Advance the push timers by dt and add the active pushes to body_f_ext (W, B)."""
        c = self.config
        if not (c.enabled and c.push):
            return
        launch(
            push_kernel,
            dim=self.world_count,
            inputs=[
                float(dt),
                c.push_interval,
                c.push_force[0],
                c.push_force[1],
                c.push_duration[0],
                c.push_duration[1],
                0,
                self.push_rng,
                self.push_timer,
                self.push_left,
                self.push_force,
                self.push_count,
            ],
            outputs=[body_f_ext],
            device=self.device,
        )

    def numpy(self) -> dict[str, np.ndarray]:
        """Host copies of the randomised model fields and push timers (tests, statistics)."""
        m = self.model
        out = {
            n: getattr(m, n).numpy().copy()
            for n in (
                "body_mass",
                "body_com",
                "body_inertia",
                "shape_friction",
                "actuator_kp",
                "actuator_kd",
                "actuator_torque_limit",
                "action_delay_steps",
            )
        }
        out["push_timer"] = self.push_timer.numpy().copy()
        return out
