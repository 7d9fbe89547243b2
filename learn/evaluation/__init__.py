"""Evaluation of generated motions (DESIGN.md, Tables 2 and 3, Fig. 3).

* ``evaluator``: the contrastive text/motion evaluator behind the HumanML3D-style metrics;
* ``metrics``: R-precision, FID, MultiModal distance, Diversity, MultiModality;
* ``table2``: Table 2 (Dataset, MDM, PhysDiff, RobotMDM, with 95 % intervals).

Imports: robot, kernels, the shared ``learn`` modules, ``learn.rl`` and ``learn.diffusion``.
"""
