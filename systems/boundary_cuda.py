"""Boundary particles (systems/boundary.py, after Akinci et al. 2012) on CUDA: the same
physics functions (for_target(boundary.build, "cuda")) and the same gathers, one thread per
fluid particle (density; pressure on the fluid) and one per sorted rigid particle (the
opposite pressure force), each pair evaluated on the same inputs by `boundary_force` so the
two sides get opposite forces without atomics. Compiled without fastmath, like dem_cuda.
Static particles are queried wherever there are any (no near-static mask, as in dem_cuda),
dynamic ones inside the F bodies' union AABB + h (the CPU path marks fluid cells instead).
"""
import dataclasses
import math

import numpy as np

from hetflow.schema import BODY_F

from . import boundary, checks, grid, rigidgrid
from .jit import for_target
from .sph import M_H, M_MASS

_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    boundary_psi, boundary_density_term, boundary_force, finish_density = for_target(
        boundary.build, "cuda")
    cell_of, hash_cell, same_cell = for_target(rigidgrid.build, "cuda")
    _, cell_coords, _, _ = for_target(grid.build, "cuda")
    flag_row, check_row3 = checks.cuda_kernels()["flag_row"], checks.cuda_kernels()["check_row3"]

    @cuda.jit
    def density_cuda(fx, box, sx, sbody, bflags, bradius, dyn_start, dyn_f, dyn_i, stx, strad,
                     st_start, st_f, st_i, mat, bnd, ent, flags, slot, rho, p):
        i = cuda.grid(1)
        if i >= fx.shape[0]:
            return
        h = mat[M_H]
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        s = np.float32(0.0)
        if (box[0] <= xi and xi <= box[3] and box[1] <= yi and yi <= box[4]
                and box[2] <= zi and zi <= box[5]):
            inv, mask = dyn_f[0], dyn_i[0]
            for cz in range(cell_of(zi - h, inv), cell_of(zi + h, inv) + 1):
                for cy in range(cell_of(yi - h, inv), cell_of(yi + h, inv) + 1):
                    for cx in range(cell_of(xi - h, inv), cell_of(xi + h, inv) + 1):
                        hh = hash_cell(cx, cy, cz, mask)
                        for j in range(dyn_start[hh], dyn_start[hh + 1]):
                            bj = sbody[j]
                            if not (bflags[bj] & BODY_F) or not same_cell(
                                    sx[j, 0], sx[j, 1], sx[j, 2], inv, cx, cy, cz):
                                continue
                            s += boundary_density_term(xi - sx[j, 0], yi - sx[j, 1],
                                                       zi - sx[j, 2],
                                                       boundary_psi(bradius[bj], bnd), mat)
        if stx.shape[0] > 0:
            inv, mask = st_f[0], st_i[0]
            for cz in range(cell_of(zi - h, inv), cell_of(zi + h, inv) + 1):
                for cy in range(cell_of(yi - h, inv), cell_of(yi + h, inv) + 1):
                    for cx in range(cell_of(xi - h, inv), cell_of(xi + h, inv) + 1):
                        hh = hash_cell(cx, cy, cz, mask)
                        for j in range(st_start[hh], st_start[hh + 1]):
                            if not same_cell(stx[j, 0], stx[j, 1], stx[j, 2], inv, cx, cy, cz):
                                continue
                            s += boundary_density_term(xi - stx[j, 0], yi - stx[j, 1],
                                                       zi - stx[j, 2],
                                                       boundary_psi(strad[j], bnd), mat)
        if s > np.float32(0.0):
            rho_i, p_i = finish_density(rho[i], s, mat)
            rho[i], p[i] = rho_i, p_i
            if slot >= 0 and not math.isfinite(rho_i):
                flag_row(flags, slot, i, ent[i])

    @cuda.jit
    def pressure_fluid_cuda(fx, fv, p, rho, box, sx, sv, sbody, bflags, bradius, dyn_start,
                            dyn_f, dyn_i, stx, strad, st_start, st_f, st_i, mat, bnd, ent,
                            flags, slot, a, f_rigid):
        i = cuda.grid(1)
        if i >= fx.shape[0]:
            return
        zero = np.float32(0.0)
        h = mat[M_H]
        inv_m = np.float32(1.0) / mat[M_MASS]
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        vxi, vyi, vzi = fv[i, 0], fv[i, 1], fv[i, 2]
        p_i, rho_i = p[i], rho[i]
        ux = zero
        uy = zero
        uz = zero
        if (box[0] <= xi and xi <= box[3] and box[1] <= yi and yi <= box[4]
                and box[2] <= zi and zi <= box[5]):
            inv, mask = dyn_f[0], dyn_i[0]
            for cz in range(cell_of(zi - h, inv), cell_of(zi + h, inv) + 1):
                for cy in range(cell_of(yi - h, inv), cell_of(yi + h, inv) + 1):
                    for cx in range(cell_of(xi - h, inv), cell_of(xi + h, inv) + 1):
                        hh = hash_cell(cx, cy, cz, mask)
                        for j in range(dyn_start[hh], dyn_start[hh + 1]):
                            bj = sbody[j]
                            if not (bflags[bj] & BODY_F) or not same_cell(
                                    sx[j, 0], sx[j, 1], sx[j, 2], inv, cx, cy, cz):
                                continue
                            gx, gy, gz = boundary_force(xi - sx[j, 0], yi - sx[j, 1],
                                                        zi - sx[j, 2], sv[j, 0] - vxi,
                                                        sv[j, 1] - vyi, sv[j, 2] - vzi,
                                                        p_i, rho_i,
                                                        boundary_psi(bradius[bj], bnd), mat)
                            ux, uy, uz = ux + gx, uy + gy, uz + gz
        tx = zero
        ty = zero
        tz = zero
        if stx.shape[0] > 0:
            inv, mask = st_f[0], st_i[0]
            for cz in range(cell_of(zi - h, inv), cell_of(zi + h, inv) + 1):
                for cy in range(cell_of(yi - h, inv), cell_of(yi + h, inv) + 1):
                    for cx in range(cell_of(xi - h, inv), cell_of(xi + h, inv) + 1):
                        hh = hash_cell(cx, cy, cz, mask)
                        for j in range(st_start[hh], st_start[hh + 1]):
                            if not same_cell(stx[j, 0], stx[j, 1], stx[j, 2], inv, cx, cy, cz):
                                continue
                            gx, gy, gz = boundary_force(xi - stx[j, 0], yi - stx[j, 1],
                                                        zi - stx[j, 2], -vxi, -vyi, -vzi,
                                                        p_i, rho_i,
                                                        boundary_psi(strad[j], bnd), mat)
                            tx, ty, tz = tx + gx, ty + gy, tz + gz
        f_rigid[i, 0] += ux
        f_rigid[i, 1] += uy
        f_rigid[i, 2] += uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m
        check_row3(flags, slot, i, ent[i], a[i, 0], a[i, 1], a[i, 2])

    @cuda.jit
    def pressure_rigid_cuda(sx, sv, sbody, spart, bflags, bradius, fx, fv, p, rho, f_start,
                            fgrid_f, fgrid_i, mat, bnd, pforce, pforce_fluid):
        k = cuda.grid(1)
        if k >= sx.shape[0]:
            return
        b = sbody[k]
        if not (bflags[b] & BODY_F):
            return
        h = mat[M_H]
        xk, yk, zk = sx[k, 0], sx[k, 1], sx[k, 2]
        vxk, vyk, vzk = sv[k, 0], sv[k, 1], sv[k, 2]
        psi = boundary_psi(bradius[b], bnd)
        n = int(math.ceil(h * fgrid_f[3]))
        ix, iy, iz = cell_coords(xk, yk, zk, fgrid_f, fgrid_i)
        x0 = max(ix - n, 0)
        x1 = min(ix + n, fgrid_i[0] - 1)
        ux = np.float32(0.0)
        uy = np.float32(0.0)
        uz = np.float32(0.0)
        for cz in range(max(iz - n, 0), min(iz + n, fgrid_i[2] - 1) + 1):
            for cy in range(max(iy - n, 0), min(iy + n, fgrid_i[1] - 1) + 1):
                base = fgrid_i[0] * (cy + fgrid_i[1] * cz)
                for j in range(f_start[base + x0], f_start[base + x1 + 1]):
                    gx, gy, gz = boundary_force(fx[j, 0] - xk, fx[j, 1] - yk, fx[j, 2] - zk,
                                                vxk - fv[j, 0], vyk - fv[j, 1], vzk - fv[j, 2],
                                                p[j], rho[j], psi, mat)
                    ux, uy, uz = ux - gx, uy - gy, uz - gz
        q = spart[k]
        pforce[q, 0] += ux
        pforce[q, 1] += uy
        pforce[q, 2] += uz
        pforce_fluid[q, 0] += ux
        pforce_fluid[q, 1] += uy
        pforce_fluid[q, 2] += uz

    _cuda.update(density=density_cuda, pressure_fluid=pressure_fluid_cuda,
                 pressure_rigid=pressure_rigid_cuda)
    return _cuda


