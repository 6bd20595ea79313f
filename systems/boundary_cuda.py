"""Boundary particles (systems/boundary.py, after Akinci et al. 2012) on CUDA: thin kernels
over boundary.build's gathers (for_target(boundary.build, "cuda")), one thread per fluid
particle (density; pressure on the fluid) and one per sorted rigid particle (the opposite
pressure force), each pair evaluated on the same inputs by `boundary_force` so the two sides
get opposite forces without atomics. Compiled without fastmath, like dem_cuda. Static
particles are queried wherever there are any (no near-static mask, as in dem_cuda), dynamic
ones inside narrow.box (the CPU path marks fluid cells instead).
"""
import dataclasses
import math

import numpy as np

from . import boundary, broadphase, checks
from .jit import for_target

_cuda = {}


def cuda_kernels():
    if _cuda:
        return _cuda
    global cuda
    from numba import cuda
    (*_, rigid_pressure_into, fluid_density_into,
     fluid_pressure_into) = for_target(boundary.build, "cuda")
    flag_row, check_row3 = checks.cuda_kernels()["flag_row"], checks.cuda_kernels()["check_row3"]

    @cuda.jit(device=True)
    def in_box(box, fx, i):
        """Fluid particle i inside narrow.box (may touch an F body)."""
        x, y, z = fx[i, 0], fx[i, 1], fx[i, 2]
        return (box[0] <= x and x <= box[3] and box[1] <= y and y <= box[4]
                and box[2] <= z and z <= box[5])

    @cuda.jit
    def density_cuda(fx, box, sx, sbody, bflags, bradius, dyn_start, dyn_f, dyn_i, stx, strad,
                     st_start, st_f, st_i, mat, bnd, ent, flags, slot, rho, p):
        i = cuda.grid(1)
        if i >= fx.shape[0]:
            return
        if fluid_density_into(i, in_box(box, fx, i), stx.shape[0] > 0, fx, sx, sbody, bflags,
                              bradius, dyn_start, dyn_f, dyn_i, stx, strad, st_start, st_f,
                              st_i, bnd, mat, rho, p):
            if slot >= 0 and not math.isfinite(rho[i]):
                flag_row(flags, slot, i, ent[i])

    @cuda.jit
    def pressure_fluid_cuda(fx, fv, p, rho, box, sx, sv, sbody, bflags, bradius, dyn_start,
                            dyn_f, dyn_i, stx, strad, st_start, st_f, st_i, mat, bnd, ent,
                            flags, slot, a, f_rigid):
        i = cuda.grid(1)
        if i >= fx.shape[0]:
            return
        fluid_pressure_into(i, in_box(box, fx, i), stx.shape[0] > 0, fx, fv, p, rho, sx, sv,
                            sbody, bflags, bradius, dyn_start, dyn_f, dyn_i, stx, strad,
                            st_start, st_f, st_i, bnd, mat, a, f_rigid)
        check_row3(flags, slot, i, ent[i], a[i, 0], a[i, 1], a[i, 2])

    @cuda.jit
    def pressure_rigid_cuda(sx, sv, sbody, spart, bflags, bradius, fx, fv, p, rho, f_start,
                            fgrid_f, fgrid_i, mat, bnd, pforce, pforce_fluid):
        k = cuda.grid(1)
        if k < sx.shape[0]:
            rigid_pressure_into(k, sx, sv, sbody, spart, bflags, bradius, fx, fv, p, rho,
                                f_start, fgrid_f, fgrid_i, mat, bnd, pforce, pforce_fluid)

    _cuda.update(density=density_cuda, pressure_fluid=pressure_fluid_cuda,
                 pressure_rigid=pressure_rigid_cuda)
    return _cuda


def _rigid_args(world):
    ctx, r = world.cuda, world.rigid
    srt, body, st = world.tables["rigid_sorted"], world.tables["body"], world.tables["static_particle"]
    return dict(
        box=broadphase.narrow_box(world, "cuda"),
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
    world.cuda.launch(cuda_kernels()["density"], n, f["x"].on("cuda"), g["box"], g["sx"],
                      g["sbody"], g["flags"], g["brad"], *g["dyn"], *g["st"], g["mat"],
                      g["bnd"], *checks.inline_check_args(world, "boundary_density", "fluid.rho"),
                      f["rho"].on("cuda"), f["p"].on("cuda"), block=128)


def boundary_pressure_rigid_cuda(world, dt_s):
    ctx = world.cuda
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    if len(f) == 0 or len(srt) == 0 or len(rp) == 0:
        return
    body = world.tables["body"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    ctx.launch(cuda_kernels()["pressure_rigid"], len(srt), srt["x"].on("cuda"),
               srt["v"].on("cuda"), srt["body"].on("cuda"), srt["particle"].on("cuda"),
               body["flags"].on("cuda"), body["radius_m"].on("cuda"),
               f["x"].on("cuda"), f["v"].on("cuda"), f["p"].on("cuda"), f["rho"].on("cuda"),
               world.tables["fluid_grid"]["cell_start"].on("cuda"),
               ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i),
               ctx.const("fluid.material", world.material),
               ctx.const("boundary", boundary.packed(world)), rp["force"].on("cuda"),
               ctx.scratch_array("force_from_fluid", (len(rp), 3), np.float32), block=128)


def boundary_pressure_fluid_cuda(world, dt_s):
    ctx, f = world.cuda, world.fluid
    n = len(f)
    if n == 0:
        return
    g = _rigid_args(world)
    ctx.launch(cuda_kernels()["pressure_fluid"], n, f["x"].on("cuda"), f["v"].on("cuda"),
               f["p"].on("cuda"), f["rho"].on("cuda"), g["box"], g["sx"],
               world.tables["rigid_sorted"]["v"].on("cuda"), g["sbody"], g["flags"],
               g["brad"], *g["dyn"], *g["st"], g["mat"], g["bnd"],
               *checks.inline_check_args(world, "boundary_pressure_fluid", "fluid.a"),
               f["a"].on("cuda"),
               ctx.scratch_array("fluid_force_from_rigid", (n, 3), np.float32), block=128)


def systems():
    """The boundary systems with these CUDA paths; the fluid-side kernels check the rows they
    write (checks.check_row3), so no separate check launch."""
    d = boundary.BOUNDARY_DENSITY
    pf, pr = boundary.BOUNDARY_PRESSURE_FLUID, boundary.BOUNDARY_PRESSURE_RIGID
    return (dataclasses.replace(d, cuda=boundary_density_cuda, checks=(),
                                reads=d.reads + ("fluid.entity",)),
            dataclasses.replace(pf, cuda=boundary_pressure_fluid_cuda, checks=(),
                                reads=pf.reads + ("fluid.entity",)),
            dataclasses.replace(pr, cuda=boundary_pressure_rigid_cuda))
