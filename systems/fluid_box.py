"""The fluid's bounding box as a reduction where the fluid lives (issue 16).

The CPU broad phase (paper section 5.2) tests every body's AABB against the fluid's AABB.
In the paper's layout the fluid lives on the GPU; taking its box on the CPU would copy all
of fluid.x (12 bytes a particle) to the host every substep. This system reduces fluid.x to
one row `fluid_box.box` = [min xyz, max xyz] on the device that holds the fluid, so only
those 24 bytes cross to the broad phase. Unpadded (the broad phase pads it by its reach);
EMPTY_BOX when there is no fluid.

CPU: one serial pass (broadphase.aabb_cpu, no padding). CUDA: per-block min/max partials
in shared memory (no atomics), then one block reduces the partials into the row: two
launches of fixed shape (a graph replays them), deterministic.
"""
import math

import numpy as np

from hetflow.schema import EMPTY_BOX

from .broadphase import aabb_cpu

BLOCK = 256
_cuda = {}


def fluid_box_cpu(world, dt_s):
    box = world.tables["fluid_box"]["box"].host
    x = world.fluid.host("x")
    if len(x) == 0:
        box[0] = EMPTY_BOX
        return
    lo, hi = np.empty((1, 3), np.float32), np.empty((1, 3), np.float32)
    aabb_cpu(x, np.float32(0.0), lo, hi)
    box[0, :3], box[0, 3:] = lo[0], hi[0]


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda

    from .jit import cuda_kernel

    @cuda.jit(device=True)
    def box_reduce(ub, t, width):
        """ub[:3, 0] = min, ub[3:, 0] = max over the block's `width` columns of the shared
        (6, width) array ub (every thread of the block calls it; ends synchronised). Also
        the broad phase's (broadphase_cuda)."""
        cuda.syncthreads()
        step = width // 2
        while step > 0:
            if t < step:
                for d in range(3):
                    ub[d, t] = min(ub[d, t], ub[d, t + step])
                    ub[3 + d, t] = max(ub[3 + d, t], ub[3 + d, t + step])
            cuda.syncthreads()
            step //= 2

    @cuda_kernel
    def box_partials_cuda(x, part):
        """part[block] = [min xyz, max xyz] of the block's rows of x."""
        ub = cuda.shared.array((6, BLOCK), np.float32)
        i, t = cuda.grid(1), cuda.threadIdx.x
        for d in range(3):
            ub[d, t] = np.float32(math.inf)
            ub[3 + d, t] = np.float32(-math.inf)
        if i < x.shape[0]:
            for d in range(3):
                ub[d, t] = x[i, d]
                ub[3 + d, t] = x[i, d]
        box_reduce(ub, t, BLOCK)
        if t < 6:
            part[cuda.blockIdx.x, t] = ub[t, 0]

    @cuda_kernel
    def box_finish_cuda(part, box):
        """box[0] = the min / max over the partials (one block strides over them)."""
        ub = cuda.shared.array((6, BLOCK), np.float32)
        t = cuda.threadIdx.x
        for d in range(3):
            ub[d, t] = np.float32(math.inf)
            ub[3 + d, t] = np.float32(-math.inf)
        for k in range(t, part.shape[0], BLOCK):
            for d in range(3):
                ub[d, t] = min(ub[d, t], part[k, d])
                ub[3 + d, t] = max(ub[3 + d, t], part[k, 3 + d])
        box_reduce(ub, t, BLOCK)
        if t < 6:
            box[0, t] = ub[t, 0]

    @cuda_kernel
    def box_empty_cuda(box):
        t = cuda.threadIdx.x
        if t < 3:
            box[0, t] = np.float32(EMPTY_BOX[0])
            box[0, 3 + t] = np.float32(EMPTY_BOX[3])

    _cuda.update(partials=box_partials_cuda, finish=box_finish_cuda, empty=box_empty_cuda,
                 box_reduce=box_reduce)
    return _cuda


def fluid_box_cuda(world, dt_s):
    k, ctx = cuda_kernels(), world.cuda
    box = world.tables["fluid_box"]["box"]
    out = box.device_out((1, 6))
    n = len(world.fluid)
    if n == 0:
        ctx.launch_blocks(k["empty"], 1, 32, out)
        return
    blocks = (n + BLOCK - 1) // BLOCK
    part = ctx.scratch_array("fluid_box.partials", (blocks, 6), np.float32)
    ctx.launch_blocks(k["partials"], blocks, BLOCK, world.fluid["x"].on("cuda"), part)
    ctx.launch_blocks(k["finish"], 1, BLOCK, part, out)


def _system():
    from hetflow.scheduler import System
    return System("fluid_box", reads=("fluid.x",), writes=("fluid_box.box",),
                  cpu=fluid_box_cpu, cuda=fluid_box_cuda, checks=(),
                  doc="fluid AABB as a reduction where the fluid lives (24 bytes cross "
                      "to a broad phase on the other device, not fluid.x)")


FLUID_BOX = _system()