def _box(world):
    """narrow.box: the broad phase's union AABB of the F bodies, padded by the narrow reach."""
    return world.tables["narrow"]["box"].on("cuda")[0]


def _rigid_args(world):
    ctx, r = world.cuda, world.rigid
    srt, body, st = world.tables["rigid_sorted"], world.tables["body"], world.tables["static_particle"]
    return dict(
        sx=srt["x"].on("cuda"), sbody=srt["body"].on("cuda"),
        flags=body["flags"].on("cuda"), brad=body["radius_m"].on("cuda"),
        dyn=(world.tables["rigid_grid"]["cell_start"].on("cuda"),
             ctx.const("dyn_hash_f", r.dyn_hash_f), ctx.const("dyn_hash_i", r.dyn_hash_i)),
        st=(st["x"].on("cuda"), st["radius_m"].on("cuda"),
            world.tables["static_grid"]["cell_start"].on("cuda"),
            ctx.const("static_hash_f", r.static_hash_f),
            ctx.const("static_hash_i", r.static_hash_i)),
        mat=ctx.const("fluid.material", world.material),
        bnd=ctx.const("boundary", boundary.packed(world)))


def boundary_density_cuda(world, dt_s):
    f = world.fluid
    n = len(f)
    if n == 0:
        return
    g = _rigid_args(world)
    world.cuda.launch(cuda_kernels()["density"], n, f["x"].on("cuda"), _box(world), g["sx"],
                      g["sbody"], g["flags"], g["brad"], *g["dyn"], *g["st"], g["mat"],
                      g["bnd"],
                      *checks.inline_check_args(world, "boundary_density", "fluid.rho"),
                      f["rho"].on("cuda"), f["p"].on("cuda"), block=128)


