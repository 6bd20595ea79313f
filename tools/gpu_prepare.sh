#!/bin/bash
# Build what the GPU calls carry (docs/gpu.md), in .gpu/ (ignored by git; a fresh checkout
# has none): run from the repository root, once per machine, before the first device call.
#   tools/gpu_prepare.sh [BASE_REV]   site.tar.xz, base.tar.xz (BASE_REV, default f913d27:
#                                      the sources `gpu_check.sh compare` measures against)
#   tools/gpu_prepare.sh --warp       also warp.part0 / warp.part1 (bench peer; ~5 min)
# The site archive carries pytest (the GPU machine has none) and pytest-xdist (the CUDA
# tests in 8 processes: a bare machine compiles every kernel first).
set -euo pipefail
root=$(git rev-parse --show-toplevel)
cd "$root"
warp=0; base=f913d27
for arg in "$@"; do
  case "$arg" in --warp) warp=1 ;; *) base=$arg ;; esac
done
mkdir -p .gpu
GPU_SITE_EXTRA="pytest pluggy iniconfig packaging hypothesis sortedcontainers attrs \
pytest-xdist execnet" ../shared/tools/gpu-site
git archive --format=tar "$base" | xz -9 > .gpu/base.tar.xz
echo "built .gpu/base.tar.xz ($base)"
if [ "$warp" = 1 ] && [ ! -s .gpu/warp.part1 ]; then
  tmp=$(mktemp -d)
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
    --implementation cp --platform manylinux_2_28_x86_64 --platform manylinux_2_34_x86_64 \
    --platform manylinux2014_x86_64 -d "$tmp/whl" warp-lang
  mkdir -p "$tmp/site" && unzip -q -o "$tmp"/whl/*.whl -d "$tmp/site"
  tar -C "$tmp/site" --exclude=warp/bin/warp-clang.so --exclude=warp/tests \
    --exclude='warp/examples/assets' --exclude='__pycache__' -cf - warp | xz -9 -T2 \
    > "$tmp/warp.tar.xz"
  split -b 40000000 -d -a 1 "$tmp/warp.tar.xz" .gpu/warp.part
  rm -rf "$tmp"
  echo "built .gpu/warp.part0, .gpu/warp.part1"
fi
ls -la .gpu
