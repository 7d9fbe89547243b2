#!/bin/bash
# Issue 22 items 1 and 2 on the card, in ONE call of at most 9 minutes (BUDGET_S, default 530 s):
#   1. bench/ppo_throughput.py: physics / env / collection with the policy / PPO.update eager and from a
#      CUDA graph / whole PPO iterations (eager and graphed update) at 4096 and 16384 worlds, the
#      synchronised per-stage profile, the CUDA-graph vs uncaptured check;
#   2. bench/sim_throughput.py: ours, MuJoCo C, MuJoCo Warp and Newton (as shipped, floor contacts
#      only, solver tuned at equal accuracy) at 4096 and 16384 worlds, ratios to each engine's fastest.
# Each part runs under its own timeout and saves its JSON after every measurement, so a part cut
# short still leaves what it measured. Writes to $OUT (4 files): ppo_throughput.json,
# sim_throughput.json, logs.tar.gz (both full logs), summary.txt (the table printed last).
#
# Needs warp-lang 1.19, mujoco 4.0.1, newton and mujoco_warp 4.0.0 in /tmp/site (PYTHONPATH=/tmp/site
# set before; mujoco_warp imports without absl/etils). A fresh machine compiles ~2 min of Warp
# kernels for Newton / MuJoCo Warp inside the sim part, and ~40 s of ours inside the PPO part.
#
# Environment (CPU rehearsal: DEVICE=cpu WORLDS="4 16" STEPS=8 ACC_WORLDS=4 ACC_STEPS=10 ROB=0
#   PPO_ARGS="--rollouts 1 --iterations 1 --torch-threads 1"; 42 s with a warm Warp kernel cache):
#   DEVICE (cuda), WORLDS ("4096 16384"), STEPS (policy steps per sim timing, 200), ROB (robustness
#   world-steps, 1000000), ACC_WORLDS / ACC_STEPS (equal-accuracy check, 64 / 50), PPO_S (PPO part
#   limit, 210; 0 skips the PPO part), BUDGET_S (whole script, 530), PPO_ARGS (extra ppo_throughput.py flags),
#   SIM_ARGS (extra sim_throughput.py flags), MJW_WHEEL (a mujoco_warp wheel to install into /tmp/site with
#   --no-deps when it is not importable).
# Session 14 ran out of the sim part's time before Newton's rows (MuJoCo Warp's compile and tuning took most of
# it); Newton's rows alone, beside ours and MuJoCo C in the same run: PPO_S=0 ROB=0
# SIM_ARGS="--no-mujoco-warp --paths default no-self-collision" (session 33, on an H200, ran out of a 261-s sim part in
# Newton's solver tuning with all seven of our paths timed first; --paths keeps the two its ratios need).
set -u
OUT=${OUT:?set OUT}
export PYTHONPATH=${PYTHONPATH:-/tmp/site}:/tmp/pkg:$PWD PYTHONUNBUFFERED=1
mkdir -p /tmp/pkg && ln -sfn "$PWD" /tmp/pkg/robotmdm
t0=$(date +%s)
DEVICE=${DEVICE:-cuda}
WORLDS=${WORLDS:-4096 16384}
BUDGET_S=${BUDGET_S:-530}
LOGS=$(mktemp -d)
nvidia-smi --query-gpu=name,memory.used,memory.total --format=csv,noheader 2>/dev/null || echo "no nvidia-smi"
python -c "import warp, mujoco, torch; print('warp', warp.__version__, 'mujoco', mujoco.__version__, 'torch', torch.__version__)"
if ! python -c "import mujoco_warp" 2>/dev/null && [ -n "${MJW_WHEEL:-}" ]; then  # the carried wheel, no deps
  pip install --quiet --no-deps --target /tmp/site "$MJW_WHEEL" 2>&1 | tail -1
fi
python -c "import mujoco_warp, newton; print('mujoco_warp ok, newton', newton.__version__)" 2>&1 | tail -1

