#!/bin/bash
# Run on the GPU machine from the repository root (docs/gpu.md): unpack the site archive,
# put hetflow on the path, then run what the arguments name:
#   tools/gpu_check.sh tests          CUDA tests on the real GPU
#   tools/gpu_check.sh bench ARGS...  hetflow bench gpu ARGS
#   tools/gpu_check.sh startup ARGS.. hetflow bench startup --backend cuda ARGS (kernel cache)
#   tools/gpu_check.sh compare TARBALL ARGS..  hetflow bench gpu ARGS for the sources in
#                                      TARBALL (git archive of the commit before, e.g.
#                                      .gpu/base.tar.xz) then for this tree, twice each
#                                      alternating (before/after in one run, same card)
#   tools/gpu_check.sh groups ARGS..   the fluid sizes at 1..16 threads per particle
#   tools/gpu_check.sh sched DIR       issue 16: bench paper --placements (S1-S4, small
#                                      scenes, render load 4 ms, overlap off), JSON in DIR;
#                                      then the body-grid broad phase and S4 settled (30
#                                      frames) on CUDA
#   tools/gpu_check.sh frame [CF RB [PLACEMENT]]  host profile of frames (tools/prof_frame.py;
#                                      all CUDA by default; ~90 s of compiles first on a
#                                      bare machine)
#   tools/gpu_check.sh warp-stage     copy .gpu/warp.part0 (the first half of Warp) to /tmp
#   tools/gpu_check.sh peer ARGS..     join it with .gpu/warp.part1, hetflow bench peer ARGS
#   tools/gpu_check.sh first DIR       the call that resolves the most (<= 9.5 min): CUDA tests
#                                      (with the broad phase's, access spy's, jit's), the 1M
#                                      step's kernel profile, S4 before/after
#                                      (.gpu/base.tar.xz), startup
#   tools/gpu_check.sh short DIR       `first` in ~7.8 min (paper-s4's start left out, fewer
#                                      steps)
#   tools/gpu_check.sh all DIR         everything one device call should bring back, each
#                                      step under its own time limit (<= 9 min in all), logs
#                                      and JSON in DIR (e.g. $OUT), most important first
mkdir -p /tmp/site; [ -d /tmp/site/numba ] || tar -C /tmp/site -xJf .gpu/site.tar.xz
mkdir -p /tmp/hf; ln -sfn "$PWD/engine" /tmp/hf/hetflow
export PYTHONPATH=/tmp/site:/tmp/hf PYTHONUNBUFFERED=1 HETFLOW_REAL_GPU=1
what=$1; shift
step() {  # step NAME SECONDS COMMAND...: run it under its limit, log to $out/NAME.log, summarise
  local name=$1 limit=$2; shift 2
  timeout "$limit" "$@" > "$out/$name.log" 2>&1
  echo "$name rc=$? at $(( $(date +%s) - t0 )) s"
  grep -hE "steps/s|steps_per_s|ms_per|passed|failed|FAILED|compiled" "$out/$name.log" | tail -12 | cut -c1-220
}
self="bash $0"
case "$what" in
  tests)  # one process per test file, 8 at once where pytest-xdist travelled in the site
    # archive: a bare machine compiles every kernel first (13 fluid tests took ~180 s in one
    # process on an H100, 2026-12-24), and the compiles are CPU-bound; the kernel cache in
    # $NUMBA_CACHE_DIR is shared by the processes (systems/kcache.py). The sm_90 PTX check is
    # left to CI: it compiles every kernel with NVVM alone (~1 min), which the card's own
    # compiles in the other tests repeat, and its float64 scan is of the code, not the card.
    jobs=""; python3 -c "import xdist" 2>/dev/null && jobs="-n ${GPU_TEST_JOBS:-8} --dist loadfile"
    python3 -m pytest -q -p no:cacheprovider $jobs tests/test_cuda_*.py \
      --deselect tests/test_cuda_fluid.py::test_every_launched_kernel_compiles_for_sm90_without_float64 "$@" ;;
  bench) python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'gpu'] + sys.argv[1:]))" "$@" ;;
  frame) python3 -m hetflow.tools.prof_frame "$@" ;;
  startup) python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'startup', '--backend', 'cuda'] + sys.argv[1:]))" "$@" ;;
  all)
    out=${1:?usage: $0 all DIR}; mkdir -p "$out"; t0=$(date +%s)
    nvidia-smi -L
    step paper 90 $self bench --fluid 8 --paper --steps 200 --json --out "$out/paper.json"
    step tests 200 $self tests -v
    step fluid 120 $self bench --fluid 65536,262144,1048576 --teapots 0,1000,10000 \
      --steps 200 --json --out "$out/fluid.json"
    for g in 1 4; do
      HETFLOW_CUDA_MAX_GROUP=$g step "s4_group$g" 40 $self bench --fluid 8 --paper \
        --scenes S4 --steps 200 --no-profile --json --out "$out/s4_group$g.json"
    done
    HETFLOW_CUDA_LANES=0 step s4_one_stream 40 $self bench --fluid 8 --paper --scenes S4 \
      --steps 200 --no-profile --json --out "$out/s4_one_stream.json" ;;
  first)
    out=${1:?usage: $0 first DIR}; mkdir -p "$out"; t0=$(date +%s)
    nvidia-smi -L
    # a bare machine compiles every kernel first: the tests get the most time (2026-12-24
    # 18:05, H200: 20 of the 47 test items in 130 s, 8 processes; 121 s for 64 tests at
    # 14:33 before the split-form tests). -v: a line per test as it ends, so a run cut off by
    # its limit still says what passed. Then the per-kernel profile of the 1M step (the
    # split SPH form: what its image kernels cost) and S4 before/after.
    step tests 300 $self tests -v tests/test_broadphase.py tests/test_jit.py tests/test_access.py tests/test_dem_kinematic.py
    step prof_1m 60 $self bench --fluid 1048576 --teapots 0,10000 --steps 50 --json
    step cmp_s4 120 $self compare .gpu/base.tar.xz --fluid 8 --paper --scenes S4 --steps 200 --no-profile --json
    step startup 100 $self startup --scenes dam-break,paper-s1 --repeats 2 --json ;;
  short)  # `first` within ~8 min of device time left: tests, startup, S4 and 1M before/after
    out=${1:?usage: $0 short DIR}; mkdir -p "$out"; t0=$(date +%s)
    nvidia-smi -L
    step tests 245 $self tests -v -x tests/test_broadphase.py tests/test_jit.py tests/test_access.py tests/test_dem_kinematic.py
    step startup 60 $self startup --scenes dam-break,paper-s1 --repeats 2 --json
    step cmp_s4 70 $self compare .gpu/base.tar.xz --fluid 8 --paper --scenes S4 --steps 200 --no-profile --json
    step cmp_1m 80 $self compare .gpu/base.tar.xz --fluid 1048576 --teapots 0,10000 --steps 50 --no-profile --json ;;
  groups)  # threads per particle (coop_cuda.group_for) at the fluid sizes: the rule's check
    for g in 1 2 4 8 16; do
      echo "== HETFLOW_CUDA_MAX_GROUP=$g"
      HETFLOW_CUDA_MAX_GROUP=$g HETFLOW_CUDA_FILL_THREADS=1000000000 bash "$0" bench --fluid 65536,262144 --steps 200 --no-profile "$@"
    done ;;
  sched)  # issue 16: every placement of S1-S4, small scenes and the render load (< 6 min)
    out=${1:?usage: $0 sched DIR}; mkdir -p "$out"; t0=$(date +%s)
    run() { local name=$1 limit=$2; shift 2
      timeout "$limit" python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'paper'] + sys.argv[1:]))" "$@" --out "$out/$name.json" > "$out/$name.log" 2>&1
      echo "$name rc=$? at $(( $(date +%s) - t0 )) s"; grep -E "FPS|auto chose|paper:" "$out/$name.log" | cut -c1-200; }
    nvidia-smi -L
    run paper 110 --scenes S1,S2,S3,S4 --placements cpu,gpu-bound,paper,cuda,auto --steps 100 --warmup 10
    run small 50 --scenes 512x10,2048x20,8192x50 --placements cpu,paper,cuda,auto --steps 100 --warmup 10
    run render4 40 --scenes S4 --placements cpu,paper,cuda,auto --steps 60 --warmup 5 --render-load-ms 4
    HETFLOW_OVERLAP=0 run paper_serial 25 --scenes S4 --placements paper --steps 100 --warmup 10
    timeout 30 python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'broadphase'] + sys.argv[1:]))" \
      --backend cuda --bodies 10000 --scenes lattice,pile,S1,S4 --json > "$out/broad.json" 2> "$out/broad.log"
    echo "broad rc=$? at $(( $(date +%s) - t0 )) s"
    # S4 once its teapots lie in the fluid and on the floor (30 untimed frames), all-CUDA
    timeout 60 python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'paper'] + sys.argv[1:]))" \
      --backend cuda --scenes S4 --settle-frames 30 --steps 200 --json > "$out/s4_settled.json" 2> "$out/s4_settled.log"
    echo "s4_settled rc=$? at $(( $(date +%s) - t0 )) s"
    # the device tool brings back at most 8 files: one archive of them all
    (cd "$out" && tar czf sched.tgz --remove-files ./*.json ./*.log) ;;
  warp-stage)  # first of two calls that bring Warp (80 MB packed, over one call's carry)
    cp .gpu/warp.part0 /tmp/warp.part0 && ls -la /tmp/warp.part0 ;;
  peer)  # second call: join the halves into /tmp/site, then hetflow bench peer ARGS
    [ -d /tmp/site/warp ] || cat /tmp/warp.part0 .gpu/warp.part1 | tar -C /tmp/site -xJ
    python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'peer'] + sys.argv[1:]))" "$@" ;;
  compare)
    tarball=${1:?usage: $0 compare TARBALL ARGS...}; shift
    mkdir -p /tmp/base/src /tmp/base/hf
    [ -d /tmp/base/src/engine ] || tar -C /tmp/base/src -xJf "$tarball"
    ln -sfn /tmp/base/src/engine /tmp/base/hf/hetflow
    bench() { python3 -c "from hetflow.cli import main; import sys; sys.exit(main(['bench', 'gpu'] + sys.argv[1:]))" "$@"; }
    for round in 1 2; do
      echo "== before (round $round)"; PYTHONPATH=/tmp/site:/tmp/base/hf bench "$@"
      echo "== after (round $round)"; bench "$@"
    done ;;
  *) echo "usage: $0 tests|bench|startup|frame|compare|groups|sched|warp-stage|peer|first|short|all ..."; exit 2 ;;
esac
