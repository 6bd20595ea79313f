"""The broad-phase forms the body grid replaced (issue 13), kept for `hetflow bench
broadphase` only (tools/bench_broadphase.py): sweep and prune on the CPU, all-pairs flags
under prange, and the tiled all-pairs CUDA kernel. Nothing in the engine uses them."""
import math

import numba
import numpy as np
from numba import prange

from hetflow.schema import BODY_F, BODY_R, BODY_S, EMPTY_BOX
from hetflow.systems import broadphase, coop_cuda, fluid_box_cuda
from hetflow.systems.broadphase import fluid_static_flags, overlaps
from hetflow.systems.jit import for_target

TILE = coop_cuda.BLOCK
CPU = numba.njit(parallel=True, fastmath=True, error_model="numpy")
SERIAL = numba.njit(fastmath=True, error_model="numpy")


@CPU
def all_pairs_flags_cpu(lo, hi, fluid_lo, fluid_hi, static_lo, static_hi, walls, flags):
    """The former CUDA form on the CPU: F|S, and R by scanning all others to a first hit."""
    n = lo.shape[0]
    for b in prange(n):
        f = fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls)
        for j in range(n):
            if j != b and overlaps(lo, hi, b, lo, hi, j):
                f |= BODY_R
                break
        flags[b] = f


@CPU
def sweep_count_cpu(lo, hi, order, fluid_lo, fluid_hi, static_lo, static_hi, walls,
                    # outputs
                    flags, pair_count):
    """Sweep and prune along x (bodies in `order` of aabb_min.x): slot a counts the bodies
    after it in that order whose x-interval starts before its own ends and that overlap on
    all axes. Also the F and S flags of every body."""
    n = lo.shape[0]
    for a in prange(n):
        b = order[a]
        f = fluid_static_flags(lo, hi, b, fluid_lo, fluid_hi, static_lo, static_hi, walls)
        flags[b] = f
        c = 0
        k = a + 1
        while k < n and lo[order[k], 0] <= hi[b, 0]:
            if overlaps(lo, hi, b, lo, hi, order[k]):
                c += 1
            k += 1
        pair_count[a] = c


@CPU
def sweep_pairs_cpu(lo, hi, order, pair_start, pairs):
    n = lo.shape[0]
    for a in prange(n):
        b = order[a]
        m = pair_start[a]
        k = a + 1
        while k < n and lo[order[k], 0] <= hi[b, 0]:
            j = order[k]
            if overlaps(lo, hi, b, lo, hi, j):
                pairs[m, 0] = min(b, j)
                pairs[m, 1] = max(b, j)
                m += 1
            k += 1


@SERIAL
def flag_pairs_cpu(pairs, culling, flags):
    for k in range(pairs.shape[0]):
        flags[pairs[k, 0]] |= BODY_R
        flags[pairs[k, 1]] |= BODY_R
    if not culling:
        for b in range(flags.shape[0]):
            flags[b] = BODY_F | BODY_R | BODY_S


def sweep_and_prune(lo, hi, fluid_lo, fluid_hi, static_lo, static_hi, culling, flags,
                    walls=broadphase.NO_WALLS):
    """Flags (F|R|S) and the overlapping body pairs (i < j, sorted) of all bodies."""
    n = lo.shape[0]
    order = np.argsort(lo[:, 0], kind="stable").astype(np.int32)
    pair_count = np.empty(n, np.int32)
    sweep_count_cpu(lo, hi, order, fluid_lo, fluid_hi, static_lo, static_hi, walls, flags,
                    pair_count)
    pair_start = np.zeros(n + 1, np.int64)
    np.cumsum(pair_count, out=pair_start[1:])
    pairs = np.empty((int(pair_start[-1]), 2), np.int32)
    sweep_pairs_cpu(lo, hi, order, pair_start, pairs)
    if len(pairs) > 1:
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    flag_pairs_cpu(pairs, culling, flags)
    return pairs



_cuda = {}


