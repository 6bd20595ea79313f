"""Boundary particles (systems/boundary.py, after Akinci et al. 2012) on CUDA: thin kernels
over boundary.build's gathers (for_target(boundary.build, "cuda")), a group of
coop_cuda.group_for threads per fluid particle (density; pressure on the fluid) and per
sorted rigid particle (the opposite pressure force), each thread taking every group-th cell
row; each pair is evaluated on the same inputs by `boundary_force`, so the two sides get
opposite forces without atomics. Compiled without fastmath, like dem_cuda. Both boundary
sets are binned by fluid-grid cell, so every query is a fluid-grid gather (9 rows): the
static particles (boundary.fluid_static: Model constants, uploaded when rebuilt), queried
where the fluid cell is marked within h of one (near_static_h), and the F bodies' particles
(body_bin, systems/body_bins.py), queried inside narrow.box: boundary.near_gates, the same
gates as on the CPU.
"""
import functools

import numpy as np

from hetflow.schema import BODY_F

from . import boundary, broadphase, coop_cuda
from .jit import cuda_kernel, for_target


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    b = for_target(boundary.build, "cuda")
    finish_density, rigid_pressure_at, fluid_pressure_share = (
        b.finish_density, b.rigid_pressure_at, b.fluid_pressure_share)
    add_rigid_pressure, fluid_density_share, add_pressure = (
        b.add_rigid_pressure, b.fluid_density_share, b.add_pressure)
    near_gates = b.near_gates
    group_sum, group_thread, put, BLOCK = coop_cuda.group_tools()

    @cuda_kernel
    def boundary_density_cuda(fx, box, bx, brad, b_start, stx, strad, st_start, wx, wrad,
                              w_start, near_h, fgrid_f, fgrid_i, mat,
                              # in/out
                              rho, p, moment, ps, group):
        sh = cuda.shared.array((2, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 2, group, fx.shape[0])
        if live:
            near_dyn, near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)
            sh[0, t], sh[1, t] = fluid_density_share(i, near_dyn, near_st, fx, bx, brad,
                                                     b_start, stx, strad, st_start, wx, wrad,
                                                     w_start, fgrid_f, fgrid_i, mat, lane,
                                                     group)
        group_sum(sh, 2, t, group)
        if live and lane == 0 and sh[0, t] > np.float32(0.0):  # else all stay bit for bit
            rho[i], p[i], moment[i], ps[i] = finish_density(rho[i], moment[i],
                                                            (sh[0, t], sh[1, t]), mat)

    @cuda_kernel
    def boundary_pressure_fluid_cuda(fx, fv, p, rho, box, bx, bv, brad, b_start, stx, strad,
                                     st_start, wx, wrad, w_start, near_h, fgrid_f, fgrid_i,
                                     mat, step,
                                     # in/out
                                     a, f_rigid, group):
        sh = cuda.shared.array((6, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 6, group, fx.shape[0])
        if live:
            near_dyn, near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)
            put(sh, t, fluid_pressure_share(
                i, near_dyn, near_st, fx, fv, p, rho, bx, bv, brad, b_start, stx, strad,
                st_start, wx, wrad, w_start, fgrid_f, fgrid_i, step, mat, lane, group))
        group_sum(sh, 6, t, group)
        if live and lane == 0:
            add_pressure(i, sh[0, t], sh[1, t], sh[2, t], sh[3, t], sh[4, t], sh[5, t], mat,
                         a, f_rigid)

    @cuda_kernel
    def boundary_pressure_rigid_cuda(sx, sv, sbody, spart, bflags, bradius, fx, fv, p, rho,
                                     f_start, fgrid_f, fgrid_i, mat, step,
                                     # in/out
                                     pforce, pforce_fluid, group):
        sh = cuda.shared.array((3, BLOCK), np.float32)
        k, lane, t, live = group_thread(sh, 3, group, sx.shape[0])
        active = live and (bflags[sbody[k]] & BODY_F) != 0  # F bodies only
        if active:
            sh[0, t], sh[1, t], sh[2, t] = rigid_pressure_at(
                k, sx, sv, sbody[k], bradius, fx, fv, p, rho, f_start, fgrid_f, fgrid_i, mat,
                step, lane, group)
        group_sum(sh, 3, t, group)
        if active and lane == 0:
            add_rigid_pressure(spart[k], sh[0, t], sh[1, t], sh[2, t], pforce, pforce_fluid)

    return dict(density=boundary_density_cuda, pressure_fluid=boundary_pressure_fluid_cuda,
                pressure_rigid=boundary_pressure_rigid_cuda)


