"""The text-conditioned motion diffusion model and its physical alignment (DESIGN.md stages 3 and 4).

* ``text_encoder``: the frozen sentence encoder and its embedding cache;
* ``scheduler``: the DDPM noise schedule and sampler step (Eqs. 1-5);
* ``mdm``: the transformer denoiser p(M_d, d, c), its normaliser and EMA;
* ``train_mdm``: training with L_MDM (Eq. 6);
* ``generate``: sampling with classifier-free guidance;
* ``finetune``: RobotMDM, L = L_MDM - beta sum_t v(m_t) (Eq. 7);
* ``physdiff``: the PhysDiff baseline (one projection step through the tracking policy).

Imports: robot, kernels, the shared ``learn`` modules, and ``learn.rl`` (the critic of Eq. 7 and the
policy of PhysDiff).
"""
