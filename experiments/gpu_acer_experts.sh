#!/usr/bin/env bash
# ACER experts for several Atari games at once on one GPU machine (one process per game,
# the GPU's memory split between them), each followed by its demonstration episodes:
# `make demos-atari GAME=...` for all games side by side, bounded in time.
#
#   bash experiments/gpu_acer_experts.sh train OUT POLICIES MINUTES GAME...
#   bash experiments/gpu_acer_experts.sh pack POLICIES DEST
#
# train: per game, `jaxpre train acer --game GAME --pretrain-updates 0` (ACER_PRESET,
# default 'paper') for at most MINUTES (or the preset's frames, whichever first) into
# OUT/GAME (log.csv, manifest.json; its checkpoint holds the whole replay), the policy
# into POLICIES/GAME (kept apart: a policy is ~7 MB, so OUT stays small enough to come
# back from the GPU machine as one archive), then DEMO_EPISODES (10) episodes into
# OUT/GAME/GAME.npz. Waits for every game. Run it under experiments/gpu_job.sh, which
# outlives one call and packs OUT as it goes.
# pack: one archive per policy, DEST/policy-GAME.tgz (each under a call's 16 MiB a file).
set -u
export PYTHONUNBUFFERED=1
PY=${PY:-python3}
case "${1:-}" in
  train)
    out=${2:?OUT}; pol=${3:?POLICIES}; minutes=${4:?MINUTES}; shift 4
    (( $# >= 1 )) || { echo "gpu_acer_experts: name at least one game" >&2; exit 2; }
    n=$#
    mkdir -p "$out" "$pol"
    export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(
      awk -v n="$n" 'BEGIN { printf "%.3f", 0.9 / n }')}
    for g in "$@"; do
      (
        $PY -m jaxpre.cli train acer --game "$g" --preset "${ACER_PRESET:-paper}" \
          --pretrain-updates 0 --max-minutes "$minutes" --run-dir "$out/$g" \
          --save-policy "$pol/$g" --checkpoint-every 1000 ${TRAIN_ARGS:-} \
          > "$out/$g.train.log" 2>&1
        echo "$g: train exit status $?"
        timeout "${DEMO_TIMEOUT:-240}" $PY -m jaxpre.cli demos atari --policy "$pol/$g" \
          --episodes "${DEMO_EPISODES:-10}" --num-envs "${DEMO_ENVS:-10}" \
          --out "$out/$g/$g.npz" > "$out/$g.demos.log" 2>&1
        echo "$g: demos exit status $?"
      ) &
    done
    wait
    ;;
  pack)
    pol=${2:?POLICIES}; dest=${3:?DEST}
    mkdir -p "$dest"
    shopt -s nullglob
    dirs=("$pol"/*/)
    (( ${#dirs[@]} )) || { echo "gpu_acer_experts: no policies in $pol" >&2; exit 1; }
    for d in "${dirs[@]}"; do
      g=$(basename "$d")
      tar czf "$dest/policy-$g.tgz" -C "$pol" "$g"
    done
    ls -la "$dest"
    ;;
  *)
    echo "usage: $0 train OUT POLICIES MINUTES GAME... | pack POLICIES DEST" >&2
    exit 2
    ;;
esac