def _rigid_args(world):
    ctx = world.cuda
    bins = world.tables["body_bin"]
    stx, strad, st_start, wx, wrad, w_start = boundary.fluid_static(world)
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    return dict(
        box=broadphase.narrow_box(world, "cuda"), bx=bins["x"].on("cuda"),
        brad=bins["radius_m"].on("cuda"),
        b_start=world.tables["body_bin_grid"]["cell_start"].on("cuda"),
        st=(ctx.const_ref("fluid_static.x", stx), ctx.const_ref("fluid_static.radius_m", strad),
            ctx.const_ref("fluid_static.start", st_start),
            ctx.const_ref("fluid_static.wide_x", wx),
            ctx.const_ref("fluid_static.wide_radius_m", wrad),
            ctx.const_ref("fluid_static.wide_start", w_start)),
        near_h=ctx.const_ref("near_static_h", boundary.near_static_h(world)),
        fgrid=(ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i)),
        mat=ctx.const("boundary.material", boundary.packed(world)))


def boundary_density_cuda(world, dt_s):
    f = world.fluid
    n = len(f)
    if n == 0:
        return
    g = _rigid_args(world)
    coop_cuda.launch(world.cuda, cuda_kernels()["density"], n, f["x"].on("cuda"), g["box"],
                     g["bx"], g["brad"], g["b_start"], *g["st"], g["near_h"], *g["fgrid"],
                     g["mat"], f["rho"].on("cuda"), f["p"].on("cuda"), f["moment"].on("cuda"),
                     f["ps"].on("cuda"), rows=coop_cuda.FLUID_GRID_ROWS)  # fluid-grid gathers


def boundary_pressure_rigid_cuda(world, dt_s):
    ctx = world.cuda
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    if len(f) == 0 or len(srt) == 0 or len(rp) == 0:
        return
    body = world.tables["body"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    coop_cuda.launch(ctx, cuda_kernels()["pressure_rigid"], len(srt), srt["x"].on("cuda"),
                     srt["v"].on("cuda"), srt["body"].on("cuda"), srt["particle"].on("cuda"),
                     body["flags"].on("cuda"), body["radius_m"].on("cuda"),
                     f["x"].on("cuda"), f["v"].on("cuda"), f["p"].on("cuda"),
                     f["rho"].on("cuda"), world.tables["fluid_grid"]["cell_start"].on("cuda"),
                     ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i),
                     ctx.const("boundary.material", boundary.packed(world)), ctx.step,
                     rp["force"].on("cuda"), rp["force_fluid"].on("cuda"),
                     rows=coop_cuda.FLUID_GRID_ROWS)  # a fluid-grid gather


def boundary_pressure_fluid_cuda(world, dt_s):
    ctx, f = world.cuda, world.fluid
    n = len(f)
    if n == 0:
        return
    g = _rigid_args(world)
    coop_cuda.launch(ctx, cuda_kernels()["pressure_fluid"], n, f["x"].on("cuda"),
                     f["v"].on("cuda"), f["p"].on("cuda"), f["rho"].on("cuda"), g["box"],
                     g["bx"], world.tables["body_bin"]["v"].on("cuda"), g["brad"],
                     g["b_start"], *g["st"], g["near_h"], *g["fgrid"], g["mat"], ctx.step,
                     f["a"].on("cuda"), f["f_rigid"].on("cuda"),
                     rows=coop_cuda.FLUID_GRID_ROWS)  # fluid-grid gathers
