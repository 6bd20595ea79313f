"""The fluid's semi-implicit Euler on CUDA (paper section 5.5): one thread per particle over
systems/integrate.py's `build` factory (euler_axis), the same arithmetic as the CPU kernel.
"""
from . import integrate
from .jit import cuda_kernel, for_target

_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    _, euler_axis_d = for_target(integrate.build, "cuda")

    @cuda_kernel  # no fastmath: as the CPU kernel rounds (memory-bound either way)
    def integrate_cuda(x, v, a, s):
        i = cuda.grid(1)
        if i < x.shape[0]:
            for d in range(3):
                x[i, d], v[i, d] = euler_axis_d(x[i, d], v[i, d], a[i, d], s, d)

    _cuda.update(integrate=integrate_cuda)
    return _cuda


def integrate_system_cuda(world, dt_s):
    """dt and gravity come from world.cuda.step, refreshed by the scheduler each substep
    (from `step_constants`), so the launch is the same every step (graph replay)."""
    f = world.fluid
    x = f["x"].on("cuda")
    world.cuda.launch(cuda_kernels()["integrate"], x.shape[0], x, f["v"].on("cuda"),
                      f["a"].on("cuda"), world.cuda.step)
