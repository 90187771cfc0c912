#!/usr/bin/env bash
# One GPU call that gathers benchmark figures, most important first. Each step has its own
# time limit, so a slow step cannot starve the rest; every figure lands under results/bench/
# (the caller packs results/ into $OUT/pack.tgz). Usage: bash experiments/gpu_session.sh [S]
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
  timeout "$lim" "$@" 2>&1 | grep -v -i -E "warn|warp|settotalmass|A.L.E:|Powered by Stella"
}
card=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1 | tr ' ' '-')
echo "card: $card"
step 200 python3 experiments/bench_sweep.py --seeds 1,32,128 --chunks 2 --iterations-per-chunk 50 \
  --out "results/bench/sweep-1-32-128-$card.json"
step 300 python3 experiments/bench_ddpg.py --envs hopper,walker2d --num-envs 128,1024 --iters 5 \
  --out "results/bench/ddpg-hopper-walker-$card.json"
step 120 python3 experiments/bench_acer.py --num-envs 16,32 --iterations 10 --modes fused \
  --out "results/bench/acer-fused-$card.json"
echo "=== done in $(( $(date +%s) - start ))s"
