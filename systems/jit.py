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


# Every kernel made by cuda_kernel, by "module.qualname" of its Python function: what
# tools/ptx_check.py compiles for sm_90 with the argument types it was launched with.
CUDA_KERNELS = {}


def kernel_key(fn):
    return f"{fn.__module__}.{fn.__qualname__}"


def cuda_kernel(fn=None, **options):
    """`@cuda_kernel` or `@cuda_kernel(fastmath=True)`: a CUDA kernel with the disk cache.
    `max_registers=N` holds ptxas to N registers a thread (more resident threads, at the
    price of spills; 0 or None: ptxas' own choice); the simulator has no registers and
    takes no such option."""
    from numba import cuda
    from numba.cuda import config
    if not options.get("max_registers") or config.ENABLE_CUDASIM:
        options.pop("max_registers", None)

    def make(f):
        kernel = kcache.on_disk(cuda.jit(**options)(f), "cuda")
        CUDA_KERNELS[kernel_key(f)] = kernel
        return kernel
    return make if fn is None else make(fn)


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


# --- one launcher for both targets (issue 13) ----------------------------------------------
def _named(functions, name):
    for fn in functions:
        if getattr(fn, "py_func", fn).__name__ == name:
            return fn
    raise ValueError(f"the build factory makes no function named {name!r}")


_LOOPS = {
    "cpu": ("def {kernel}({args}):\n"
            "    for i in prange({first}.shape[0]):\n"
            "        fn(i, {args})\n"),
    "cuda": ("def {kernel}({args}):\n"
             "    i = cuda.grid(1)\n"
             "    if i < {first}.shape[0]:\n"
             "        fn(i, {args})\n"),
}


def _generate(target, kernel, args, over, fn, namespace):
    """The loop of one target around fn(i, *args) for every row i of the argument `over`,
    as a function of the named arguments (compiled under jit.py's file name, which the
    kernel cache digests)."""
    src = _LOOPS[target].format(kernel=kernel, args=", ".join(args), first=over)
    scope = dict(namespace, fn=fn, __name__=__name__)  # a module the disk cache can import
    exec(compile(src, __file__, "exec"), scope)
    return scope[kernel]


class ItemKernels:
    """One per-item function of a `build` factory, fn(i, *args) for every row i of the
    argument `over` (default: the first), as the kernels of both targets, generated from
    the argument names (inputs, then outputs): `cpu` (a prange loop), `serial` (the same
    loop compiled serially, for few items) and `cuda()` (one thread per item, compiled on
    first use). Both targets run the same loop body, so they cannot drift;
    `launch_cuda(ctx, *arrays)` launches it. The kernels are named `kernel` (default: the
    function's name) + "_cpu" / "_cuda"."""

    def __init__(self, build, name, args, over=None, kernel=None, cpu=None,
                 cuda_options=None):
        from numba import prange
        self.name, self.args, self.kernel = name, tuple(args), kernel or name
        self.over = over or self.args[0]
        if self.over not in self.args:
            raise ValueError(f"{name}: the items' argument {self.over!r} is not among "
                             f"its arguments {self.args}")
        self._build, self._cuda_options, self._cuda = build, cuda_options or {}, None
        loop = _generate("cpu", f"{self.kernel}_cpu", self.args, self.over,
                         _named(for_target(build, "cpu"), name), {"prange": prange})
        self.cpu = (cpu or CPU_KERNEL)(loop)
        self.serial = CPU_SERIAL(loop)

    def cuda(self):
        if self._cuda is None:
            from numba import cuda
            fn = _named(for_target(self._build, "cuda"), self.name)
            loop = _generate("cuda", f"{self.kernel}_cuda", self.args, self.over, fn,
                             {"cuda": cuda})
            self._cuda = cuda_kernel(**self._cuda_options)(loop)
        return self._cuda

    def launch_cuda(self, ctx, *arrays, block=None):
        kw = {} if block is None else {"block": block}
        items = arrays[self.args.index(self.over)].shape[0]
        ctx.launch(self.cuda(), items, *arrays, **kw)


def item_kernels(build, name, args, **options):
    """ItemKernels(build, name, args): the prange and CUDA kernels of a per-item function."""
    return ItemKernels(build, name, args, **options)
