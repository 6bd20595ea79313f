"""Broad phase on CUDA (paper section 5.2): the body grid of systems/broadphase.py, its
per-body functions (`build_grid`, `build`) compiled for CUDA, fixed launch shapes.

Two launches per substep (as the tiled all-pairs form before it):
- `bin_bodies_cuda`, one block: narrow.box emptied; every body's AABB; the cell size from
  the widest AABB edge (block max); the bodies' hash buckets, counted with atomics;
  an exclusive scan of the counts (a serial run per thread, one block scan of the runs);
  the scatter (unstable inside a bucket: the flags, counts and pairs do not depend on it).
  One block of BIN_THREADS touches each body a few times: cheap next to the query.
- `flag_bodies_cuda`, one thread per body: F (vs the fluid AABB from fluid_box.box, the
  reduction systems/fluid_box.py makes where the fluid lives), S (static AABBs, container
  faces that hold bodies), R and the count of pairs (b, j > b) through the grid, then the
  union AABB of the F bodies padded by the narrow phase's reach to the fluid (max of h and
  the DEM fluid radius; block min/max, one atomic per block and axis) into narrow.box
  (schema.NARROW), the box of fluid particles that look for rigid neighbours in dem_cuda and
  boundary_cuda.

The compacted arrays of the CPU path (active_body, Fig. 7) are implicit on the GPU: every
narrow-phase kernel runs over all rigid particles and skips those of unflagged bodies, so
launch shapes never depend on how many bodies were flagged (the capturable form of the same
culling). The pair list is variable-length, so it is not made per substep: `pairs_cuda`
makes it on request from the per-body counts (the same list as the CPU's, same order).
"""
import functools

import numpy as np

from hetflow.cuda_graph import simulator_enabled

from hetflow.schema import BODY_F, EMPTY_BOX

from . import broadphase, coop_cuda, fluid_box_cuda, rigidgrid
from .broadphase import narrow_reach_m
from .jit import cuda_kernel, for_target

