#!/usr/bin/env bash
# Fine-tune the shipped tracking policy on a broader distribution (issue #17, scope 2): the
# procedural library plus augmented copies of its clean clips (root tilt, crouch, toe-out, arm
# posture, time warp, mirror; robot/augment.py), warm-started from checkpoints/policy.pt with its
# adaptive learning rate. No shared CMU data is used (evaluate on it afterwards, on the CPU).
#
# One GPU call, within END_S seconds of wall clock (default 570 of the 600 allowed):
#   OUT=... bash bench/gpu_policy_broad.sh
# Writes under $OUT: gpu.txt (nvidia-smi), augment.json (counts), policy.pt + policy.pt.json (slim export of the newest
# checkpoint, refreshed every 60 s while training runs, so a cut-off run still returns one),
# progress.csv (one row per PPO iteration), train.log (the last lines), timing.txt.
# EXTRA=DIR adds one more --extra-motions source (the paper's Sec. 4.3: a folder of motions from
# `robotmdm generate --model mdm|robotmdm ... --out DIR`, for a policy tailored to that generator).
# MOCAP="DIR [DIR ...]" adds imported real-mocap datasets (`dataset import-bvh`, `import-deepmimic`, e.g. the CMU
# training set of bench/fetch_cmu_sets.py and runs/deepmimic; carry them), each one more --extra-motions source,
# all listed K times so that about MOCAP_SHARE (default 0.4) of the episodes start on one of their clips: RSI draws
# a clip uniformly from all listed, so K = round(share / (1 - share) * (other clips) / (mocap clips, all sources)),
# at least 1 (--extra-repeat; the counts and the share reached go to timing.txt). A folder listed twice weighs twice.
# AUG_ARGS="..." adds options to `dataset augment`, e.g. "--twist-deg 25" (pelvis twists, robot/augment.py).
# POLICY_INIT=P warm-starts from P instead of checkpoints/policy.pt (and anchors to it with ANCHOR), e.g. the last
# GPU run's policy.pt carried in, to continue a fine-tune over several calls.
# ANCHOR=C passes --anchor-coef C (keep the shipped policy's actions on the library's own clips: issue 17's
# guard against forgetting them). SHARE_FROM=W2 uses the library and augmented copies another run of this
# script is building in W2 (waits for them, up to 400 s) instead of building its own: two variants side by side.
# GRAPH_UPDATE=0 passes --no-cuda-graph-update (the eager PPO update; by default its minibatch steps are replayed
# from a CUDA graph). GRAPH_ACT=0 passes --no-cuda-graph-act (the eager act; by default the rollout's inference is
# replayed from a CUDA graph, since session 32). GRAPH_STORE=1 passes --cuda-graph-store (its storage writes in the graph).
# ROT_WIDE=W passes --rot-reward-wide W (a share of the root-rotation reward on a 0.8-rad kernel; session 33).
# SEED=S passes --seed S (another draw of the same recipe).
# CPU rehearsal: CLIPS=40 WORLDS=16 DEVICE=cpu WORKERS=2 END_S=150 OUT=/tmp/o bash bench/gpu_policy_broad.sh
set -uo pipefail
: "${OUT:?set OUT}"
# As bench/gpu_train_policy.sh: the package is not installed on the GPU machine (warp/newton carried in /tmp/site).
export PYTHONPATH=/tmp/site:/tmp/pkg:$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
mkdir -p /tmp/pkg "$OUT" && ln -sfn "$PWD" /tmp/pkg/robotmdm
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader > "$OUT/gpu.txt" 2>&1 || true
CLIPS=${CLIPS:-3600}
WORLDS=${WORLDS:-4096}
DEVICE=${DEVICE:-cuda:0}
WORKERS=${WORKERS:-16}
COPIES=${COPIES:-1}
END_S=${END_S:-570}
TRAIN_MIN_MAX=${TRAIN_MIN_MAX:-7}
W=${W:-runs/broad}
T0=$(date +%s)
el() { echo $(($(date +%s) - T0)); }
mkdir -p "$OUT" "$W"
LIB=$W/lib AUG=$W/aug
if [ -n "${SHARE_FROM:-}" ]; then
    LIB=$SHARE_FROM/lib AUG=$SHARE_FROM/aug
    for _ in $(seq 400); do [ -f "$SHARE_FROM/augmented.done" ] && break; sleep 1; done
    [ -f "$SHARE_FROM/augmented.done" ] || { echo "SHARE_FROM=$SHARE_FROM: no datasets after 400 s"; exit 1; }
    echo "library and augmented copies of $SHARE_FROM at $(el) s" | tee -a "$OUT/timing.txt"
