"""The fluid's semi-implicit Euler on CUDA (paper section 5.5): one thread per particle, the
kernel generated with the CPU's from integrate.py's per-item function (`INTEGRATE`,
jit.item_kernels), so the two cannot drift.
"""
import functools

from .integrate import INTEGRATE


@functools.cache
def cuda_kernels():
    return dict(integrate=INTEGRATE.cuda())


def integrate_system_cuda(world, dt_s):
    """dt and gravity come from world.cuda.step, refreshed by the scheduler each substep
    (from `step_constants`), so the launch is the same every step (graph replay)."""
    f = world.fluid
    INTEGRATE.launch_cuda(world.cuda, f["x"].on("cuda"), f["v"].on("cuda"), f["a"].on("cuda"),
                          world.cuda.step)