def boundary_pressure_cuda(world, dt_s):
    ctx = world.cuda
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    n = len(f)
    if n == 0:
        return
    g = _rigid_args(world)
    k = cuda_kernels()
    fx, fv, p, rho = f["x"].on("cuda"), f["v"].on("cuda"), f["p"].on("cuda"), f["rho"].on("cuda")
    sv = srt["v"].on("cuda")
    if len(srt) and len(rp):
        fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
        ctx.launch(k["pressure_rigid"], len(srt), g["sx"], sv, g["sbody"],
                   srt["particle"].on("cuda"), g["flags"], g["brad"], fx, fv, p, rho,
                   world.tables["fluid_grid"]["cell_start"].on("cuda"),
                   ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i),
                   g["mat"], g["bnd"], rp["force"].on("cuda"),
                   ctx.scratch_array("force_from_fluid", (len(rp), 3), np.float32), block=128)
    ctx.launch(k["pressure_fluid"], n, fx, fv, p, rho, _box(world), g["sx"], sv,
               g["sbody"], g["flags"], g["brad"], *g["dyn"], *g["st"], g["mat"], g["bnd"],
               *checks.inline_check_args(world, "boundary_pressure", "fluid.a"),
               f["a"].on("cuda"),
               ctx.scratch_array("fluid_force_from_rigid", (n, 3), np.float32), block=128)


def systems():
    """The boundary systems with these CUDA paths; their kernels check the rows they write
    (checks.check_row3), so no separate check launch."""
    d, p = boundary.BOUNDARY_DENSITY, boundary.BOUNDARY_PRESSURE
    return (dataclasses.replace(d, cuda=boundary_density_cuda, checks=(),
                                reads=d.reads + ("fluid.entity",)),
            dataclasses.replace(p, cuda=boundary_pressure_cuda, checks=(),
                                reads=p.reads + ("fluid.entity",)))
