#!/usr/bin/env bash
# A GPU job that outlives one 10-minute device call. `start` launches the command in its
# own process session (setsid), so it goes on between back-to-back calls on the same warm
# machine; every phase then watches it and packs what it has written so far into $OUT, so
# a call that ends (or a machine that is lost) keeps everything up to that moment.
#
#   bash experiments/gpu_job.sh start NAME WATCH_S CMD...   launch CMD, watch for WATCH_S
#   bash experiments/gpu_job.sh watch NAME WATCH_S          watch a running job again
#   bash experiments/gpu_job.sh stop NAME                   end a running job, pack it
#
# UNTIL='PATTERN=COUNT' ends a watch early once COUNT files under /tmp/jaxpre-job-NAME match
# PATTERN, e.g. UNTIL='out/fig3/carnival/*/done.json=6' when Carnival's six runs are done:
# then `stop` the job and give the rest of the call to something that fits it, rather than
# to a game that cannot finish before the device time ends (its runs cannot resume on
# another machine). GPU_JOB_POLL_S sets how often a watch looks (default 20 s).
#
# CMD runs with JOB_OUT=/tmp/jaxpre-job-NAME/out in its environment (a folder for its
# results, packed as $OUT/NAME.tgz; CMD's own arguments are not expanded, so name the path
# itself there) and writes its progress to stdout (kept in $OUT/NAME.log). The watch stops
# early when CMD has ended. Set JAXPRE_GIT_REVISION=<commit> on the call's command line:
# the device's copy of the tree has a stale .git, and manifests record that variable instead.
set -u
export PYTHONUNBUFFERED=1
usage="usage: $0 start NAME WATCH_S CMD... | watch NAME WATCH_S | stop NAME"
phase=${1:?$usage}
name=${2:?$usage}
if [[ $phase == stop ]]; then watch_s=0; shift 2; else watch_s=${3:?$usage}; shift 3; fi
[[ $watch_s =~ ^[0-9]+$ ]] || { echo "$0: WATCH_S must be whole seconds, got '$watch_s'" >&2; exit 2; }
poll=${GPU_JOB_POLL_S:-20}
until_pat= until_n=0
if [[ -n ${UNTIL:-} ]]; then
  until_pat=${UNTIL%=*} until_n=${UNTIL##*=}
  if [[ $UNTIL != *=* || -z $until_pat || ! $until_n =~ ^[0-9]+$ ]]; then
    echo "$0: UNTIL must be PATTERN=COUNT, got '$UNTIL'" >&2; exit 2
  fi
fi
J=/tmp/jaxpre-job-$name
export JOB_OUT=$J/out
OUT=${OUT:-/tmp/jaxpre-out}
mkdir -p "$OUT" "$JOB_OUT"
t0=$(date +%s)
# lines dropped from the packed log (lower case; the sweep's own "jaxpre: warning" stays)
noise="warn|warp|settotalmass|a.l.e:|powered by stella|^$"
pack() {
  tr '\r' '\n' < "$J/log" \
    | awk -v n="$noise" '{ l = tolower($0) } l ~ /jaxpre: warning/ || l !~ n' > "$OUT/$name.log"
  # never the sweep checkpoints (replay buffers, GBs): they stay on the machine
  # written aside and renamed, so a call killed at its limit keeps the last whole archive
  # (status 1: a file changed while read, as the sweep's outputs are rewritten each chunk
  # through temp files and renames; the archive is still whole)
  tar czf "$OUT/$name.tgz.part" --exclude="*checkpoint*.npz" --exclude=".*.tmp" \
    --warning=no-file-changed --warning=no-file-removed -C "$J" out
  (( $? <= 1 )) && mv -f "$OUT/$name.tgz.part" "$OUT/$name.tgz"
}
reached() {  # UNTIL's count of files is there
  [[ -n $until_pat ]] || return 1
  local n
  n=$(compgen -G "$J/$until_pat" | wc -l)
  (( n >= until_n ))
}
case "$phase" in
  start)
    if [[ $# -eq 0 ]]; then echo "$usage" >&2; exit 2; fi
    command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
    rm -f "$J/DONE" "$J/pid"
    # the job's bash leads its own session (setsid), so its pid is the process group's
    # id: `stop` ends the whole group through it
    setsid nohup bash -c 'echo $$ > '"$J/pid"'; "$@"; echo "exit status $?"; touch '"$J/DONE" \
      _ "$@" > "$J/log" 2>&1 < /dev/null &
    for _ in $(seq 50); do [[ -s $J/pid ]] && break; sleep 0.1; done
    ;;
  watch) ;;
  stop)
    if [[ ! -f $J/pid ]]; then echo "$0: no job named $name here" >&2; exit 1; fi
    pid=$(cat "$J/pid")
    if [[ ! -f $J/DONE ]] && kill -0 "$pid" 2> /dev/null; then
      kill -TERM -- "-$pid" 2> /dev/null
      for _ in $(seq 20); do kill -0 "$pid" 2> /dev/null || break; sleep 0.5; done
      kill -KILL -- "-$pid" 2> /dev/null
      echo "stopped by gpu_job.sh stop" >> "$J/log"
    fi
    pack
    tail -n 5 "$OUT/$name.log"
    echo "=== $name stopped"
    exit 0
    ;;
  *) echo "$usage" >&2; exit 2 ;;
esac
while (( $(date +%s) - t0 < watch_s )) && [[ ! -f $J/DONE ]] && ! reached; do
  sleep "$poll"
  pack
done
pack
tail -n 25 "$OUT/$name.log"
if [[ -f $J/DONE ]]; then
  echo "=== $name DONE"
elif reached; then
  echo "=== $name still running; UNTIL reached ($UNTIL)"
else
  echo "=== $name still running"
fi
echo "=== watched $(( $(date +%s) - t0 ))s"
