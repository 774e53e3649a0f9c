#!/bin/bash
# JAX's persistent compilation cache across the device machine's calls and sessions (docs/PERF.md, "Device calls").
# A carried ignored path is gone in the next call that does not carry it, so the cache lives in /tmp/jc on the
# machine (kept while it is warm), seeded once from the carried ./.jax_cache; what the calls add comes back in
# pieces and is merged here, so the next session's first call finds this session's programs compiled.
#   on the device, in a call's prefix:  source tools/device_cache.sh seed    # exports MJX_DRACO_CACHE=/tmp/jc
#   on the device, last in a call:      bash tools/device_cache.sh pack "$OUT"   # $OUT/jc.tgz.NN, the new entries
#   here, after the call:               bash tools/device_cache.sh unpack FILES_AT   # into ./.jax_cache
# unpack keeps the newest entries up to $KEEP_MB (default 20: the carry is 64 MiB with the wheels and the tree).
cmd=${1:-}
case "$cmd" in
  seed)
    if [ ! -d /tmp/jc ]; then
      mkdir -p /tmp/jc && { [ -d .jax_cache ] && cp -r .jax_cache/. /tmp/jc/ || true; }
      touch /tmp/jc/.seeded
    fi
    export MJX_DRACO_CACHE=/tmp/jc
    ;;
  pack)
    out=${2:?usage: device_cache.sh pack OUTDIR}
    [ -f /tmp/jc/.seeded ] || { echo "device_cache.sh: /tmp/jc was not seeded" >&2; exit 1; }
    (cd /tmp/jc && find . -type f -newer .seeded ! -name .seeded -print0 | tar --null -czf /tmp/jc_new.tgz -T -)
    rm -f "$out"/jc.tgz.*
    split -b 15M -d /tmp/jc_new.tgz "$out/jc.tgz."
    ls -la "$out"/jc.tgz.*
    ;;
  unpack)
    src=${2:?usage: device_cache.sh unpack DIR}
    set -euo pipefail
    mkdir -p .jax_cache
    cat "$src"/jc.tgz.* | tar -xz -C .jax_cache
    keep=$(( ${KEEP_MB:-20} * 1024 * 1024 ))
    total=0
    # newest first; drop what does not fit (the autotune cache's small files are kept with the rest)
    while IFS= read -r -d '' f; do
      s=$(stat -c %s "$f")
      if (( total + s > keep )); then rm -f "$f"; else total=$(( total + s )); fi
    done < <(find .jax_cache -type f -printf '%T@ %p\0' | sort -z -rn | cut -z -d' ' -f2-)
    echo "device_cache.sh: .jax_cache holds $(( total / 1024 / 1024 )) MB"
    ;;
  *)
    echo "usage: device_cache.sh seed | pack OUTDIR | unpack DIR" >&2
    exit 2
    ;;
esac
