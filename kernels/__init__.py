"""Warp kernels: kinematics, articulated dynamics, contact, actuators, self-collision, rollouts."""

import warp as _wp

# Module-load lines and the init banner would drown the CLI's own output; Warp's errors still show.
_wp.config.quiet = True
