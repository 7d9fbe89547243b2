#!/usr/bin/env bash
# Two fine-tunes side by side on one card (issue 17), then both evaluated on the same sets in the same call.
# Arm a and arm b are bench/gpu_policy_broad.sh with the same settings (POLICY_INIT, AUG_ARGS, ANCHOR, MOCAP_SHARE,
# GRAPH_ACT, END_S, ...: whatever the environment holds) but their own mocap lists, MOCAP_A and MOCAP_B; arm b
# trains on arm a's library and augmented copies (SHARE_FROM), so the two differ only in the mocap. Afterwards
# bench/tracking_real.py tracks the warm start (POLICY_INIT) and both arms on EVAL_SETS (its --sets syntax; 5-s
# episodes from the first frame, EPISODES each, on the nominal robot). $OUT returns at most 8 files, so everything
# goes into one tarball: $OUT/arms.tgz (a/ and b/: each arm's policy.pt, progress.csv, timing.txt, train.log;
# tracking_real.json, the logs).
#
#   MOCAP_A="runs/cmu_sets/train/dataset runs/deepmimic" MOCAP_B="runs/flat/cmu_train runs/flat/deepmimic" \
#       EVAL_SETS="heldout=runs/cmu_sets/heldout/dataset" OUT=$OUT bash bench/gpu_policy_arms.sh
# CPU rehearsal: CLIPS=40 WORLDS=16 DEVICE=cpu WORKERS=2 END_S=150 EVAL_DEVICE=cpu EPISODES=16 ... (the same)
set -uo pipefail
: "${OUT:?set OUT}" "${MOCAP_A:?set MOCAP_A}" "${MOCAP_B:?set MOCAP_B}" "${EVAL_SETS:?set EVAL_SETS}"
ARMS=${ARMS_DIR:-runs/arms}
T=/tmp/arms_out
rm -rf "$T" "$ARMS" && mkdir -p "$T/a" "$T/b" "$ARMS"
W=$ARMS/a OUT=$T/a MOCAP=$MOCAP_A bash bench/gpu_policy_broad.sh > "$T/a.log" 2>&1 &
A=$!
W=$ARMS/b OUT=$T/b MOCAP=$MOCAP_B SHARE_FROM=$ARMS/a bash bench/gpu_policy_broad.sh > "$T/b.log" 2>&1
RC_B=$?
wait $A
RC_A=$?
echo "arm a exit $RC_A, arm b exit $RC_B" | tee "$T/arms.txt"
POL=()
for arm in a b; do [ -f "$T/$arm/policy.pt" ] && POL+=("$arm=$T/$arm/policy.pt"); done
read -r -a SETS <<< "$EVAL_SETS"
python bench/tracking_real.py --policies init="${POLICY_INIT:-checkpoints/policy.pt}" "${POL[@]}" --sets "${SETS[@]}" \
    --episodes "${EPISODES:-256}" --seconds 5 --device "${EVAL_DEVICE:-cuda}" --out "$T/tracking_real.json" \
    > "$T/tracking_real.log" 2>&1
echo "tracking_real exit $?" | tee -a "$T/arms.txt"
tail -n 30 "$T/tracking_real.log"
tar czf "$OUT/arms.tgz" -C /tmp arms_out
[ "$RC_A" = 0 ] && [ "$RC_B" = 0 ]
