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
# SEEDS="0 1 2" (default 0) trains each game once per seed, all side by side, into
# OUT/GAME-sSEED and POLICIES/GAME-sSEED (one seed: OUT/GAME, as before), so that the
# strongest of several experts can be chosen by its demonstrations' return (each
# OUT/<run>.demos.log ends with it).
# pack: one archive per policy, DEST/policy-<run>.tgz (each under a call's 16 MiB a file).
set -u
export PYTHONUNBUFFERED=1
PY=${PY:-python3}
case "${1:-}" in
  train)
    out=${2:?OUT}; pol=${3:?POLICIES}; minutes=${4:?MINUTES}; shift 4
    (( $# >= 1 )) || { echo "gpu_acer_experts: name at least one game" >&2; exit 2; }
    read -r -a seeds <<< "${SEEDS-0}"
    (( ${#seeds[@]} >= 1 )) || { echo "gpu_acer_experts: SEEDS is empty" >&2; exit 2; }
    for s in "${seeds[@]}"; do
      [[ $s =~ ^[0-9]+$ ]] || { echo "gpu_acer_experts: a seed must be an integer >= 0, got '$s'" >&2; exit 2; }
    done
    (( $(printf '%s\n' "${seeds[@]}" | sort -u | wc -l) == ${#seeds[@]} )) \
      || { echo "gpu_acer_experts: SEEDS names a seed twice: '${SEEDS}'" >&2; exit 2; }
    n=$(( $# * ${#seeds[@]} ))
    mkdir -p "$out" "$pol"
    export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-$(
      awk -v n="$n" 'BEGIN { printf "%.3f", 0.9 / n }')}
    for g in "$@"; do
      for s in "${seeds[@]}"; do
        r=$g
        (( ${#seeds[@]} > 1 )) && r=$g-s$s
        (
          $PY -m jaxpre.cli train acer --game "$g" --seed "$s" --preset "${ACER_PRESET:-paper}" \
            --pretrain-updates 0 --max-minutes "$minutes" --run-dir "$out/$r" \
            --save-policy "$pol/$r" --checkpoint-every 1000 ${TRAIN_ARGS:-} \
            > "$out/$r.train.log" 2>&1
          echo "$r: train exit status $?"
          timeout "${DEMO_TIMEOUT:-240}" $PY -m jaxpre.cli demos atari --policy "$pol/$r" \
            --episodes "${DEMO_EPISODES:-10}" --num-envs "${DEMO_ENVS:-10}" \
            --out "$out/$r/$g.npz" > "$out/$r.demos.log" 2>&1
          echo "$r: demos exit status $?"
        ) &
      done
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