# The one block of bin_bodies_cuda (a power of two); smaller under the simulator, where
# every thread is a Python thread.
BIN_THREADS = 64 if simulator_enabled() else 1024
TILE = coop_cuda.BLOCK  # threads per block of the flags kernel (its box reduction's width)


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    body_aabb, widest, set_grid, body_key, flag_body, _ = for_target(broadphase.build_grid,
                                                                     "cuda")
    box_reduce = fluid_box_cuda.cuda_kernels()["box_reduce"]
    rows_box = fluid_box_cuda.cuda_kernels()["rows_box"]
    block_max = coop_cuda.cuda_kernels()["block_max"]

    @cuda.jit(device=True)
    def reset_narrow_box(fbox, t):
        if t < 3:
            fbox[0, t] = np.float32(EMPTY_BOX[0])
            fbox[0, 3 + t] = np.float32(EMPTY_BOX[3])

    @cuda.jit(device=True)
    def empty_column(ub, t):
        for d in range(3):
            ub[d, t] = np.float32(EMPTY_BOX[0])
            ub[3 + d, t] = np.float32(EMPTY_BOX[3])

    @cuda.jit(device=True)
    def block_exclusive_scan(sh, t):
        """sh[t] := sum of sh[0:t] over the block (Hillis-Steele; ends synchronised)."""
        own = sh[t]
        cuda.syncthreads()
        off = 1
        while off < BIN_THREADS:
            v = sh[t]
            if t >= off:
                v += sh[t - off]
            cuda.syncthreads()
            sh[t] = v
            cuda.syncthreads()
            off *= 2
        sh[t] -= own
        cuda.syncthreads()

    @cuda.jit(device=True)
    def scan_buckets(count, start, t):
        """start[:nb] = exclusive scan of count: thread t sums its run of buckets, one block
        scan of the runs, then each run is written."""
        runs = cuda.shared.array(BIN_THREADS, np.int32)
        nb = count.shape[0]
        seg = (nb + BIN_THREADS - 1) // BIN_THREADS
        h0, h1 = min(nb, t * seg), min(nb, (t + 1) * seg)
        total = 0
        for h in range(h0, h1):
            total += count[h]
        runs[t] = total
        block_exclusive_scan(runs, t)
        run = runs[t]
        for h in range(h0, h1):
            start[h] = run
            run += count[h]

    @cuda_kernel
    def bin_bodies_cuda(x, bound, mask,
                        # outputs
                        lo, hi, fbox, gridf, key, rank, count, start, order):
        """One block: AABBs, cell size (gridf = [1 / cell, reach]: set_grid), counting sort
        of the bodies by body_key into (order, start); narrow.box emptied for the flags
        kernel's atomics."""
        wmax = cuda.shared.array(BIN_THREADS, np.float32)
        t = cuda.threadIdx.x
        n = x.shape[0]
        reset_narrow_box(fbox, t)
        w = np.float32(0.0)
        for b in range(t, n, BIN_THREADS):
            body_aabb(b, x, bound, lo, hi)
            w = widest(lo, hi, b, w)
        wmax[t] = w
        for h in range(t, count.shape[0], BIN_THREADS):
            count[h] = 0
        block_max(wmax, t, BIN_THREADS)
        if t == 0:
            set_grid(wmax[0], gridf)
            start[count.shape[0]] = n
        cuda.syncthreads()
        for b in range(t, n, BIN_THREADS):
            k = body_key(lo, b, gridf, mask)
            key[b] = k
            rank[b] = cuda.atomic.add(count, k, 1)
        cuda.syncthreads()
        scan_buckets(count, start, t)
        cuda.syncthreads()
        for b in range(t, n, BIN_THREADS):
            order[start[key[b]] + rank[b]] = b

    @cuda_kernel
    def flag_bodies_cuda(lo, hi, part, pad, static_lo, static_hi, walls, culling, reach,
                         order, start, gridf, mask, no_pairs,
                         # outputs
                         flags, pair_count, obox, fbox):
        """flag_body of body b (one thread: flags F|R|S, pair_count[b]), then fbox = union
        of the F bodies' AABBs padded by `reach`. The fluid AABB is `part`'s rows reduced
        (fluid_box.box: one row) and padded by `pad` (empty: lo > hi, never overlapped)."""
        ub = cuda.shared.array((6, TILE), np.float32)
        flo = cuda.shared.array((1, 3), np.float32)
        fhi = cuda.shared.array((1, 3), np.float32)
        b, t = cuda.grid(1), cuda.threadIdx.x
        rows_box(ub, t, part, TILE)
        if t < 3:
            flo[0, t], fhi[0, t] = ub[t, 0] - pad, ub[3 + t, 0] + pad
        cuda.syncthreads()
        f = 0
        if b < lo.shape[0]:
            flag_body(b, lo, hi, order, start, gridf, mask, flo, fhi, static_lo, static_hi,
                      walls, culling, no_pairs, flags, pair_count, obox)
            f = flags[b]
        empty_column(ub, t)
        if f & BODY_F:
            for d in range(3):
                ub[d, t] = lo[b, d] - reach
                ub[3 + d, t] = hi[b, d] + reach
        box_reduce(ub, t, TILE)
        if t < 3 and ub[t, 0] <= ub[3 + t, 0]:
            cuda.atomic.min(fbox, (0, t), ub[t, 0])
            cuda.atomic.max(fbox, (0, 3 + t), ub[3 + t, 0])

    return dict(bin=bin_bodies_cuda, flags=flag_bodies_cuda,
                pairs=broadphase.BODY_PAIRS.cuda())


