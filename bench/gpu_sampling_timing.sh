#!/bin/bash
# Issue 20's timing target alone, in one short torch-only call (about 2 min on the card; carry [".whl", ".gpu"]):
# the 60-s 6-segment timeline, 50 steps, batch 1, target <= 3 s on one H100 (bench/timeline.py --timing-only: the
# seam statistics need Warp and are skipped). The dataset is built only for its test captions (mujoco from the
# carried .whl wheels). Writes $OUT/timeline_timing.json and $OUT/timeline_timing.log.
# CPU rehearsal: DEV=cpu TL_N=1 STEPS=4 TEXTS=runs/full_local/texts.npz DS=runs/full_local/dataset OUT=/tmp/o \
#   bash bench/gpu_sampling_timing.sh
set -u
OUT=${OUT:?set OUT}
DEV=${DEV:-cuda}
DS=${DS:-runs/full/dataset}
TEXTS=${TEXTS:-.gpu/texts.npz}
mkdir -p "$OUT"
. bench/gpu_env.sh  # the package link, PYTHONPATH, the card's name, carried .whl wheels
[ -f "$DS/manifest.json" ] || python cli.py dataset build --out "$DS" --clips 3600 --seed 0 --workers "$(nproc)" --quiet
python bench/timeline.py --dataset "$DS" --texts "$TEXTS" --device "$DEV" --timelines "${TL_N:-4}" \
  --methods blend,blend@1 --timing-only ${STEPS:+--steps "$STEPS"} --out "$OUT/timeline_timing.json" \
  2>&1 | tee "$OUT/timeline_timing.log" | tail -4
if [ "${GEN:-1}" != 0 ]; then
  python bench/generate.py --half --repeats 3 --out "$OUT/generate_gpu.json" 2>&1 | tee "$OUT/generate_gpu.log" | tail -8
fi
