"""Dynamic rigid grid on CUDA (paper section 4), from systems/rigidgrid.py's `build` factory
(sort_key) and the fluid sort's scan/scatter/stable-row kernels.

The same algorithm as the CPU's (rigidgrid.py): every rigid particle is keyed by sort_key,
so the launch shapes stay fixed: a particle of a flagged body gets its hash bucket
(bucket_count(all rigid particles) buckets), one of an unflagged body the sentinel bucket
after the last, which no query visits. Then the same counting sort as
the fluid (count with atomic ranks, tile sums, scan, scatter, stable gather): rigid_sorted
holds every particle, flagged ones first by bucket, in row order inside a bucket (the
physics never depends on the culled ones' order, so they keep the scatter's).
The static grid is built on the host when static bodies change (rare; Model, see
rigidgrid.refresh_model) and uploaded.
"""
import functools

import numpy as np

from . import grid_cuda, rigidgrid
from .jit import cuda_kernel, for_target


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    sort_key = for_target(rigidgrid.build, "cuda")[4]
    stable_row = grid_cuda.cuda_kernels()["stable_row"]

    @cuda.jit(device=True)
    def rank_with_sentinel(p, k, live, sentinel, count, rank):
        """rank[p] = particle p's atomic slot in bucket k's count (every thread of the block
        calls it; live: p is a particle). The sentinel bucket's members are counted in shared
        memory first and reserve their block's range with one global atomic (one counter hit
        by every culled particle would serialise)."""
        block_culled = cuda.shared.array(2, np.int32)
        t = cuda.threadIdx.x
        if t == 0:
            block_culled[0] = 0
        cuda.syncthreads()
        local = -1
        if live:
            if k != sentinel:
                rank[p] = cuda.atomic.add(count, k, 1)
            else:
                local = cuda.atomic.add(block_culled, 0, 1)
        cuda.syncthreads()
        if t == 0 and block_culled[0] > 0:
            block_culled[1] = cuda.atomic.add(count, sentinel, block_culled[0])
        cuda.syncthreads()
        if local >= 0:
            rank[p] = block_culled[1] + local

    @cuda_kernel
    def hash_count_cuda(x, pbody, flags, hash_f, hash_i, key, rank, count):
        """Bucket (sort_key) and atomic rank of each particle (rank_with_sentinel)."""
        p = cuda.grid(1)
        inv, mask = hash_f[0], hash_i[0]
        sentinel = mask + 1
        k = sentinel
        live = p < x.shape[0]
        if live:
            k = sort_key(x, p, pbody, flags, inv, mask)
            key[p] = k
        rank_with_sentinel(p, k, live, sentinel, count, rank)

    @cuda_kernel
    def gather_sorted_cuda(order, key, cell_start, sentinel, px, pv, pbody,
                           sx, sv, spart, sbody):
        k = cuda.grid(1)
        if k < order.shape[0]:
            i = order[k]
            if key[i] == sentinel:  # culled: never queried, order inside it is irrelevant
                r = k              # (a stable rank here would cost O(culled^2))
            else:
                i, r = stable_row(order, key, cell_start, k)
            for d in range(3):
                sx[r, d] = px[i, d]
                sv[r, d] = pv[i, d]
            spart[r] = i
            sbody[r] = pbody[i]

    return dict(hash_count=hash_count_cuda, gather_sorted=gather_sorted_cuda,
                rank_with_sentinel=rank_with_sentinel)


def sort_rigid_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    rp, srt, body = world.tables["rigid_particle"], world.tables["rigid_sorted"], \
        world.tables["body"]
    n = len(rp)
    if n == 0:
        return
    nb = int(r.dyn_hash_i[0]) + 1  # bucket_count(n): Model (rigidgrid.refresh_model)
    hf = ctx.const("dyn_hash_f", r.dyn_hash_f)
    hi = ctx.const("dyn_hash_i", r.dyn_hash_i)
    k = cuda_kernels()
    key = ctx.scratch_array("rigid.key", n, np.int32)
    rank = ctx.scratch_array("rigid.rank", n, np.int32)
    order = ctx.scratch_array("rigid.order", n, np.int32)
    count = grid_cuda.zeroed_counts(ctx, nb + 1, "rigid")
    cell_start = world.tables["rigid_grid"]["cell_start"].device_out((nb + 2,))
    px, pv, pb = rp["x"].on("cuda"), rp["v"].on("cuda"), rp["body"].on("cuda")
    ctx.launch(k["hash_count"], n, px, pb, body["flags"].on("cuda"), hf, hi, key, rank, count)
    grid_cuda.scan_scatter_cuda(ctx, count, key, rank, cell_start, order, "rigid")
    ctx.launch(k["gather_sorted"], n, order, key, cell_start, np.int32(nb), px, pv, pb,
               srt["x"].device_out((n, 3)), srt["v"].device_out((n, 3)),
               srt["particle"].device_out((n,)), srt["body"].device_out((n,)))
    world.tables["rigid_grid"]["cell_start"].written("cuda")
