#!/usr/bin/env bash
# A file too large for one device call's carry (64 MiB in all), such as the warp-lang
# 1.18.0 wheel that physics='warp' needs (148.8 MB), travels in pieces over back-to-back
# calls on the same warm machine and is put together there.
#
#   bash experiments/carry_pieces.sh split FILE MIB...    here: FILE into .carry1/, .carry2/,
#                                                         ... of MIB MiB each (the last: the rest)
#   bash experiments/carry_pieces.sh gather DEST [NAME]   there, on each call: keep the pieces
#                                                         carried so far (in /tmp); once all
#                                                         have come, write DEST/<FILE's name>
#                                                         and check its sha256 (status 0), else
#                                                         name the pieces still missing (status
#                                                         3); NAME: the status is that file's
#
#   bash experiments/carry_pieces.sh pack-warp FILE       here: warp-lang for CUDA as FILE
#                                                         (.tar.xz, 82.6 MB)
#
# The .carryN folders are git-ignored (.git/info/exclude). The tracked tree travels on every
# call too (about 18 MiB), and .whl (41 MiB) leaves no room beside it, so for physics='warp':
#   bash experiments/carry_pieces.sh pack-warp /tmp/warp.tar.xz
#   bash experiments/carry_pieces.sh split /tmp/warp.tar.xz 41
#   call 1, carry [".whl"] (installs into /tmp/site, which outlives the call); call 2,
#   [".carry1"]; call 3, [".carry2"], each starting `bash experiments/carry_pieces.sh gather
#   /tmp/carried && tar xJf /tmp/carried/warp.tar.xz -C /tmp/site && ...` (the first two
#   end at gather's status 3: a piece still to come)
set -euo pipefail
phase=${1:?split|gather|pack-warp}
case "$phase" in
  split)
    file=${2:?file}
    shift 2
    (( $# > 0 )) || { echo "split: give the size of each piece but the last, in MiB" >&2; exit 2; }
    for mib in "$@"; do
      [[ $mib =~ ^[1-9][0-9]*$ ]] || { echo "split: piece sizes are whole MiB, got '$mib'" >&2; exit 2; }
    done
    # the main checkout's root: that is the tree a device call sends
    top=$(git rev-parse --show-toplevel)
    exclude=$(git rev-parse --git-path info/exclude)
    mkdir -p "$(dirname "$exclude")"
    grep -qxF '/.carry*/' "$exclude" 2>/dev/null || echo '/.carry*/' >> "$exclude"
    rm -rf "$top"/.carry[0-9]*
    name=$(basename "$file")
    sum=$(sha256sum "$file" | cut -d' ' -f1)
    size=$(stat -c %s "$file")
    n=$(( $# + 1 )) offset=0 i=0
    for mib in "$@" 0; do
      i=$(( i + 1 ))
      d="$top/.carry$i"
      mkdir -p "$d"
      if (( mib > 0 )); then
        count=$(( mib * 1048576 ))
      else
        count=$(( size - offset ))
      fi
      (( count > 0 )) || { echo "split: the pieces before piece $i already hold all of $name" >&2; exit 2; }
      dd if="$file" of="$d/piece" iflag=skip_bytes,count_bytes skip="$offset" count="$count" \
        bs=4M status=none
      offset=$(( offset + count ))
      printf '%s %s %s %s\n' "$name" "$sum" "$i" "$n" > "$d/PIECE"
      echo "$d: $(stat -c %s "$d/piece") bytes, piece $i of $n"
    done
    ;;
  pack-warp)
    # warp-lang 1.18.0 for CUDA only, as a .tar.xz to unpack into the device's /tmp/site:
    # without its tests, examples and warp-clang.so (the CPU device's compiler, which warp
    # loads only if present), warp.so recompressed: 82.6 MB for the wheel's 148.8
    out=$(realpath -m "${2:?output .tar.xz}")
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
      --implementation cp --platform manylinux_2_28_x86_64 -d "$tmp" warp-lang==1.18.0
    (cd "$tmp" && unzip -q warp_lang-*.whl && rm -rf warp/tests warp/examples \
      warp/bin/warp-clang.so warp_lang-*.whl)
    tar -C "$tmp" -cf - warp warp_lang-1.18.0.dist-info | xz -T0 -6 > "$out.part"
    mv "$out.part" "$out"
    ls -l "$out"
    ;;
  gather)
    dest=${2:?destination folder}
    only=${3:-}
    # pieces are kept by the checksum of the file they come from, so that pieces of an
    # older split of the same name never mix in; a name's current split is the one whose
    # piece came last
    keep=${CARRY_KEEP:-/tmp/jaxpre-carry-pieces}  # outlives the call on a warm machine
    mkdir -p "$keep" "$dest"
    for d in .carry[0-9]*; do
      [[ -f $d/PIECE ]] || continue
      read -r name sum i n < "$d/PIECE"
      cp "$d/piece" "$keep/$sum.$i"
      printf '%s %s\n' "$sum" "$n" > "$keep/$name.current"
    done
    status=0 found=0
    for cur in "$keep"/*.current; do
      [[ -f $cur ]] || continue
      name=$(basename "$cur" .current)
      [[ -z $only || $name == "$only" ]] || continue
      found=1
      read -r sum n < "$cur"
      missing=()
      for (( i = 1; i <= n; i++ )); do [[ -f $keep/$sum.$i ]] || missing+=("$i"); done
      if (( ${#missing[@]} )); then
        echo "gather: $name: pieces ${missing[*]} of $n still to come"
        status=3
        continue
      fi
      for (( i = 1; i <= n; i++ )); do cat "$keep/$sum.$i"; done > "$dest/$name.part"
      if [[ $(sha256sum "$dest/$name.part" | cut -d' ' -f1) != "$sum" ]]; then
        echo "gather: $name: the $n pieces do not make the file that was split (sha256)" >&2
        rm -f "$dest/$name.part"
        exit 4
      fi
      mv "$dest/$name.part" "$dest/$name"
      echo "gather: $dest/$name whole ($n pieces)"
    done
    if (( ! found )); then
      echo "gather: no pieces${only:+ of $only} carried yet" >&2
      exit 3
    fi
    exit "$status"
    ;;
  *) echo "usage: $0 split FILE MIB... | gather DEST [NAME] | pack-warp FILE" >&2; exit 2 ;;
esac
