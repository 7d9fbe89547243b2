"""The application layer: orchestration that spans the subsystems, one module per user task.

* ``pipeline``: every stage of the paper in order, into one resumable run folder;
* ``demo``: ``robotmdm demo`` (generate, track, compare, export for one prompt);
* ``compare``: MDM vs RobotMDM for one prompt, kinematic and simulated, and ``render --sim``;
* ``export``: slim fp16 copies of the models that ship.

Imports: anything below it (robot, kernels, render, learn.*); nothing below imports it. ``cli.py`` is
the only module above it.
"""
