"""The fluid's bounding box on CUDA (systems/fluid_box.py): per-block min/max partials in
shared memory (no atomics), then one block reduces the partials into the row
`fluid_box.box`: two launches of fixed shape (a graph replays them), deterministic.
"""
import functools
import math

import numpy as np

from hetflow.schema import EMPTY_BOX

from .jit import cuda_kernel

BLOCK = 256


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda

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

    @cuda.jit(device=True)
    def rows_box(ub, t, rows, width):
        """ub[:3, 0] = min, ub[3:, 0] = max over the boxes rows ((m, 6): [min xyz, max
        xyz]), the block's `width` threads striding over them (every thread calls it; ends
        synchronised). EMPTY_BOX for no rows. Also the broad phase's (broadphase_cuda)."""
        for d in range(3):
            ub[d, t] = np.float32(EMPTY_BOX[0])
            ub[3 + d, t] = np.float32(EMPTY_BOX[3])
        for k in range(t, rows.shape[0], width):
            for d in range(3):
                ub[d, t] = min(ub[d, t], rows[k, d])
                ub[3 + d, t] = max(ub[3 + d, t], rows[k, 3 + d])
        box_reduce(ub, t, width)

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
        rows_box(ub, t, part, BLOCK)
        if t < 6:
            box[0, t] = ub[t, 0]

    @cuda_kernel
    def box_empty_cuda(box):
        t = cuda.threadIdx.x
        if t < 3:
            box[0, t] = np.float32(EMPTY_BOX[0])
            box[0, 3 + t] = np.float32(EMPTY_BOX[3])

    return dict(partials=box_partials_cuda, finish=box_finish_cuda, empty=box_empty_cuda,
                box_reduce=box_reduce, rows_box=rows_box)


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