# 1. PPO loop (first: the numbers users wait for; ours compile here, shared by the sim part).
ppo_s=${PPO_S:-210}
if [ "$ppo_s" -gt 0 ]; then
  timeout "$ppo_s" python bench/ppo_throughput.py --device "$DEVICE" --worlds $WORLDS \
    --budget-s $((ppo_s - 40)) --out "$OUT/ppo_throughput.json" ${PPO_ARGS:-} > "$LOGS/ppo_throughput.log" 2>&1
  echo "ppo part: rc $? after $(( $(date +%s) - t0 )) s"
  grep -E "^  (graph_check|physics|env|env_self_collision|collection|collection_graph|update|iteration|iteration_graph|iteration_graph_act|profile) " "$LOGS/ppo_throughput.log" | tail -18
fi

# 2. Simulators (what is left, less 25 s for the tar and the table).
left=$(( BUDGET_S - ($(date +%s) - t0) - 25 ))
timeout "$left" python bench/sim_throughput.py --device "$DEVICE" --worlds $WORLDS --engine-worlds $WORLDS \
  --steps "${STEPS:-200}" \
  --robustness-world-steps "${ROB:-1000000}" --accuracy-worlds "${ACC_WORLDS:-64}" \
  --accuracy-steps "${ACC_STEPS:-50}" ${SIM_ARGS:-} --out "$OUT/sim_throughput.json" > "$LOGS/sim_throughput.log" 2>&1
echo "sim part: rc $? after $(( $(date +%s) - t0 )) s (limit $left s)"

tar -czf "$OUT/logs.tar.gz" -C "$LOGS" . 2>/dev/null
python - "$OUT" <<'PY' | tee "$OUT/summary.txt"
import json, sys
from pathlib import Path

out = Path(sys.argv[1])
def load(name):
    try:
        return json.loads((out / name).read_text())
    except (OSError, ValueError):
        return None

sim, ppo = load("sim_throughput.json"), load("ppo_throughput.json")
if sim:
    print(f"{'simulator (world-steps/s)':<40}{'worlds':>8}{'rate':>14}  note")
    for r in sim:
        name = r["engine"] + (f"[{r['config']}]" if r.get("config") else "")
        rate = r.get("world_steps_per_s")
        note = r.get("skipped", "")[:60]
        if r["engine"] in ("robotmdm-warp", "robotmdm-warp-fused-tree", "robotmdm-warp-no-self-collision"):
            note = " ".join(
                f"{r[f'ratio_vs_{k}_fastest']:.2f}x {k}[{r[f'{k}_fastest_config']}]"
                for k in ("mujoco_warp", "newton") if r.get(f"ratio_vs_{k}_fastest")
            )
        elif r.get("config") == "floor_only_tuned" and rate:
            note = r.get("solver", "")
        print(f"{name:<40}{r['world_count']:>8}{(f'{rate:,.0f}' if rate else '-'):>14}  {note}")
else:
    print("no sim_throughput.json")
if ppo:
    print(f"\n{'PPO loop (env-steps/s)':<40}{'worlds':>8}{'rate':>14}")
    for r in ppo["records"]:
        if r["stage"] == "graph_check":
            print(f"graph check W={r['world_count']}: " + (r.get("skipped") or
                  f"max obs diff {r['max_obs_diff']:.3g}, reward {r['max_reward_diff']:.3g}, dones {r['done_mismatches']}"))
        elif r["stage"] == "profile" and "ms_per_policy_step" in r:
            top = sorted(((v, k) for k, v in r["ms_per_policy_step"].items() if not k.startswith("  ")), reverse=True)
            print(f"{'profile (ms/step, synced)':<40}{r['world_count']:>8}  " + ", ".join(f"{k.split(' ')[0]} {v:.2f}" for v, k in top[:4]))
        else:
            rate = r.get("env_steps_per_s")
            note = r.get("skipped", "")[:60]
            if r["stage"] == "update" and "speedup_cuda_graph" in r:
                note = f"{r['ms_per_update']:.1f} ms eager, CUDA graph {r['cuda_graph']['ms_per_update']:.1f} ms ({r['speedup_cuda_graph']:.2f}x)"
            print(f"{r['stage']:<40}{r['world_count']:>8}{(f'{rate:,.0f}' if rate else '-'):>14}  {note}")
else:
    print("no ppo_throughput.json")
PY
echo "total $(( $(date +%s) - t0 )) s; files: $(ls "$OUT" | tr '\n' ' ')"
