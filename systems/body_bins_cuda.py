"""The F bodies' particles by fluid-grid cell (systems/body_bins.py) on CUDA, in four
launches: the key of body_bins' `build` (one definition for both targets) with the rigid
sort's atomic ranks and sentinel bucket (rigidgrid_cuda's rank_with_sentinel) in one kernel,
the fluid sort's scan and scatter, then each F slot copied to its stable row
(grid_cuda.stable_row: slot order inside a cell, as the CPU's counting sort). Every sorted
slot is keyed (the culled and non-F ones get the sentinel), so the launch shapes are fixed
(graph replay)."""
import functools

import numpy as np

from . import grid_cuda, rigidgrid_cuda
from .body_bins import build
from .jit import cuda_kernel, for_target


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    sentinel_key, bin_key, put_bin_row = for_target(build, "cuda")
    stable_row = grid_cuda.cuda_kernels()["stable_row"]
    rank_with_sentinel = rigidgrid_cuda.cuda_kernels()["rank_with_sentinel"]

    @cuda_kernel
    def bin_count_cuda(sx, sbody, bflags, grid_f, grid_i,
                       # outputs
                       key, rank, count):
        """bin_key of each sorted slot and its atomic rank in that bucket."""
        k = cuda.grid(1)
        live = k < sx.shape[0]
        sentinel = sentinel_key(grid_i)
        c = sentinel
        if live:
            bin_key(k, sx, sbody, bflags, grid_f, grid_i, key)
            c = key[k]
        rank_with_sentinel(k, c, live, sentinel, count, rank)

    @cuda_kernel
    def gather_bins_cuda(order, key, cell_start, sentinel, sx, sv, sbody, bradius,
                         # outputs
                         bx, bv, brad, bbody):
        """Each F slot (key != sentinel) to its stable row of body_bin."""
        k = cuda.grid(1)
        if k < order.shape[0] and key[order[k]] != sentinel:
            i, r = stable_row(order, key, cell_start, k)
            put_bin_row(r, i, sx, sv, sbody, bradius, bx, bv, brad, bbody)

    return dict(count=bin_count_cuda, gather=gather_bins_cuda)


def bin_body_particles_cuda(world, dt_s):
    ctx = world.cuda
    srt, body = world.tables["rigid_sorted"], world.tables["body"]
    spec = world.fluid_grid_spec
    n, ncells = len(srt), spec.ncells
    cell_start = world.tables["body_bin_grid"]["cell_start"].device_out((ncells + 2,))
    bins = world.tables["body_bin"]
    bx, bv = bins["x"].device_out((n, 3)), bins["v"].device_out((n, 3))
    brad, bbody = bins["radius_m"].device_out((n,)), bins["body"].device_out((n,))
    if n == 0:
        return
    grid_f, grid_i = spec.packed()
    sx, sbody = srt["x"].on("cuda"), srt["body"].on("cuda")
    key = ctx.scratch_array("body_bin.key", n, np.int32)
    rank = ctx.scratch_array("body_bin.rank", n, np.int32)
    order = ctx.scratch_array("body_bin.order", n, np.int32)
    count = grid_cuda.zeroed_counts(ctx, ncells + 1, "body_bin")
    k = cuda_kernels()
    ctx.launch(k["count"], n, sx, sbody, body["flags"].on("cuda"),
               ctx.const("fluid.grid_f", grid_f), ctx.const("fluid.grid_i", grid_i), key, rank,
               count)
    grid_cuda.scan_scatter_cuda(ctx, count, key, rank, cell_start, order, "body_bin")
    ctx.launch(k["gather"], n, order, key, cell_start, np.int32(ncells), sx,
               srt["v"].on("cuda"), sbody, body["radius_m"].on("cuda"), bx, bv, brad, bbody)
