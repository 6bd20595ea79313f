#!/bin/bash
# Run on the GPU machine from the repository root (docs/gpu.md): unpack the site archive,
# put hetflow on the path, then run what the arguments name:
#   tools/gpu_check.sh tests          CUDA tests on the real GPU
#   tools/gpu_check.sh bench ARGS...  hetflow bench gpu ARGS
mkdir -p /tmp/site; [ -d /tmp/site/numba ] || tar -C /tmp/site -xJf .gpu/site.tar.xz
mkdir -p /tmp/hf; ln -sfn "$PWD/engine" /tmp/hf/hetflow
export PYTHONPATH=/tmp/site:/tmp/hf PYTHONUNBUFFERED=1 HETFLOW_REAL_GPU=1
what=$1; shift
case "$what" in
  tests) python3 -m pytest -q -p no:cacheprovider tests/test_cuda_*.py "$@" ;;
  bench) python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'gpu'] + sys.argv[1:]))" "$@" ;;
  *) echo "usage: $0 tests|bench ..."; exit 2 ;;
esac
