#!/usr/bin/env bash
# What a candidate tracking policy needs on the card before it replaces checkpoints/policy.pt (issue 17, "the new
# policy and critic ship"), in ONE call of at most END_S seconds (default 560):
#   1. the 3,600-clip library of seed 0 (the one the fine-tunes and session 32's Table 3 used), built once into LIB;
#   2. Table 3 at the README's protocol (bench/table3_protocols.py: 512 prompts per model, MDM and RobotMDM, 2,048
#      episodes of 30 s, first frame / random frame on the nominal robot / random frame on the randomised one, seed 2)
#      with the candidate POLICY and the current default BASE on the same motions (sampled once);
#   3. the critic refit to the candidate's rollouts with the shipped critic's recipe (docs/TRACKING.md, session 32),
#      exported slim in float16 (export-model).
# Writes under $OUT (6 files): gpu.txt, table3.json, critic.pt + critic.pt.json (the slim
# refit critic), critic_train.json (train-critic's summary), log.txt. Each step runs under its own timeout and writes
# its own file, so a call cut short keeps what finished.
#
# Environment: POLICY (required: the candidate's slim policy.pt, carried in), BASE (checkpoints/policy.pt; "" skips
# its Table 3), TEXTS (.gpu/texts_test.npz: the test captions' embeddings, carried in; the card has no sentence
# encoder), LIB (runs/ship/lib), CRITIC_RUN (runs/ship/critic, train-critic's folder), T3_S (timeout of Table 3,
# 240), CRITIC_MIN (1.2), END_S (560), DEVICE (cuda), EPISODE_S (30; not SECONDS, which bash keeps for itself).
# CPU rehearsal (2 cores, 17 s), on a 3,600-clip library of seed 0 already built (the test captions must be in TEXTS):
#   DEVICE=cpu MOTIONS=4 EPISODES=8 EPISODE_S=2 GEN_STEPS=4 WORLDS=16 CRITIC_ITERS=2 POLICY=<candidate> \
#   TEXTS=.gpu/texts_test.npz LIB=runs/full_local/dataset CRITIC_RUN=/tmp/ship_critic OUT=/tmp/ship bash bench/gpu_policy_ship.sh
set -uo pipefail
: "${OUT:?set OUT}" "${POLICY:?set POLICY (the candidate policy.pt)}"
export PYTHONPATH=/tmp/site:/tmp/pkg:$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
mkdir -p /tmp/pkg "$OUT" && ln -sfn "$PWD" /tmp/pkg/robotmdm
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader > "$OUT/gpu.txt" 2>&1 || echo "no nvidia-smi" > "$OUT/gpu.txt"
DEVICE=${DEVICE:-cuda}
BASE=${BASE-checkpoints/policy.pt}
TEXTS=${TEXTS:-.gpu/texts_test.npz}
LIB=${LIB:-runs/ship/lib}
CRITIC_RUN=${CRITIC_RUN:-runs/ship/critic}
END_S=${END_S:-560}
T0=$(date +%s)
log() { echo "[$(($(date +%s) - T0)) s] $*" | tee -a "$OUT/log.txt"; }
for f in "$POLICY" "$TEXTS" ${BASE:+"$BASE"}; do
    [ -f "$f" ] || { log "missing $f"; exit 1; }
done
if [ ! -f "$LIB/manifest.json" ]; then
    python cli.py dataset build --out "$LIB" --clips "${CLIPS:-3600}" --workers "${WORKERS:-16}" --quiet || exit 1
fi
log "library $LIB"
# Sampling extras only where the rehearsal shortens it (the README's protocol samples every step).
GEN=(); [ -n "${GEN_STEPS:-}" ] && GEN=(--gen-steps "$GEN_STEPS")
# One sampling, both policies on the same motions (table3_protocols --policies): rows 'ROW PROTOCOL @candidate' and
# '@base'.
POLS=(--policies "candidate=$POLICY"); [ -n "$BASE" ] && POLS+=("base=$BASE")
timeout "${T3_S:-240}" python bench/table3_protocols.py --dataset "$LIB" --texts "$TEXTS" --no-encoder \
    --device "$DEVICE" --motions "${MOTIONS:-512}" --episodes "${EPISODES:-2048}" --seconds "${EPISODE_S:-30}" \
    --protocols first_frame/nominal random_frame/nominal random_frame/randomised \
    --models MDM=checkpoints/mdm.pt RobotMDM=checkpoints/robotmdm.pt --seed 2 "${POLS[@]}" "${GEN[@]}" \
    --out "$OUT/table3.json" > "$OUT/table3.log" 2>&1
log "Table 3 with ${POLS[*]}: exit $?"
tail -14 "$OUT/table3.log" >> "$OUT/log.txt"
rm -f "$OUT/table3.log"
# The critic's budget: what is left before END_S, less 40 s for its start-up and the export.
MIN=$(python -c "print(round(max(0.2, min(${CRITIC_MIN:-1.2}, ($END_S - $(($(date +%s) - T0)) - 40) / 60)), 2))")
SIM_DEV=$([ "$DEVICE" = cpu ] && echo cpu || echo cuda:0)
log "train-critic budget $MIN min"
python cli.py train-critic --policy "$POLICY" --dataset "$LIB" --out "$CRITIC_RUN" --device "$SIM_DEV" \
    --worlds "${WORLDS:-4096}" --rollout-steps 64 --minutes "$MIN" --max-iterations "${CRITIC_ITERS:-300}" --epochs 5 \
    --minibatches 8 --adversarial-eps 0.1 --adversarial-steps 3 --seed 0 --no-resume > "$OUT/critic_train.json" 2>> "$OUT/log.txt"
log "train-critic: exit $?"
f=$(ls "$CRITIC_RUN"/*.pt 2> /dev/null | tail -1)
[ -n "$f" ] && python cli.py export-model "$f" --out "$OUT/critic.pt" --dtype float16 | tee -a "$OUT/log.txt"
log "done"
