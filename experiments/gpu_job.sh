#!/usr/bin/env bash
# A GPU job that outlives one 10-minute device call. `start` launches the command in its
# own process session (setsid), so it goes on between back-to-back calls on the same warm
# machine; every phase then watches it and packs what it has written so far into $OUT, so
# a call that ends (or a machine that is lost) keeps everything up to that moment.
#
#   bash experiments/gpu_job.sh start NAME WATCH_S CMD...   launch CMD, watch for WATCH_S
#   bash experiments/gpu_job.sh watch NAME WATCH_S          watch a running job again
#
# CMD runs with JOB_OUT=/tmp/jaxpre-job-NAME/out in its environment (a folder for its
# results, packed as $OUT/NAME.tgz; CMD's own arguments are not expanded, so name the path
# itself there) and writes its progress to stdout (kept in $OUT/NAME.log). The watch stops
# early when CMD has ended. Set JAXPRE_GIT_REVISION=<commit> on the call's command line:
# the device's copy of the tree has a stale .git, and manifests record that variable instead.
set -u
export PYTHONUNBUFFERED=1
phase=${1:?start|watch}
name=${2:?job name}
watch_s=${3:?seconds to watch}
shift 3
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
case "$phase" in
  start)
    nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
    rm -f "$J/DONE"
    setsid nohup bash -c '"$@"; echo "exit status $?"; touch '"$J/DONE" _ "$@" \
      > "$J/log" 2>&1 < /dev/null &
    ;;
  watch) ;;
  *) echo "usage: $0 start|watch NAME WATCH_S [CMD...]" >&2; exit 2 ;;
esac
while (( $(date +%s) - t0 < watch_s )) && [[ ! -f $J/DONE ]]; do
  sleep 20
  pack
done
pack
tail -n 25 "$OUT/$name.log"
[[ -f $J/DONE ]] && echo "=== $name DONE" || echo "=== $name still running"
echo "=== watched $(( $(date +%s) - t0 ))s"
