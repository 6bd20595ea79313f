"""Compile the physics once for both targets.

Physics is written as plain Python functions inside a factory `build(jit)` that decorates
each function with the `jit` it is given and returns them. Called with `CPU_DEVICE` the
functions become `numba.njit` helpers inlined into the `prange` kernels; called with
`cuda_device` they become `numba.cuda.jit(device=True)` functions for the CUDA kernels.
The arithmetic is the same source text; only the launch and indexing differ.

Kernels (what Python launches: `CPU_KERNEL`, `CPU_SERIAL`, `cuda_kernel`) are cached on disk
(kcache.py). Every function uses numba's numpy error model: a division by zero gives inf or
NaN, which the finite-state checks then name, instead of a ZeroDivisionError from inside a
kernel.
"""
import numba

from . import kcache

ERROR_MODEL = "numpy"

CPU_DEVICE = numba.njit(inline="always", fastmath=True, error_model=ERROR_MODEL)
# Without fastmath, for physics whose two sides must round alike (DEM pairs: no FMA
# contraction or reassociation that could differ between the kernels evaluating a pair).
CPU_DEVICE_EXACT = numba.njit(inline="always", error_model=ERROR_MODEL)


def cpu_kernel(**options):
    """A decorator: numba.njit with `options`, the numpy error model and the disk cache."""
    jit = numba.njit(error_model=ERROR_MODEL, **options)
    return lambda fn: kcache.on_disk(jit(fn), "cpu")


CPU_KERNEL = cpu_kernel(parallel=True, fastmath=True)
CPU_KERNEL_EXACT = cpu_kernel(parallel=True)  # DEM: see CPU_DEVICE_EXACT
CPU_SERIAL = cpu_kernel(fastmath=True)


def cuda_device(fn):
    from numba import cuda
    return cuda.jit(device=True, inline=True)(fn)


def cuda_kernel(fn=None, **options):
    """`@cuda_kernel` or `@cuda_kernel(fastmath=True)`: a CUDA kernel with the disk cache."""
    from numba import cuda
    if fn is None:
        return lambda f: kcache.on_disk(cuda.jit(**options)(f), "cuda")
    return kcache.on_disk(cuda.jit(fn), "cuda")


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
