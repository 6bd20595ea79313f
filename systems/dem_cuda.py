"""DEM contacts on CUDA (paper section 5.4, eq. 12-13), from systems/dem.py's `build`
factory (contact_force) and the grids' cell functions: the same two gathers as the CPU path,
one thread per sorted rigid particle (rigid_contacts) and one per fluid particle
(fluid_contacts, adding f / m to fluid.a), each pair evaluated in the canonical order so the
two sides get opposite forces without atomics. A third small launch first forms the union
AABB of the F-flagged bodies on the device (the CPU path does it on the host). Compiled
without fastmath, like the CPU kernels (both sides of a pair must round alike).
"""
import dataclasses
import math

import numpy as np

from hetflow.schema import BODY_F, BODY_R, BODY_S

from . import dem, grid, rigidgrid
from .dem import C_INV_MF, C_HALF_DT, C_RF, C_RMAX, C_SMAX, K_FR, K_FS, K_RR, K_RS
from .jit import for_target

BOX_THREADS = 256
_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    (contact_force,) = for_target(dem.build, "cuda")
    cell_of, hash_cell, same_cell = for_target(rigidgrid.build, "cuda")
    _, cell_coords, _, _ = for_target(grid.build, "cuda")

    @cuda.jit
    def fluid_box_cuda(flags, lo, hi, pad, box):
        """box = [lo - pad, hi + pad] of the F-flagged bodies (one block), empty if none."""
        slo = cuda.shared.array((3, BOX_THREADS), np.float32)
        shi = cuda.shared.array((3, BOX_THREADS), np.float32)
        t = cuda.threadIdx.x
        for d in range(3):
            slo[d, t] = np.float32(math.inf)
            shi[d, t] = np.float32(-math.inf)
        b = t
        while b < flags.shape[0]:
            if flags[b] & BODY_F:
                for d in range(3):
                    slo[d, t] = min(slo[d, t], lo[b, d])
                    shi[d, t] = max(shi[d, t], hi[b, d])
            b += BOX_THREADS
        cuda.syncthreads()
        step = BOX_THREADS // 2
        while step > 0:
            if t < step:
                for d in range(3):
                    slo[d, t] = min(slo[d, t], slo[d, t + step])
                    shi[d, t] = max(shi[d, t], shi[d, t + step])
            cuda.syncthreads()
            step //= 2
        if t < 3:
            if slo[t, 0] <= shi[t, 0]:
                box[t] = slo[t, 0] - pad
                box[3 + t] = shi[t, 0] + pad
            else:
                box[t] = np.float32(1.0)
                box[3 + t] = np.float32(-1.0)

    @cuda.jit
    def rigid_contacts_cuda(sx, sv, sbody, spart, dyn_start, dyn_f, dyn_i, bflags, bradius,
                            bmass, stx, strad, st_start, st_f, st_i,
                            fx, fv, f_start, fgrid_f, fgrid_i, dem_c, step,
                            # outputs
                            pforce, pforce_fluid):
        k = cuda.grid(1)
        if k >= sx.shape[0]:
            return
        half_dt = np.float32(0.5) * step[0]  # the CPU path's dem[C_HALF_DT]
        inv_mf = dem_c[C_INV_MF]
        b = sbody[k]
        p = spart[k]
        flags = bflags[b]
        zero = np.float32(0.0)
        if flags == 0:
            for d in range(3):
                pforce[p, d] = zero
                pforce_fluid[p, d] = zero
            return
        xi, yi, zi = sx[k, 0], sx[k, 1], sx[k, 2]
        vxi, vyi, vzi = sv[k, 0], sv[k, 1], sv[k, 2]
        ri = bradius[b]
        inv_mb = np.float32(1.0) / bmass[b]
        ax = zero
        ay = zero
        az = zero
        if flags & BODY_R:
            inv, mask = dyn_f[0], dyn_i[0]
            d = ri + dem_c[C_RMAX]
            for cz in range(cell_of(zi - d, inv), cell_of(zi + d, inv) + 1):
                for cy in range(cell_of(yi - d, inv), cell_of(yi + d, inv) + 1):
                    for cx in range(cell_of(xi - d, inv), cell_of(xi + d, inv) + 1):
                        h = hash_cell(cx, cy, cz, mask)
                        for j in range(dyn_start[h], dyn_start[h + 1]):
                            bj = sbody[j]
                            if bj == b or not same_cell(sx[j, 0], sx[j, 1], sx[j, 2], inv,
                                                        cx, cy, cz):
                                continue
                            t_rad = ri + bradius[bj]
                            hm = half_dt * (inv_mb + np.float32(1.0) / bmass[bj])
                            if p < spart[j]:
                                gx, gy, gz = contact_force(
                                    xi - sx[j, 0], yi - sx[j, 1], zi - sx[j, 2],
                                    sv[j, 0] - vxi, sv[j, 1] - vyi, sv[j, 2] - vzi,
                                    t_rad, dem_c, K_RR, hm)
                                ax, ay, az = ax + gx, ay + gy, az + gz
                            else:
                                gx, gy, gz = contact_force(
                                    sx[j, 0] - xi, sx[j, 1] - yi, sx[j, 2] - zi,
                                    vxi - sv[j, 0], vyi - sv[j, 1], vzi - sv[j, 2],
                                    t_rad, dem_c, K_RR, hm)
                                ax, ay, az = ax - gx, ay - gy, az - gz
        if flags & BODY_S:
            inv, mask = st_f[0], st_i[0]
            d = ri + dem_c[C_SMAX]
            for cz in range(cell_of(zi - d, inv), cell_of(zi + d, inv) + 1):
                for cy in range(cell_of(yi - d, inv), cell_of(yi + d, inv) + 1):
                    for cx in range(cell_of(xi - d, inv), cell_of(xi + d, inv) + 1):
                        h = hash_cell(cx, cy, cz, mask)
                        for j in range(st_start[h], st_start[h + 1]):
                            if not same_cell(stx[j, 0], stx[j, 1], stx[j, 2], inv, cx, cy, cz):
                                continue
                            gx, gy, gz = contact_force(
                                xi - stx[j, 0], yi - stx[j, 1], zi - stx[j, 2],
                                -vxi, -vyi, -vzi, ri + strad[j], dem_c, K_RS,
                                half_dt * inv_mb)
                            ax, ay, az = ax + gx, ay + gy, az + gz
        ux = zero
        uy = zero
        uz = zero
        if flags & BODY_F and fx.shape[0] > 0:
            t_rad = ri + dem_c[C_RF]
            n = int(math.ceil(t_rad * fgrid_f[3]))
            ix, iy, iz = cell_coords(xi, yi, zi, fgrid_f, fgrid_i)
            x0 = max(ix - n, 0)
            x1 = min(ix + n, fgrid_i[0] - 1)
            for cz in range(max(iz - n, 0), min(iz + n, fgrid_i[2] - 1) + 1):
                for cy in range(max(iy - n, 0), min(iy + n, fgrid_i[1] - 1) + 1):
                    base = fgrid_i[0] * (cy + fgrid_i[1] * cz)
                    for j in range(f_start[base + x0], f_start[base + x1 + 1]):
                        gx, gy, gz = contact_force(
                            xi - fx[j, 0], yi - fx[j, 1], zi - fx[j, 2],
                            fv[j, 0] - vxi, fv[j, 1] - vyi, fv[j, 2] - vzi,
                            t_rad, dem_c, K_FR, half_dt * (inv_mb + inv_mf))
                        ux, uy, uz = ux + gx, uy + gy, uz + gz
        pforce[p, 0], pforce[p, 1], pforce[p, 2] = ax + ux, ay + uy, az + uz
        pforce_fluid[p, 0], pforce_fluid[p, 1], pforce_fluid[p, 2] = ux, uy, uz

    @cuda.jit
    def fluid_contacts_cuda(fx, fv, box, sx, sv, sbody, bflags, bradius, bmass, dyn_start,
                            dyn_f, dyn_i, stx, strad, st_start, st_f, st_i, near_static,
                            fgrid_f, fgrid_i, dem_c, step,
                            # outputs
                            a, f_rigid):
        i = cuda.grid(1)
        if i >= fx.shape[0]:
            return
        half_dt = np.float32(0.5) * step[0]
        zero = np.float32(0.0)
        rf = dem_c[C_RF]
        inv_m = dem_c[C_INV_MF]
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        vxi, vyi, vzi = fv[i, 0], fv[i, 1], fv[i, 2]
        ux = zero
        uy = zero
        uz = zero
        if (box[0] <= xi and xi <= box[3] and box[1] <= yi and yi <= box[4]
                and box[2] <= zi and zi <= box[5]):
            inv, mask = dyn_f[0], dyn_i[0]
            d = rf + dem_c[C_RMAX]
            for cz in range(cell_of(zi - d, inv), cell_of(zi + d, inv) + 1):
                for cy in range(cell_of(yi - d, inv), cell_of(yi + d, inv) + 1):
                    for cx in range(cell_of(xi - d, inv), cell_of(xi + d, inv) + 1):
                        h = hash_cell(cx, cy, cz, mask)
                        for j in range(dyn_start[h], dyn_start[h + 1]):
                            bj = sbody[j]
                            if not (bflags[bj] & BODY_F) or not same_cell(
                                    sx[j, 0], sx[j, 1], sx[j, 2], inv, cx, cy, cz):
                                continue
                            gx, gy, gz = contact_force(
                                sx[j, 0] - xi, sx[j, 1] - yi, sx[j, 2] - zi,
                                vxi - sv[j, 0], vyi - sv[j, 1], vzi - sv[j, 2],
                                bradius[bj] + rf, dem_c, K_FR,
                                half_dt * (np.float32(1.0) / bmass[bj] + inv_m))
                            ux, uy, uz = ux - gx, uy - gy, uz - gz
        tx = zero
        ty = zero
        tz = zero
        # static particles only from fluid cells marked near one (the CPU path's mask)
        ci, cj, ck = cell_coords(xi, yi, zi, fgrid_f, fgrid_i)
        c = ci + fgrid_i[0] * (cj + fgrid_i[1] * ck)
        if stx.shape[0] > 0 and c < near_static.shape[0] and near_static[c] != 0:
            inv, mask = st_f[0], st_i[0]
            d = rf + dem_c[C_SMAX]
            for cz in range(cell_of(zi - d, inv), cell_of(zi + d, inv) + 1):
                for cy in range(cell_of(yi - d, inv), cell_of(yi + d, inv) + 1):
                    for cx in range(cell_of(xi - d, inv), cell_of(xi + d, inv) + 1):
                        h = hash_cell(cx, cy, cz, mask)
                        for j in range(st_start[h], st_start[h + 1]):
                            if not same_cell(stx[j, 0], stx[j, 1], stx[j, 2], inv, cx, cy, cz):
                                continue
                            gx, gy, gz = contact_force(
                                xi - stx[j, 0], yi - stx[j, 1], zi - stx[j, 2],
                                -vxi, -vyi, -vzi, rf + strad[j], dem_c, K_FS,
                                half_dt * inv_m)
                            tx, ty, tz = tx + gx, ty + gy, tz + gz
        f_rigid[i, 0], f_rigid[i, 1], f_rigid[i, 2] = ux, uy, uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m

    _cuda.update(fluid_box=fluid_box_cuda, rigid_contacts=rigid_contacts_cuda,
                 fluid_contacts=fluid_contacts_cuda)
    return _cuda


