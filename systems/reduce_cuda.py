"""Per-body force and torque on CUDA (paper section 5.5): the segmented reduction of
systems/reduce.py (its `body_sums_at`), one warp per body. Lane l sums particles first+l,
first+l+32, ... of the body's contiguous range in order, then a fixed shared-memory tree
adds the 32 partial sums: a fixed order, so the result is deterministic (no float atomics).
It differs from the CPU's sequential sum only by rounding."""
import functools

import numpy as np

from . import reduce
from .jit import cuda_kernel, for_target

WARP = 32
BODIES_PER_BLOCK = 4


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    (body_sums_at,) = for_target(reduce.build, "cuda")

    @cuda_kernel  # no fastmath: the body sums round as the CPU's do
    def reduce_bodies_cuda(flags, first, count, bx, px, pforce,
                           # outputs
                           force, torque):
        sh = cuda.shared.array((BODIES_PER_BLOCK, 6, WARP), np.float32)
        t = cuda.threadIdx.x
        lane = t % WARP
        slot = t // WARP
        b = cuda.blockIdx.x * BODIES_PER_BLOCK + slot
        if b < flags.shape[0]:  # lane l: particles l, l + 32, ... of the segment, in order
            fx, fy, fz, tx, ty, tz = body_sums_at(b, lane, WARP, flags, first, count, bx, px,
                                                  pforce)
        else:
            fx = fy = fz = tx = ty = tz = np.float32(0.0)
        sh[slot, 0, lane] = fx
        sh[slot, 1, lane] = fy
        sh[slot, 2, lane] = fz
        sh[slot, 3, lane] = tx
        sh[slot, 4, lane] = ty
        sh[slot, 5, lane] = tz
        cuda.syncthreads()
        off = WARP // 2
        while off > 0:  # fixed tree: deterministic
            if lane < off:
                for c in range(6):
                    sh[slot, c, lane] += sh[slot, c, lane + off]
            cuda.syncthreads()
            off //= 2
        if lane == 0 and b < flags.shape[0]:
            force[b, 0], force[b, 1], force[b, 2] = sh[slot, 0, 0], sh[slot, 1, 0], sh[slot, 2, 0]
            torque[b, 0], torque[b, 1] = sh[slot, 3, 0], sh[slot, 4, 0]
            torque[b, 2] = sh[slot, 5, 0]

    return dict(reduce_bodies=reduce_bodies_cuda)


def reduce_bodies_system_cuda(world, dt_s):
    b, rp = world.tables["body"], world.tables["rigid_particle"]
    n = len(b)
    if n == 0:
        return
    blocks = (n + BODIES_PER_BLOCK - 1) // BODIES_PER_BLOCK
    world.cuda.launch_blocks(
        cuda_kernels()["reduce_bodies"], blocks, WARP * BODIES_PER_BLOCK, b["flags"].on("cuda"),
        b["first_particle"].on("cuda"), b["particle_count"].on("cuda"), b["x"].on("cuda"),
        rp["x"].on("cuda"), rp["force"].on("cuda"), b["force"].device_out((n, 3)),
        b["torque"].device_out((n, 3)))
