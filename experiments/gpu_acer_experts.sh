#!/usr/bin/env bash
# One GPU call (about 9.5 minutes) for the ACER half and the MuJoCo experts:
#   1. `make bench-acer`'s measurement on a quiet machine (16 and 32 envs);
#   2. in the background: an ACER baseline on Breakout (16 envs, the paper's settings) for the
#      minutes left (--max-minutes), its saved policy and a few demonstration episodes from
#      it (`make demos-atari`'s two steps);
#   3. meanwhile, only for the tasks named in $EXPERTS (e.g. EXPERTS="hopper walker2d"): DDPG
#      experts and demonstrations (`make demos`'s two steps; GPU-bound, while ACER is
#      emulator-bound). Without $EXPERTS the ACER run has the machine to itself.
# Results: $OUT/acer-bench.json, $OUT/breakout-demos.npz and $OUT/pack.tgz (the rest).
# Usage: OUT=/some/dir bash experiments/gpu_acer_experts.sh [TOTAL_SECONDS]
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/jaxpre-out}
mkdir -p "$OUT"
budget=${1:-560}
start=$(date +%s)
left() { echo $(( budget - ($(date +%s) - start) )); }
filt() { grep -v -i -E "warn|settotalmass|A.L.E:|Powered by Stella"; }
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader

echo "=== bench-acer"
timeout 170 python3 experiments/bench_acer.py --num-envs 16,32 --iterations 10 \
  --modes fused,xla-act --out "$OUT/acer-bench.json" 2>&1 | filt

echo "=== ACER breakout baseline (background)"
A=/tmp/acer-out  # small ACER files, packed at the end
mkdir -p "$A"
train_s=$(( $(left) - 75 ))
minutes=$(python3 -c "print(round(($train_s - 45) / 60, 2))")
echo "ACER training for about $minutes minutes (killed at $train_s s)"
(
  [[ -n "${EXPERTS:-}" ]] && export XLA_PYTHON_CLIENT_MEM_FRACTION=0.25
  timeout "$train_s" python3 -m jaxpre.cli train acer --game breakout --pretrain-updates 0 \
    --max-minutes "$minutes" --run-dir /tmp/acer-breakout --save-policy "$A/breakout-expert" \
    --iterations-per-chunk 50 --checkpoint-every 1000 --no-resume
  timeout 60 python3 -m jaxpre.cli demos atari --policy "$A/breakout-expert" --episodes 4 \
    --num-envs 4 --out "$OUT/breakout-demos.npz"
  cp /tmp/acer-breakout/log.csv "$A/acer-breakout-log.csv"
  cp /tmp/acer-breakout/manifest.json "$A/acer-breakout-manifest.json"
) > "$A/acer-train.log" 2>&1 &
acer_pid=$!

echo "=== DDPG experts and demos: ${EXPERTS:-none}"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.6
for env in ${EXPERTS:-}; do
  (( $(left) < 60 )) && { echo "SKIP $env: no time left"; continue; }
  timeout $(( $(left) - 40 )) python3 experiments/gpu_ddpg.py experts "$env" --no-eval 2>&1 | filt
  (( $(left) < 30 )) && { echo "SKIP $env demos: no time left"; continue; }
  timeout $(( $(left) - 20 )) python3 experiments/gpu_ddpg.py demos "$env" 10 300 2>&1 | filt
done

wait "$acer_pid"
tr '\r' '\n' < "$A/acer-train.log" | filt | grep -v "^$" | tail -25
tar czf "$OUT/pack.tgz" data/experts data/demos results/experts -C /tmp acer-out 2>/dev/null
ls -la "$OUT"
echo "=== done in $(( $(date +%s) - start ))s"
