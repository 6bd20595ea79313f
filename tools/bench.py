"""`hetflow bench ...`: speed is measured here, never in tests.

Each benchmark module exposes `add_bench_cli(bench_subparsers)`. Every benchmark takes --json
and then prints exactly one JSON object with its figures."""
import importlib
import json
import time

import numpy as np

BENCH_MODULES = (
    "hetflow.tools.bench_fluid",     # fluid only, CPU or CUDA
    "hetflow.tools.bench_paper",     # paper scenes S1-S4, culling on/off (Table 1/2)
    "hetflow.tools.bench_gpu",       # GPU scaling series, launches per step
    "hetflow.tools.bench_record",    # Rerun recording overhead
    "hetflow.tools.voxelize_bench",  # mesh -> particles
    "hetflow.tools.bench_startup",   # cold / warm time to the first frame (kernel cache)
    "hetflow.tools.bench_fuzz",      # hypothesis fuzz suite, many examples (issue 14)
    "hetflow.tools.bench_soak",      # busy scene for N frames: memory and errors (issue 14)
    "hetflow.tools.bench_validate",  # dam-break convergence vs K&O, resting column (issue 14)
    "hetflow.tools.bench_peer",      # beside NVIDIA Warp's example_sph (issue 17)
    "hetflow.tools.bench_forms",     # CPU cost of alternative algorithms (issue 13)
    "hetflow.tools.bench_broadphase",  # body grid vs the former broad-phase forms (issue 13)
)


def add_cli(sub):
    bench = sub.add_parser("bench", help="benchmarks (fluid, paper, voxelize, ...)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(name).add_bench_cli(bench_sub)


def emit(out, as_json, header, row):
    """A benchmark's output: with --json exactly one JSON object (`out`), else `header` and
    `row(result)` for each of out["results"]. Returns the command's exit status (0)."""
    if as_json:
        print(json.dumps(out))
        return 0
    print(header)
    for r in out["results"]:
        print(row(r))
    return 0


def alternate(forms, reps):
    """Median ms per call of each of `forms` (name -> callable), run `reps` times in
    alternating order (forward, then backward), so that a drift of the machine's speed
    falls on all of them alike."""
    times = {k: [] for k in forms}
    for r in range(reps):
        order = list(forms.items()) if r % 2 == 0 else list(forms.items())[::-1]
        for name, fn in order:
            t0 = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - t0))
    return {k: float(np.median(v)) for k, v in times.items()}
