"""Warp kernels: kinematics, articulated dynamics, contact, actuators, self-collision, rollouts."""

import warp as _wp

# The init banner and the per-module load lines would drown the CLI's own output; Warp's
# warnings and errors still show.
_wp.config.quiet = True
if hasattr(_wp, "LOG_WARNING"):
    _wp.config.log_level = _wp.LOG_WARNING
