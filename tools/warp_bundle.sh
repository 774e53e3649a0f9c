#!/bin/bash
# Pack warp-lang (MuJoCo Warp's runtime, for `python -m eval.bench.backends --impls jax,warp`) for the GPU machine,
# in pieces that fit its carry: 64 MiB a call, the working tree (about 11 MB) included, so two 21 MB pieces a call.
# The GPU bundle leaves out warp's CPU compiler (warp-clang.so: warp loads it only if present), tests and examples:
# about 83 MB as tar.xz (the wheel is 150 MB). Run from the project root; the pieces go to ./.warp (ignored by git).
#   bash tools/warp_bundle.sh [VERSION]          # default 1.20.1, the version checked on CPU against C MuJoCo
# Then on a warm machine, two calls: the first carries [".warp/warp.tar.xz.00", ".warp/warp.tar.xz.01"] and copies
# them out of the checkout (a carried ignored path is gone in the next call that does not carry it):
#   mkdir -p /tmp/w && cp .warp/warp.tar.xz.0[01] /tmp/w/
# the second carries [".warp/warp.tar.xz.02", ".warp/warp.tar.xz.03"] and unpacks:
#   cat /tmp/w/warp.tar.xz.0[01] .warp/warp.tar.xz.0[23] | tar -xJ -C /tmp/site
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
grep -qxF '/.warp/' .git/info/exclude 2>/dev/null || echo '/.warp/' >> .git/info/exclude
ver=${1:-1.20.1}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
  --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 -d "$tmp" "warp-lang==$ver"
(cd "$tmp" && python3 -m zipfile -e warp_lang-*.whl unpacked)
rm -rf .warp && mkdir -p .warp
tar -C "$tmp/unpacked" -cf - --exclude=warp/tests --exclude=warp/examples --exclude=__pycache__ \
  --exclude=warp/bin/warp-clang.so warp "warp_lang-$ver.dist-info" | xz -T0 -6 | split -b 21M -d - .warp/warp.tar.xz.
ls -la .warp