def dem_contacts_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    k = cuda_kernels()
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    body, st = world.tables["body"], world.tables["static_particle"]
    dyn_start = world.tables["rigid_grid"]["cell_start"].on("cuda")
    st_start = world.tables["static_grid"]["cell_start"].on("cuda")
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    fgf, fgi = ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i)
    f_start = world.tables["fluid_grid"]["cell_start"].on("cuda")
    packed = r.packed.copy()
    packed[C_HALF_DT] = 0.0  # per substep: the kernels take dt from ctx.step (no re-upload)
    dem_c = ctx.const("dem", packed)
    dyn_f, dyn_i = ctx.const("dyn_hash_f", r.dyn_hash_f), ctx.const("dyn_hash_i", r.dyn_hash_i)
    st_f = ctx.const("static_hash_f", r.static_hash_f)
    st_i = ctx.const("static_hash_i", r.static_hash_i)
    flags, brad = body["flags"].on("cuda"), body["radius_m"].on("cuda")
    bmass = body["mass_kg"].on("cuda")
    stx, strad = st["x"].on("cuda"), st["radius_m"].on("cuda")
    sx, sv, sbody = srt["x"].on("cuda"), srt["v"].on("cuda"), srt["body"].on("cuda")
    fxd, fvd = f["x"].on("cuda"), f["v"].on("cuda")
    nrp, nf = len(rp), len(f)
    if nrp:
        ctx.launch(k["rigid_contacts"], len(srt), sx, sv, sbody, srt["particle"].on("cuda"),
                   dyn_start, dyn_f, dyn_i, flags, brad, bmass, stx, strad, st_start, st_f,
                   st_i, fxd, fvd, f_start, fgf, fgi, dem_c, ctx.step, rp["force"].on("cuda"),
                   ctx.scratch_array("force_from_fluid", (nrp, 3), np.float32), block=128)
    if nf == 0:
        return
    box = ctx.scratch_array("dem_fluid_box", 6, np.float32)
    if len(body):
        ctx.launch_blocks(k["fluid_box"], 1, BOX_THREADS, flags, body["aabb_min"].on("cuda"),
                          body["aabb_max"].on("cuda"), np.float32(r.fluid_radius_m), box)
    else:
        box = ctx.const("empty_box", np.array([1, 1, 1, -1, -1, -1], np.float32))
    ctx.launch(k["fluid_contacts"], nf, fxd, fvd, box, sx, sv, sbody, flags, brad, bmass,
               dyn_start, dyn_f, dyn_i, stx, strad, st_start, st_f, st_i,
               ctx.const_ref("near_static", r.near_static), fgf, fgi, dem_c, ctx.step,
               f["a"].on("cuda"),
               ctx.scratch_array("fluid_force_from_rigid", (nf, 3), np.float32), block=128)


def system():
    s = dem.DEM_CONTACTS
    return dataclasses.replace(
        s, cuda=dem_contacts_cuda, checks=("fluid.a",),
        reads=s.reads + ("body.radius_m", "body.mass_kg", "body.aabb_min", "body.aabb_max",
                         "static_particle.radius_m"))
