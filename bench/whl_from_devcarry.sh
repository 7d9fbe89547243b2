#!/bin/bash
# .whl for the torch-only GPU calls (bench/gpu_train_mdm.sh, gpu_generator.sh, gpu_sampling_timing.sh): the mujoco,
# mujoco-core and trimesh wheels that `dataset build` needs on the lent machine (torch is there; warp and newton are
# not needed), taken from the .devcarry bundle instead of downloaded. About 10 MB; carry [".whl", ".gpu/texts.npz"];
# bench/gpu_env.sh installs them there.
#
#   bash bench/whl_from_devcarry.sh        # repository root; needs .devcarry/p*/chunk.* (shared/device/pack.py)
set -euo pipefail
ls .devcarry/p*/chunk.* > /dev/null 2>&1 || { echo "no .devcarry/p*/chunk.* parts here (run pack.py first)"; exit 2; }
mkdir -p .whl
# The parts in order are one tar: stream it, keeping only the three wheels.
cat $(ls .devcarry/p*/chunk.* | sort) | tar -xf - -C .whl --wildcards 'mujoco-[0-9]*.whl' 'mujoco_core-[0-9]*.whl' \
  'trimesh-[0-9]*.whl'
ls -la .whl