else
    rm -f "$W/augmented.done"
    python cli.py dataset build --out "$LIB" --clips "$CLIPS" --workers "$WORKERS" --quiet || exit 1
    echo "library built at $(el) s" | tee -a "$OUT/timing.txt"
    python cli.py dataset augment "$LIB" --out "$AUG" --copies "$COPIES" --only-augmented --workers "$WORKERS" \
        ${AUG_ARGS:-} --quiet > "$OUT/augment.json" || exit 1
    touch "$W/augmented.done"
    echo "augmented at $(el) s" | tee -a "$OUT/timing.txt"
fi
# Sources after the augmented copies: EXTRA (listed once), then MOCAP (listed K times).
SRC=(--extra-motions "$AUG")
REP=(--extra-repeat 1)
[ -n "${EXTRA:-}" ] && SRC+=(--extra-motions "$EXTRA") && REP+=(--extra-repeat 1)
if [ -n "${MOCAP:-}" ]; then
    read -r -a MOCAPS <<< "$MOCAP"
    K=$(python - "$LIB" "$AUG" "${EXTRA:-}" "${MOCAP_SHARE:-0.4}" "${MOCAPS[@]}" 2>> "$OUT/timing.txt" <<'PY'
import sys
from pathlib import Path
from robotmdm.robot.dataset import load_dataset
from robotmdm.robot.motion import load_motion_folder
lib, aug, extra, share = sys.argv[1:5]
mocaps = sys.argv[5:]
share = float(share)
if not 0.0 < share < 1.0:
    sys.exit(f"MOCAP_SHARE={share}: must lie in (0, 1)")
other = len(load_dataset(lib).split("train")) + len(load_dataset(aug).split("train"))
if extra:
    other += len(load_dataset(extra).split("train")) if (Path(extra) / "manifest.json").is_file() else len(load_motion_folder(extra)[0])
counts = [(d, len(load_dataset(d).split("train"))) for d in mocaps]  # a folder listed twice counts twice
for d, n in counts:
    if n == 0:
        sys.exit(f"MOCAP: {d} has no train clips")
m = sum(n for _, n in counts)
k = max(1, round(share / (1.0 - share) * other / m))
print(k)
per = ", ".join(f"{d} {n}" for d, n in counts)
print(f"mocap ({per}): {m} clips x {k} beside {other} others: {k * m / (k * m + other):.2f} of episodes", file=sys.stderr)
PY
    ) || exit 1
    for d in "${MOCAPS[@]}"; do
        SRC+=(--extra-motions "$d")
        REP+=(--extra-repeat "$K")
    done
fi
# Training budget: what is left before END_S, less 60 s for start-up (Warp's first compile), the
# final save and export.
MIN=$(python -c "print(max(0.2, min($TRAIN_MIN_MAX, ($END_S - $(el) - 60) / 60)))")
echo "train-policy budget $MIN min" | tee -a "$OUT/timing.txt"
(
    while sleep 60; do
        f=$(ls "$W"/policy/model_*.pt 2>/dev/null | tail -1)
        [ -n "$f" ] && python cli.py export-policy "$f" --out "$OUT/policy.pt" > /dev/null 2>&1
        cp "$W/policy/progress.csv" "$OUT/" 2> /dev/null
    done
) &
SAVER=$!
[ "${GRAPH_UPDATE:-1}" = 0 ] && GRAPH_FLAGS=--no-cuda-graph-update
[ "${GRAPH_ACT:-1}" = 0 ] && GRAPH_FLAGS="${GRAPH_FLAGS:-} --no-cuda-graph-act"
[ "${GRAPH_STORE:-0}" = 1 ] && GRAPH_FLAGS="${GRAPH_FLAGS:-} --cuda-graph-store"
python cli.py train-policy --dataset "$LIB" "${SRC[@]}" "${REP[@]}" --init "${POLICY_INIT:-checkpoints/policy.pt}" ${ANCHOR:+--anchor-coef "$ANCHOR"} \
    ${ROT_WIDE:+--rot-reward-wide "$ROT_WIDE"} ${SEED:+--seed "$SEED"} ${GRAPH_FLAGS:-} --out "$W/policy" --device "$DEVICE" --worlds "$WORLDS" --minutes "$MIN" --max-iterations 100000 \
    > "$W/train.log" 2>&1
RC=$?
kill "$SAVER" 2> /dev/null
tail -c 4000 "$W/train.log" > "$OUT/train.log"
f=$(ls "$W"/policy/model_*.pt 2> /dev/null | tail -1)
[ -n "$f" ] && python cli.py export-policy "$f" --out "$OUT/policy.pt"
cp "$W/policy/progress.csv" "$OUT/" 2> /dev/null
echo "done at $(el) s (train-policy exit $RC)" | tee -a "$OUT/timing.txt"
exit $RC
