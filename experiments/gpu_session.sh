#!/usr/bin/env bash
# One GPU call that gathers the benchmark and baseline figures, most important first.
# Each step has its own time limit, so a slow step cannot starve the rest; every figure
# lands under results/ (then packed into $OUT/pack.tgz by the caller).
# Usage: bash experiments/gpu_session.sh [TOTAL_SECONDS]
set -u
export PYTHONUNBUFFERED=1
budget=${1:-540}
start=$(date +%s)
step() {  # step SECONDS command...
  local lim=$1; shift
  local left=$(( budget - ($(date +%s) - start) ))
  (( left < 30 )) && { echo "SKIP (no time left): $*"; return; }
  (( lim > left )) && lim=$left
  echo "=== $* (limit ${lim}s)"
  timeout "$lim" "$@" 2>&1 | grep -v -i -E "warn|warp|settotalmass"
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
step 120 python3 experiments/bench_ddpg.py --envs halfcheetah --num-envs 128,1024 --iters 10
step 230 python3 experiments/gpu_ddpg.py baseline1m
step 100 python3 experiments/bench_sweep.py --seeds 1,8,32,128 --chunks 2 --iterations-per-chunk 50
step 90 python3 experiments/bench_acer.py --num-envs 16 --iterations 20
step 150 python3 experiments/bench_ddpg.py --envs hopper,walker2d --num-envs 128,1024 --iters 5 \
  --out results/bench/ddpg-hopper-walker.json
echo "=== done in $(( $(date +%s) - start ))s"
