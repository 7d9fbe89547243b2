#!/bin/bash
# Two independent trainings side by side on the one card, one call (under the 10-minute limit):
#   bench/gpu_policy_broad.sh (issue 17: the tracking policy fine-tuned on the library, its augmented copies
#   and, with MOCAP=DIR, imported real mocap) and bench/gpu_generator.sh (issues 16 and 18: MDM continued,
#   RobotMDM fine-tuned against the adversarially trained critic, the paraphrase test).
# Neither result is a timing, so sharing the card costs only wall time; each script keeps to its own budget
# (END_S; MDM_MIN + FT_MIN + PARA_S). $OUT gets at most 8 files: policy.pt, mdm_shipped.pt,
# robotmdm_paper.pt, robotmdm_guided.pt, policy_logs.tgz, generator_logs.tgz (with paraphrase_gpu.json) and,
# with TIMELINE=1 or TABLE3=1, evals.tgz: TIMELINE=1 runs bench/gpu_timeline.sh PARTS=verified (issue 20's verified
# timeline tracking), TABLE3=1 bench/table3_protocols.py --plant-feet on the shipped MDM and RobotMDM (issue 16:
# T3_MOTIONS motions per model, default 2048, and as many 30-s episodes per protocol; its own dataset build
# unless T3_DS names one; budget
# T3_S, default 520 s; the JSON is saved after every row, RobotMDM's rows first; T3_ARGS adds flags, e.g.
# "--verified 16" with T3_MOTIONS=256: the verified best-of-16 rows; planting runs on one CPU core, ~0.05 s a motion).
# With ANCHOR_AB=C a second policy fine-tune runs beside the first on the same data with --anchor-coef C
# (issue 17: does the anchor keep the library?); its export comes back as policy_anchor.pt (8 files then).
# Needs the Warp parts installed in /tmp/site (docs/GPU.md) and .gpu/texts.npz.
# CPU rehearsal: see the two scripts' own rehearsal lines; both at once:
#   CLIPS=40 WORLDS=16 DEVICE=cpu WORKERS=2 END_S=150 DEV=cpu BATCH=4 MDM_MIN=0.3 FT_MIN=0.2 SAMPLES=1 \
#   PER_FAMILY=1 STEPS=4 PARA_S=300 TEXTS=runs/full_local/texts.npz OUT=/tmp/o bash bench/gpu_policy_and_generator.sh
set -u
OUT=${OUT:?set OUT}
mkdir -p "$OUT/p" "$OUT/g" /tmp/pkg
# The package for the jobs started from here (the sub-scripts set it up too, but not before TABLE3 needs it:
# session 14 lost its Table 3 job to "No module named robotmdm").
ln -sfn "$PWD" /tmp/pkg/robotmdm
export PYTHONPATH="${PYTHONPATH:+$PYTHONPATH:}/tmp/pkg:$PWD" PYTHONUNBUFFERED=1
t0=$(date +%s)
W=runs/broad OUT="$OUT/p" bash bench/gpu_policy_broad.sh > /tmp/policy_broad.log 2>&1 &
pp=$!
if [ -n "${ANCHOR_AB:-}" ]; then
  W=runs/broad_anchor SHARE_FROM=runs/broad ANCHOR="$ANCHOR_AB" OUT="$OUT/p/anchor" bash bench/gpu_policy_broad.sh \
    > /tmp/policy_anchor.log 2>&1 &
  pa=$!
fi
CLIPS=3600 OUT="$OUT/g" bash bench/gpu_generator.sh > /tmp/generator.log 2>&1 &
pg=$!
if [ -n "${TIMELINE:-}" ]; then  # issue 20: the verified timeline tracking beside them (fall rates, not timings)
  mkdir -p "$OUT/e"
  OUT="$OUT/e" PARTS=verified TLV_S="${TLV_S:-420}" bash bench/gpu_timeline.sh > /tmp/timeline.log 2>&1 &
  pt=$!
fi
if [ -n "${TABLE3:-}" ]; then  # issue 16: the shipped generators as sampled and planted (fall rates, not timings)
  mkdir -p "$OUT/e"
  T3_DS=${T3_DS:-runs/t3/dataset}  # built here unless it exists (the full config's library: the caption cache's)
  ( { [ -f "$T3_DS/manifest.json" ] || python cli.py dataset build --out "$T3_DS" --clips 3600 --seed 0 --workers 4 --quiet; } &&
    timeout "${T3_S:-520}" python bench/table3_protocols.py --dataset "$T3_DS" --texts "${TEXTS:-.gpu/texts.npz}" \
      --no-encoder --device "${DEV:-cuda}" --motions "${T3_MOTIONS:-2048}" --episodes "${T3_MOTIONS:-2048}" --seconds 30 \
      --models "RobotMDM=checkpoints/robotmdm.pt" "MDM=checkpoints/mdm.pt" --critic checkpoints/critic.pt \
      --protocols first_frame/nominal random_frame/nominal random_frame/randomised --plant-feet --seed 1 \
      ${T3_ARGS:-} --out "$OUT/e/table3_plant_gpu.json" ) > /tmp/table3.log 2>&1 &
  p3=$!
fi
wait $pp
echo "policy: exit $? after $(($(date +%s) - t0)) s"
if [ -n "${pa:-}" ]; then
  wait $pa
  echo "policy (anchor $ANCHOR_AB): exit $? after $(($(date +%s) - t0)) s"
  cp /tmp/policy_anchor.log "$OUT/p/anchor/"
  [ -f "$OUT/p/anchor/policy.pt" ] && mv "$OUT/p/anchor/policy.pt" "$OUT/policy_anchor.pt"
fi
wait $pg
echo "generator: exit $? after $(($(date +%s) - t0)) s"
if [ -n "${pt:-}" ]; then
  wait $pt
  echo "timeline: exit $? after $(($(date +%s) - t0)) s"
  cp /tmp/timeline.log "$OUT/e/"
  tail -8 /tmp/timeline.log
fi
if [ -n "${p3:-}" ]; then
  wait $p3
  echo "table3: exit $? after $(($(date +%s) - t0)) s"
  cp /tmp/table3.log "$OUT/e/"
  tail -16 /tmp/table3.log
fi
[ -d "$OUT/e" ] && tar czf "$OUT/evals.tgz" -C "$OUT/e" . && rm -rf "$OUT/e"
cp /tmp/policy_broad.log "$OUT/p/"
cp /tmp/generator.log "$OUT/g/"
[ -f "$OUT/p/policy.pt" ] && mv "$OUT/p/policy.pt" "$OUT/"
for f in mdm_shipped.pt robotmdm_paper.pt robotmdm_guided.pt; do [ -f "$OUT/g/$f" ] && mv "$OUT/g/$f" "$OUT/"; done
tar czf "$OUT/policy_logs.tgz" -C "$OUT/p" . && rm -rf "$OUT/p"
tar czf "$OUT/generator_logs.tgz.tmp" -C "$OUT/g" . && rm -rf "$OUT/g" && mv "$OUT/generator_logs.tgz.tmp" "$OUT/generator_logs.tgz"
tail -5 /tmp/policy_broad.log
tail -14 /tmp/generator.log
ls -la "$OUT"