def _grid_scratch(ctx, n):
    """The body grid's device scratch for n bodies (fixed shapes: re-capture on resize)."""
    rows = max(n, 1)
    nb = rigidgrid.bucket_count(n)
    names = ("key", "rank", "order", "pair_count")
    s = {k: ctx.scratch_array(f"broad.{k}", rows, np.int32) for k in names}
    s["count"] = ctx.scratch_array("broad.count", nb, np.int32)
    s["start"] = ctx.scratch_array("broad.start", nb + 1, np.int32)
    s["gridf"] = ctx.scratch_array("broad.gridf", 2, np.float32)
    s["mask"] = nb - 1  # a Python int: int64 on the GPU, exact (wrapping) in the simulator
    return s


def launch_grid(ctx, x, bound, part, fluid_pad, static_lo, static_hi, walls, culling, reach,
                # outputs
                lo, hi, flags, obox, fbox):
    """The two launches of the broad phase over device arrays (x, bound: the bodies; part:
    fluid_box.box rows; static_lo/hi, walls: device constants); returns the grid scratch."""
    k = cuda_kernels()
    n = x.shape[0]
    s = _grid_scratch(ctx, n)
    ctx.launch_blocks(k["bin"], 1, BIN_THREADS, x, bound, s["mask"], lo, hi, fbox, s["gridf"],
                      s["key"], s["rank"], s["count"], s["start"], s["order"])
    if n > 0:
        ctx.launch(k["flags"], n, lo, hi, part, np.float32(fluid_pad), static_lo, static_hi,
                   walls, bool(culling), np.float32(reach), s["order"], s["start"], s["gridf"],
                   s["mask"], ctx.const("broad.no_pairs", np.zeros((0, 2), np.int32)),
                   flags, s["pair_count"], obox, fbox, block=TILE)
    return s


def broad_phase_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    body = world.tables["body"]
    n = len(body)
    launch_grid(ctx, body["x"].on("cuda"), body["bound_m"].on("cuda"),
                world.tables["fluid_box"]["box"].on("cuda"), r.fluid_radius_m,
                ctx.const("static_lo", r.static_lo.reshape(-1, 3)),
                ctx.const("static_hi", r.static_hi.reshape(-1, 3)),
                ctx.const("container_walls", broadphase.container_walls(world)), r.culling,
                narrow_reach_m(world), body["aabb_min"].device_out((n, 3)),
                body["aabb_max"].device_out((n, 3)), body["flags"].device_out((n,)),
                body["overlap_box"].device_out((n, 6)),
                world.tables["narrow"]["box"].device_out((1, 6)))


def pair_total(ctx, n):
    """The number of overlapping body pairs the last CUDA broad phase over n bodies counted
    (one copy of its per-body counts, on request); NaN where none ran at that size."""
    counts = ctx.scratch.get("broad.pair_count")
    if n == 0:
        return 0
    if counts is None or counts.shape[0] != n:
        return float("nan")
    ctx.synchronize()
    return int(counts.copy_to_host().sum())


def pairs_cuda(ctx, lo, hi):
    """The overlapping body pairs (i < j, sorted; host int32 (m, 2)) of the last CUDA broad
    phase over the AABBs lo, hi (device), from its grid and per-body counts: the CPU path's
    body_pair.bodies. On request (one copy of the counts, one launch), not per substep."""
    n = lo.shape[0]
    if n == 0:
        return np.zeros((0, 2), np.int32)
    s = _grid_scratch(ctx, n)
    ctx.synchronize()
    pair_start = np.zeros(n + 1, np.int64)
    np.cumsum(s["pair_count"].copy_to_host()[:n], out=pair_start[1:])
    m = int(pair_start[-1])
    pairs = ctx.cuda.device_array((max(m, 1), 2), np.int32)
    broadphase.BODY_PAIRS.launch_cuda(ctx, lo, hi, s["order"], s["start"], s["gridf"],
                                      s["mask"], ctx.cuda.to_device(pair_start), pairs)
    ctx.synchronize()
    return pairs.copy_to_host()[:m]
