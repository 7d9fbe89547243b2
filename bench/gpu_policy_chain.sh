#!/usr/bin/env bash
# The chain tied to the tracking policy, in one GPU call (issue 17 scope 4; Warp parts stashed first, docs/GPU.md):
#   1. the policy: bench/gpu_policy_broad.sh warm-started from POLICY_INIT (default: the last GPU fine-tune,
#      runs/gpu14/5/policy.pt, carried in), anchored to it (ANCHOR, default 1), on the library, its augmented
#      copies and MOCAP (default runs/cmu_train, carried) at MOCAP_SHARE (0.3), until P_END_S (default 300 s);
#   2. the critic retrained on that policy's rollouts of the library with the shipped critic's recipe
#      (checkpoints/critic.pt.json: paper_mb_pgd, 5 epochs x 8 minibatches, PGD nudges eps 0.1 x 3 steps,
#      4096 worlds x 64 steps) for CRITIC_MIN minutes (default 1.2);
#   3. RobotMDM fine-tuned (paper form, Eq. 7) from MDM (default checkpoints/mdm.pt) against that critic for
#      FT_MIN minutes (default 1.0), lr 3e-5, beta 1e-3, seed 1.
# POLICY=P skips step 1: P is the policy (issue 17 scope 4: session 32's critic_mocap.pt for the mocap policy).
# The three belong together: the critic predicts this policy's tracking, and RobotMDM is shaped by that critic.
# $OUT gets policy.pt, critic.pt, robotmdm.pt (each with its .json card) and chain_logs.tgz (timings, logs,
# progress.csv). Nothing replaces checkpoints/ on the machine; shipping is a decision made on the CPU afterwards
# (bench/tracking_real.py, docs/CRITIC.md's validation, bench/table3_protocols.py).
# CPU rehearsal (106 s, 7 files, session 14): CLIPS=40 WORLDS=16 DEVICE=cpu WORKERS=2 P_END_S=90 CRITIC_WORLDS=16 CRITIC_STEPS=16
#   CRITIC_MIN=0.2 FT_MIN=0.1 BATCH=4 TEXTS=runs/full_local/texts.npz POLICY_INIT=checkpoints/policy.pt \
#   MOCAP=runs/cmu_train NO_ENCODER= OUT=/tmp/chain bash bench/gpu_policy_chain.sh
# With POLICY=checkpoints/policy.pt instead of POLICY_INIT/MOCAP/P_END_S (session 31): 30 s, 7 files.
# (NO_ENCODER= lets the finetune embed the 40-clip library's captions with the local sentence encoder; the GPU
# machine has none, and the caption cache .gpu/texts.npz holds the 3,600-clip library's.)
set -uo pipefail
: "${OUT:?set OUT}"
export PYTHONPATH=/tmp/site:/tmp/pkg:$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
mkdir -p /tmp/pkg "$OUT" && ln -sfn "$PWD" /tmp/pkg/robotmdm
T0=$(date +%s)
el() { echo $(($(date +%s) - T0)); }
W=${W:-runs/chain}
DEVICE=${DEVICE:-cuda:0}
TORCH_DEV=${DEVICE%%:*}
LOGS=$W/logs
mkdir -p "$LOGS"
POLICY_INIT=${POLICY_INIT:-runs/gpu14/5/policy.pt}
[ -n "${POLICY:-}" ] || [ -f "$POLICY_INIT" ] || { echo "POLICY_INIT=$POLICY_INIT: no such file (carry it)"; exit 2; }
TEXTS=${TEXTS:-.gpu/texts.npz}
[ -f "$TEXTS" ] || { echo "TEXTS=$TEXTS: no caption cache (carry .gpu/texts.npz)"; exit 2; }

# 1. Policy (POLICY=P: take P as it is, e.g. checkpoints/policy.pt, and only build the library for the critic).
PW=$W/broad  # the policy script's work folder (library, augmented copies, PPO run)
PO=$W/p      # and its outputs
if [ -n "${POLICY:-}" ]; then
    [ -f "$POLICY" ] || { echo "POLICY=$POLICY: no such file"; exit 2; }
    mkdir -p "$PO"
    python cli.py dataset build --out "$PW/lib" --clips "${CLIPS:-3600}" --workers "${WORKERS:-16}" --quiet \
        > "$LOGS/policy.log" 2>&1 || { echo "dataset build failed"; exit 1; }
    cp "$POLICY" "$PO/policy.pt" && cp "$POLICY.json" "$PO/policy.pt.json"
    echo "policy: $POLICY as it is, library built at $(el) s" | tee -a "$LOGS/timing.txt"
else
    W=$PW OUT=$PO POLICY_INIT="$POLICY_INIT" ANCHOR=${ANCHOR:-1} MOCAP=${MOCAP:-runs/cmu_train} \
      MOCAP_SHARE=${MOCAP_SHARE:-0.3} END_S=${P_END_S:-300} bash bench/gpu_policy_broad.sh > "$LOGS/policy.log" 2>&1
    echo "policy: exit $? at $(el) s" | tee -a "$LOGS/timing.txt"
fi
[ -f "$PO/policy.pt" ] || { echo "no policy.pt in $PO"; exit 1; }
cp "$PO/policy.pt" "$PO/policy.pt.json" "$OUT/"
LIB=$PW/lib

# 2. Critic on the new policy's rollouts (Alg. 1), the shipped recipe.
python cli.py train-critic --policy "$OUT/policy.pt" --dataset "$LIB" --out "$W/critic" --device "$DEVICE" \
  --worlds "${CRITIC_WORLDS:-4096}" --rollout-steps "${CRITIC_STEPS:-64}" --minutes "${CRITIC_MIN:-1.2}" \
  --max-iterations 300 --epochs 5 --minibatches 8 --adversarial-eps 0.1 --adversarial-steps 3 --seed 0 \
  > "$LOGS/critic.log" 2>&1
echo "critic: exit $? at $(el) s" | tee -a "$LOGS/timing.txt"
last=$(ls "$W"/critic/critic_*.pt 2> /dev/null | sort | tail -1)
[ -n "$last" ] || { echo "no critic checkpoint"; exit 1; }
cp "$last" "$OUT/critic.pt" && cp "$last.json" "$OUT/critic.pt.json"

# 3. RobotMDM against it.
python cli.py finetune --mdm "${MDM:-checkpoints/mdm.pt}" --critic "$OUT/critic.pt" --dataset "$LIB" \
  --text-cache "$TEXTS" ${NO_ENCODER---no-encoder} --minutes "${FT_MIN:-1.0}" --lr 3e-5 --beta 1e-3 --batch-size "${BATCH:-256}" \
  --seed 1 --device "$TORCH_DEV" --out "$W/robotmdm.pt" > "$LOGS/finetune.log" 2>&1
echo "finetune: exit $? at $(el) s" | tee -a "$LOGS/timing.txt"
[ -f "$W/robotmdm.pt" ] && python cli.py export-model "$W/robotmdm.pt" --out "$OUT/robotmdm.pt" | tail -1

cp "$PO/progress.csv" "$PO/timing.txt" "$PO/train.log" "$LOGS/" 2> /dev/null
tar czf "$OUT/chain_logs.tgz" -C "$LOGS" .
ls -la "$OUT"
tail -4 "$LOGS/timing.txt"
