#!/bin/bash
# .whl for the torch-only GPU calls (bench/gpu_train_mdm.sh, gpu_generator.sh, gpu_sampling_timing.sh): the mujoco,
# mujoco-core and trimesh wheels that `dataset build` needs on the lent machine (torch is there; warp and newton are
# not needed), taken from the .devcarry bundle instead of downloaded. About 10 MB; carry [".whl", ".gpu/texts.npz"].
#
#   bash bench/whl_from_devcarry.sh        # repository root; needs .devcarry/p*/chunk.* (shared/device/pack.py)
set -euo pipefail
ls .devcarry/p*/chunk.* > /dev/null 2>&1 || { echo "no .devcarry/p*/chunk.* parts here (run pack.py first)"; exit 2; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
cat $(ls .devcarry/p*/chunk.* | sort) > "$tmp/bundle.tar"
names=$(tar -tf "$tmp/bundle.tar" | grep -E '^(mujoco|mujoco_core|trimesh)-[0-9].*\.whl$' || true)
[ -n "$names" ] || { echo "the bundle holds no mujoco / trimesh wheels"; exit 2; }
mkdir -p .whl
# shellcheck disable=SC2086
tar -xf "$tmp/bundle.tar" -C .whl $names
ls -la .whl
