"""Compile the physics once for both targets.

Physics is written as plain Python functions inside a factory `build(jit)` that decorates
each function with the `jit` it is given and returns them. Called with `CPU_DEVICE` the
functions become `numba.njit` helpers inlined into the `prange` kernels; called with
`cuda_device` they become `numba.cuda.jit(device=True)` functions for the CUDA kernels.
The arithmetic is the same source text; only the launch and indexing differ.
"""
import numba

CPU_DEVICE = numba.njit(inline="always", fastmath=True)
# Without fastmath, for physics whose two sides must round alike (DEM pairs: no FMA
# contraction or reassociation that could differ between the kernels evaluating a pair).
CPU_DEVICE_EXACT = numba.njit(inline="always")
CPU_KERNEL = numba.njit(parallel=True, fastmath=True)
CPU_SERIAL = numba.njit(fastmath=True)


def cuda_device(fn):
    from numba import cuda
    return cuda.jit(device=True, inline=True)(fn)


_cache = {}


_JITS = {"cpu": CPU_DEVICE, "cpu_exact": CPU_DEVICE_EXACT}


def for_target(build, target):
    """The functions `build` makes for "cpu", "cpu_exact" (no fastmath) or "cuda", built
    once per target."""
    key = (build, target)
    if key not in _cache:
        if target != "cuda" and target not in _JITS:
            raise ValueError(f"unknown target {target!r}: use 'cpu', 'cpu_exact' or 'cuda'")
        _cache[key] = build(cuda_device if target == "cuda" else _JITS[target])
    return _cache[key]
