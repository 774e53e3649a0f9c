#!/bin/bash
# Pack warp-lang (MuJoCo Warp's runtime, for `python -m eval.bench.backends --impls jax,warp`) for the GPU machine,
# in pieces that fit its carry: 64 MiB a call, the working tree (about 11 MB) included, so two 21 MB pieces a call.
# The GPU bundle leaves out warp's CPU compiler (warp-clang.so: warp loads it only if present), tests and examples:
# about 83 MB as tar.xz (the wheel is 150 MB). Run from the project root; the pieces go to ./.warp (ignored by git).
#   bash tools/warp_bundle.sh [VERSION]          # default 1.20.1, the version checked on CPU against C MuJoCo
# Then on a warm machine: carry [".warp/warp.tar.xz.00", ".warp/warp.tar.xz.01"] in one call and the rest in the next
# (ignored paths a call brought stay there while the machine is warm), and once all are there:
#   cat .warp/warp.tar.xz.* | tar -xJ -C /tmp/site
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