def tiled_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    _, _, static_flag_d, _ = for_target(broadphase.build, "cuda")
    group_sum = coop_cuda.cuda_kernels()["group_sum"]
    box_reduce = fluid_box_cuda.cuda_kernels()["box_reduce"]

    @cuda.jit(device=True)
    def reset_narrow_box(fbox, t):
        if t < 3:
            fbox[0, t] = np.float32(EMPTY_BOX[0])
            fbox[0, 3 + t] = np.float32(EMPTY_BOX[3])

    @cuda.jit(device=True)
    def empty_column(ub, t):
        for d in range(3):
            ub[d, t] = np.float32(math.inf)
            ub[3 + d, t] = np.float32(-math.inf)

    @cuda.jit
    def reset_box_cuda(fbox):
        """narrow.box := empty, for the flags kernel's atomics."""
        reset_narrow_box(fbox, cuda.threadIdx.x)

    @cuda.jit
    def flag_bodies_cuda(x, bound, part, pad, static_lo, static_hi, walls, culling, reach,
                         # outputs
                         lo, hi, flags, fbox, group):
        """AABB of body b, then F (vs the padded fluid AABB), S (static AABBs, container
        faces that hold bodies), R (others).
        R tests every other body in tiles of TILE bodies staged in shared memory (every
        thread of the block takes part in each tile, so no thread returns early). The fluid
        AABB is `part`'s row(s) reduced (fluid_box.box: one row). Last, fbox =
        union of the F bodies' AABBs padded by `reach`. `group` threads share a body
        (coop_cuda): each tests every group-th body of a tile; the first writes."""
        tx = cuda.shared.array((4, TILE), np.float32)
        ub = cuda.shared.array((6, TILE), np.float32)
        hit = cuda.shared.array((1, TILE), np.float32)
        g, t = cuda.grid(1), cuda.threadIdx.x
        b, lane = g // group, g % group
        empty_column(ub, t)
        for k in range(t, part.shape[0], TILE):
            for d in range(3):
                ub[d, t] = min(ub[d, t], part[k, d])
                ub[3 + d, t] = max(ub[3 + d, t], part[k, 3 + d])
        box_reduce(ub, t, TILE)
        flo0, flo1, flo2 = ub[0, 0] - pad, ub[1, 0] - pad, ub[2, 0] - pad
        fhi0, fhi1, fhi2 = ub[3, 0] + pad, ub[4, 0] + pad, ub[5, 0] + pad
        cuda.syncthreads()
        n = x.shape[0]
        live = b < n
        head = live and lane == 0
        f = 0
        x0 = np.float32(0.0)
        x1 = np.float32(0.0)
        x2 = np.float32(0.0)
        rb = np.float32(0.0)
        if live:
            x0, x1, x2, rb = x[b, 0], x[b, 1], x[b, 2], bound[b]
        if head:
            for d in range(3):
                lo[b, d] = x[b, d] - rb
                hi[b, d] = x[b, d] + rb
            if (flo0 <= x0 + rb and x0 - rb <= fhi0 and flo1 <= x1 + rb and x1 - rb <= fhi1
                    and flo2 <= x2 + rb and x2 - rb <= fhi2):
                f |= BODY_F
            f |= static_flag_d(lo, hi, b, static_lo, static_hi, walls)
        found = False
        for base in range(0, n, TILE):
            j = base + t
            if j < n:
                tx[0, t], tx[1, t], tx[2, t], tx[3, t] = x[j, 0], x[j, 1], x[j, 2], bound[j]
            cuda.syncthreads()
            if live and not found:
                for k in range(lane, min(TILE, n - base), group):
                    if base + k != b:
                        rj = tx[3, k]
                        if (x0 - rb <= tx[0, k] + rj and tx[0, k] - rj <= x0 + rb
                                and x1 - rb <= tx[1, k] + rj and tx[1, k] - rj <= x1 + rb
                                and x2 - rb <= tx[2, k] + rj and tx[2, k] - rj <= x2 + rb):
                            found = True
                            break
            cuda.syncthreads()
        hit[0, t] = np.float32(1.0) if found else np.float32(0.0)
        group_sum(hit, 1, t, group)  # the group's hits land in its first thread's column
        if hit[0, t] > np.float32(0.0):
            f |= BODY_R
        if not culling:
            f = BODY_F | BODY_R | BODY_S
        if head:
            flags[b] = f
        empty_column(ub, t)
        if head and (f & BODY_F):
            ub[0, t], ub[1, t], ub[2, t] = x0 - rb - reach, x1 - rb - reach, x2 - rb - reach
            ub[3, t], ub[4, t], ub[5, t] = x0 + rb + reach, x1 + rb + reach, x2 + rb + reach
        box_reduce(ub, t, TILE)
        if t < 3 and ub[t, 0] <= ub[3 + t, 0]:
            cuda.atomic.min(fbox, (0, t), ub[t, 0])
            cuda.atomic.max(fbox, (0, 3 + t), ub[3 + t, 0])

    _cuda.update(reset_box=reset_box_cuda, flags=flag_bodies_cuda)
    return _cuda



def launch_tiled_cuda(ctx, x, bound, part, fluid_pad, static_lo, static_hi, walls, culling,
                      reach, lo, hi, flags, fbox):
    """The former CUDA broad phase's two launches (as systems/broadphase_cuda.launch_grid)."""
    k = tiled_kernels()
    ctx.launch(k["reset_box"], 1, fbox, block=32)
    coop_cuda.launch(ctx, k["flags"], x.shape[0], x, bound, part, np.float32(fluid_pad),
                     static_lo, static_hi, walls, bool(culling), np.float32(reach), lo, hi,
                     flags, fbox)
