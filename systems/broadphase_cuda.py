"""Broad phase on CUDA (paper section 5.2): the same AABB tests as systems/broadphase.py
(its `build` factory's `overlaps`), one thread per body, fixed launch shapes.

Three launches: reset the fluid AABB, reduce the fluid AABB (block min/max, one atomic per
block and axis: min/max are exact, so the order does not matter), then per body its AABB
and flags F|R|S. The compacted arrays of the CPU path (active_body, Fig. 7) are implicit on
the GPU: every narrow-phase kernel runs over all rigid particles and skips those of
unflagged bodies, so launch shapes never depend on how many bodies were flagged (the
capturable form of the same culling). The pair list and per-stage counters are CPU-path
statistics and are not produced here.
"""
import dataclasses
import math

import numpy as np

from hetflow.schema import BODY_F, BODY_R, BODY_S

from . import broadphase
from .jit import for_target

BLOCK = 256
_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    (overlaps_d,) = for_target(broadphase.build, "cuda")

    @cuda.jit
    def reset_box_cuda(box):
        t = cuda.threadIdx.x
        if t < 3:
            box[0, t] = np.float32(math.inf)
            box[1, t] = np.float32(-math.inf)

    @cuda.jit
    def fluid_aabb_cuda(x, box):
        lo = cuda.shared.array((3, BLOCK), np.float32)
        hi = cuda.shared.array((3, BLOCK), np.float32)
        i = cuda.grid(1)
        t = cuda.threadIdx.x
        for d in range(3):
            if i < x.shape[0]:
                lo[d, t] = x[i, d]
                hi[d, t] = x[i, d]
            else:
                lo[d, t] = np.float32(math.inf)
                hi[d, t] = np.float32(-math.inf)
        cuda.syncthreads()
        step = BLOCK // 2
        while step > 0:
            if t < step:
                for d in range(3):
                    lo[d, t] = min(lo[d, t], lo[d, t + step])
                    hi[d, t] = max(hi[d, t], hi[d, t + step])
            cuda.syncthreads()
            step //= 2
        if t < 3:
            cuda.atomic.min(box, (0, t), lo[t, 0])
            cuda.atomic.max(box, (1, t), hi[t, 0])

    @cuda.jit
    def flag_bodies_cuda(x, bound, box, pad, static_lo, static_hi, culling,
                         # outputs
                         lo, hi, flags):
        """AABB of body b, then F (vs the padded fluid AABB), S (static AABBs), R (others).
        Each thread computes every other body's AABB itself: no ordering between threads."""
        b = cuda.grid(1)
        n = x.shape[0]
        if b >= n:
            return
        for d in range(3):
            lo[b, d] = x[b, d] - bound[b]
            hi[b, d] = x[b, d] + bound[b]
        f = 0
        if (box[0, 0] - pad <= x[b, 0] + bound[b] and x[b, 0] - bound[b] <= box[1, 0] + pad
                and box[0, 1] - pad <= x[b, 1] + bound[b]
                and x[b, 1] - bound[b] <= box[1, 1] + pad
                and box[0, 2] - pad <= x[b, 2] + bound[b]
                and x[b, 2] - bound[b] <= box[1, 2] + pad):
            f |= BODY_F
        for s in range(static_lo.shape[0]):
            if overlaps_d(lo, hi, b, static_lo, static_hi, s):
                f |= BODY_S
                break
        for j in range(n):
            if j != b:
                rb, rj = bound[b], bound[j]
                if (x[b, 0] - rb <= x[j, 0] + rj and x[j, 0] - rj <= x[b, 0] + rb
                        and x[b, 1] - rb <= x[j, 1] + rj and x[j, 1] - rj <= x[b, 1] + rb
                        and x[b, 2] - rb <= x[j, 2] + rj and x[j, 2] - rj <= x[b, 2] + rb):
                    f |= BODY_R
                    break
        if not culling:
            f = BODY_F | BODY_R | BODY_S
        flags[b] = f

    _cuda.update(reset_box=reset_box_cuda, fluid_aabb=fluid_aabb_cuda, flags=flag_bodies_cuda)
    return _cuda


def broad_phase_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    k = cuda_kernels()
    body = world.tables["body"]
    n = len(body)
    box = ctx.scratch_array("fluid_aabb", (2, 3), np.float32)
    ctx.launch(k["reset_box"], 1, box, block=32)
    if len(world.fluid):
        ctx.launch(k["fluid_aabb"], len(world.fluid), world.fluid["x"].on("cuda"), box,
                   block=BLOCK)
    if n == 0:
        return
    ctx.launch(k["flags"], n, body["x"].on("cuda"), body["bound_m"].on("cuda"), box,
               np.float32(r.fluid_radius_m), ctx.const("static_lo", r.static_lo.reshape(-1, 3)),
               ctx.const("static_hi", r.static_hi.reshape(-1, 3)), bool(r.culling),
               body["aabb_min"].device_out((n, 3)), body["aabb_max"].device_out((n, 3)),
               body["flags"].device_out((n,)), block=128)


def system():
    """broadphase.BROAD_PHASE with this CUDA path (active_body is a CPU-path product)."""
    s = broadphase.BROAD_PHASE
    return dataclasses.replace(
        s, cuda=broad_phase_cuda, checks=(),
        writes=tuple(w for w in s.writes if not w.startswith("active_body.")))
