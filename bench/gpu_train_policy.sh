#!/bin/bash
# Run on the GPU machine after the devcarry install (shared/device/README.md): builds a dataset,
# probes the largest world count that steps, trains the policy under a budget and copies the newest
# checkpoint, its card and progress.csv to $OUT. Session 1 ran it on an H100 (docs/TRACKING.md).
# Environment: CLIPS (dataset size, default 3600), BUDGET_S (seconds for the whole script, default
# 520), INIT (warm-start checkpoint, default checkpoints/policy.pt when present).
set -u
export PYTHONPATH=/tmp/site:/tmp/pkg:$PWD PYTHONUNBUFFERED=1
mkdir -p /tmp/pkg && ln -sfn "$PWD" /tmp/pkg/robotmdm
# (session 1 copied the committed library over a working tree being edited: cp .gpu/robot/library/*.py robot/library/)
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader
t0=$(date +%s)
python cli.py dataset build --out /tmp/ds --clips ${CLIPS:-3600} 2>&1 | tail -1
INIT=${INIT:-checkpoints/policy.pt}
init_arg=""; [ -f "$INIT" ] && init_arg="--init $INIT"
W=1024
for w in 16 4096; do
  if timeout 100 python - "$w" <<'PY' > $OUT/probe_$w.log 2>&1
import faulthandler, sys, time
faulthandler.dump_traceback_later(95 if int(sys.argv[1]) == 16 else 40, exit=True)
import warp as wp
from robotmdm.kernels.rollout import Rollout, RolloutConfig
W = int(sys.argv[1]); t = time.time()
sim = Rollout(RolloutConfig(world_count=W, device="cuda:0")); print("built", time.time() - t, flush=True)
for i in range(3):
    sim.step(); wp.synchronize(); print("step", i, time.time() - t, flush=True)
t = time.time()
for i in range(50): sim.step()
wp.synchronize(); print("world-steps/s", 50 * 5 * W / (time.time() - t), flush=True)
PY
  then [ "$w" != 16 ] && W=$w; else echo "probe $w failed"; fi
done
echo "probe: worlds=$W"; tail -3 $OUT/probe_4096.log
left=$(( ${BUDGET_S:-520} - ($(date +%s) - t0) ))
mins=$(python -c "print(max(1.0, ($left - 60) / 60))")
echo "training $mins min on $W worlds"
timeout $((left)) python cli.py train-policy --dataset /tmp/ds --out /tmp/policy --worlds $W --minutes $mins --max-iterations 100000 $init_arg 2>&1 | tr '\r' '\n' | grep -v "^ppo:" | tail -5
last=$(ls /tmp/policy/model_*.pt | sort | tail -1)
cp "$last" "$last.json" /tmp/policy/progress.csv $OUT/ 2>/dev/null
tail -2 /tmp/policy/progress.csv | cut -c1-600
