#!/usr/bin/env bash
# An ACER Breakout baseline that outlives one 10-minute GPU call: the training runs in its
# own process session (setsid), so it goes on between back-to-back calls on the same warm
# machine. Three phases, one per call:
#   start MINUTES   `make bench-acer`'s measurement on the quiet machine (16 and 32 envs),
#                   then launch the training (16 envs, the paper's settings, no pretraining)
#                   for MINUTES, its saved policy and 4 demonstration episodes from it;
#                   then watch it until this call's time is nearly up
#   watch SECONDS   print progress for SECONDS, copy the log so far to $OUT
#   finish [SECONDS] wait (at most SECONDS) for the training and the demos to end, then pack
#                   $OUT/pack.tgz (log, manifest, policy, train log) and $OUT/breakout-demos.npz
# Every phase copies the log so far to $OUT, so a lost machine loses only the rest.
# Usage: OUT=/some/dir bash experiments/gpu_acer_long.sh start 21
# The GPU machine lacks the CLI's tyro: fetch it with the env wheels,
#   bash ../shared/device/wheels.sh tyro==1.0.17 docstring_parser==0.17.0 typeguard==4.4.4
# BENCH=0 skips the bench, DEMO_EPISODES=0 the demonstrations; TRAIN_ARGS adds
# `jaxpre train acer` flags, e.g. for a CPU smoke run.
set -u
export PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/jaxpre-out}
A=/tmp/acer-out        # small files: policy, logs (packed at the end)
R=/tmp/acer-breakout   # run dir (its checkpoint holds the whole replay: not packed)
mkdir -p "$OUT" "$A"
start=$(date +%s)
filt() { grep -v -i -E "warn|A.L.E:|Powered by Stella"; }
copy_log() { [[ -f $R/log.csv ]] && cp "$R/log.csv" "$OUT/acer-breakout-log.csv"; }
snapshot() {
  copy_log
  tr '\r' '\n' < "$A/acer-train.log" 2>/dev/null | filt | grep -v "^$" | tail -3
}
watch_for() {  # watch_for SECONDS: progress every 60 s, stop early when the job is done
  local until=$(( start + $1 ))
  while (( $(date +%s) < until )) && [[ ! -f $A/DONE ]]; do
    local s=$(( until - $(date +%s) ))
    (( s > 60 )) && s=60
    (( s < 1 )) && s=1
    sleep "$s"
    copy_log && tail -1 "$R/log.csv" | cut -c1-200
  done
  snapshot
}

case "${1:-}" in
  start)
    minutes=${2:?minutes of training}
    nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
    if [[ ${BENCH:-1} == 1 ]]; then
      echo "=== bench-acer"
      timeout 170 ${PY:-python3} experiments/bench_acer.py --num-envs 16,32 --iterations 10 \
        --modes fused,xla-act --out "$OUT/acer-bench.json" 2>&1 | filt
    fi
    echo "=== ACER breakout baseline for $minutes minutes (own process session)"
    rm -rf "$R" "$A"/* && mkdir -p "$A"
    setsid nohup bash -c "
      ${PY:-python3} -m jaxpre.cli train acer --game breakout --pretrain-updates 0 \
        --max-minutes $minutes --run-dir $R --save-policy $A/breakout-expert \
        --iterations-per-chunk 50 --checkpoint-every 1000 --no-resume ${TRAIN_ARGS:-}
      (( ${DEMO_EPISODES:-4} > 0 )) && timeout 90 ${PY:-python3} -m jaxpre.cli demos atari --policy $A/breakout-expert \
        --episodes ${DEMO_EPISODES:-4} --num-envs 4 --out $A/breakout-demos.npz
      cp $R/log.csv $A/acer-breakout-log.csv; cp $R/manifest.json $A/acer-breakout-manifest.json
      touch $A/DONE" > "$A/acer-train.log" 2>&1 < /dev/null &
    watch_for "${3:-560}"
    ;;
  watch)
    watch_for "${2:?seconds}"
    ;;
  finish)
    watch_for "${2:-400}"
    [[ -f $A/DONE ]] || echo "NOT DONE: packing what exists"
    tr '\r' '\n' < "$A/acer-train.log" | filt | grep -v "^$" | tail -15
    [[ -f $A/breakout-demos.npz ]] && mv "$A/breakout-demos.npz" "$OUT/"
    tar czf "$OUT/pack.tgz" -C /tmp acer-out
    ls -la "$OUT"
    ;;
  *)
    echo "usage: $0 start MINUTES [WATCH_S] | watch SECONDS | finish [SECONDS]" >&2
    exit 2
    ;;
esac
echo "=== phase ${1:-} done in $(( $(date +%s) - start ))s"
