"""Compile the physics once for both targets.

Physics is written as plain Python functions inside a factory `build(jit)` that decorates
each function with the `jit` it is given and returns them. Called with `CPU_DEVICE` the
functions become `numba.njit` helpers inlined into the `prange` kernels; called with
`cuda_device` they become `numba.cuda.jit(device=True)` functions for the CUDA kernels.
The arithmetic is the same source text; only the launch and indexing differ.
"""
import numba

CPU_DEVICE = numba.njit(inline="always", fastmath=True)
CPU_KERNEL = numba.njit(parallel=True, fastmath=True)
CPU_SERIAL = numba.njit(fastmath=True)


def cuda_device(fn):
    from numba import cuda
    return cuda.jit(device=True, inline=True)(fn)


_cache = {}


def for_target(build, target):
    """The functions `build` makes for "cpu" or "cuda", built once per target."""
    key = (build, target)
    if key not in _cache:
        _cache[key] = build(CPU_DEVICE if target == "cpu" else cuda_device)
    return _cache[key]
