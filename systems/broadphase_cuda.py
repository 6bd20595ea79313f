"""Broad phase on CUDA (paper section 5.2): the same AABB tests as systems/broadphase.py
(its `build` factory's `overlaps`), one thread per body, fixed launch shapes.

Two launches: narrow.box emptied, then per body (the fluid AABB from fluid_box.box, the
reduction systems/fluid_box.py makes where the fluid lives) its AABB and flags
F|R|S, and the union AABB of the F bodies padded by the narrow phase's reach to the fluid
(max of h and the DEM fluid radius; block min/max, one atomic per block and axis) into
narrow.box (schema.NARROW), the box of fluid particles that look for rigid neighbours in
dem_cuda and boundary_cuda. The compacted arrays of the CPU path (active_body, Fig. 7) are
implicit on the GPU: every narrow-phase kernel runs over all rigid particles and skips those of
unflagged bodies, so launch shapes never depend on how many bodies were flagged (the
capturable form of the same culling). The pair list and per-stage counters are CPU-path
statistics and are not produced here.
"""
import dataclasses
import math

import numpy as np

from hetflow.schema import BODY_F, BODY_R, BODY_S, EMPTY_BOX

from . import broadphase, coop_cuda, fluid_box
from .broadphase import narrow_reach_m
from .jit import cuda_kernel, for_target

BLOCK = 256
TILE = coop_cuda.BLOCK  # bodies per shared-memory tile of the R test (= the flags block)
_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    _, _, static_flag_d, _ = for_target(broadphase.build, "cuda")
    group_sum = coop_cuda.cuda_kernels()["group_sum"]
    box_reduce = fluid_box.cuda_kernels()["box_reduce"]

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

    @cuda_kernel
    def reset_box_cuda(fbox):
        """narrow.box := empty, for the flags kernel's atomics."""
        reset_narrow_box(fbox, cuda.threadIdx.x)

    @cuda_kernel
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


def broad_phase_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    k = cuda_kernels()
    body = world.tables["body"]
    n = len(body)
    fbox = world.tables["narrow"]["box"].device_out((1, 6))
    ctx.launch(k["reset_box"], 1, fbox, block=32)
    part = world.tables["fluid_box"]["box"].on("cuda")  # the fluid AABB (systems/fluid_box.py)
    if n == 0:
        return
    coop_cuda.launch(ctx, k["flags"], n, body["x"].on("cuda"), body["bound_m"].on("cuda"),
                     part, np.float32(r.fluid_radius_m),
                     ctx.const("static_lo", r.static_lo.reshape(-1, 3)),
                     ctx.const("static_hi", r.static_hi.reshape(-1, 3)),
                     ctx.const("container_walls", broadphase.container_walls(world)),
                     bool(r.culling),
                     np.float32(narrow_reach_m(world)), body["aabb_min"].device_out((n, 3)),
                     body["aabb_max"].device_out((n, 3)), body["flags"].device_out((n,)), fbox)


def system():
    """broadphase.BROAD_PHASE with this CUDA path (the compacted lists and the pair list
    are CPU-path products)."""
    s = broadphase.BROAD_PHASE
    omitted = tuple(w for w in s.writes
                    if w.split(".")[0] in ("active_body", "active_particle", "body_pair"))
    return dataclasses.replace(s, cuda=broad_phase_cuda, checks=(), cuda_omits=omitted)
