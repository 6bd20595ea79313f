"""DEM contacts on CUDA (paper section 5.4, eq. 12-13): thin kernels over systems/dem.py's
`build` factory (rigid_contacts_at, fluid_contacts_at), the same two gathers as the CPU
path, with coop_cuda.group_for threads per sorted rigid particle (rigid_contacts) and per
fluid particle (fluid_contacts, adding f / m to fluid.a), each thread taking every group-th
cell row. Each pair is evaluated in the canonical order, so the two sides get opposite
forces without atomics; fluid particles outside narrow.box (the broad phase's padded union
of the F bodies) skip the rigid search. Compiled without fastmath, like the CPU kernels
(both sides of a pair must round alike).
"""
import functools

import numpy as np


from . import broadphase, coop_cuda, dem, gather
from .dem import C_INV_MF
from .jit import cuda_kernel, for_target

INF32 = np.float32(np.inf)  # a kinematic body's damper mass (dem.damper_mass_kg)


@functools.cache
def cuda_kernels():
    global cuda
    from numba import cuda
    _, rigid_contacts_at, fluid_contacts_at, _ = for_target(dem.build, "cuda")
    _, group_thread, _, BLOCK = coop_cuda.group_tools()
    put_sum = coop_cuda.put_sum()

    @cuda_kernel
    def rigid_contacts_cuda(sx, sv, sbody, spart, dyn_start, hashes, bflags, obox, bradius,
                            bmass, stx, strad, st_start, marks, fx, fv, f_start, fgrid_f,
                            fgrid_i, dem_c, step,
                            # outputs
                            pforce, pforce_fluid, group):
        sh = cuda.shared.array((6, BLOCK), np.float32)
        k, lane, t, live = group_thread(sh, 6, group, sx.shape[0])
        put_sum(sh, t, group, live, rigid_contacts_at(
            k, sx, sv, sbody, spart, dyn_start, hashes, bflags, obox, bradius, bmass, stx,
            strad, st_start, marks, fx, fv, f_start, fgrid_f, fgrid_i, dem_c,
            np.float32(0.5) * step[0], lane, group))  # as the CPU path: step[S_DT] / 2
        if live and lane == 0:
            p = spart[k]
            pforce[p, 0], pforce[p, 1], pforce[p, 2] = sh[0, t], sh[1, t], sh[2, t]
            pforce_fluid[p, 0], pforce_fluid[p, 1], pforce_fluid[p, 2] = (sh[3, t], sh[4, t],
                                                                          sh[5, t])

    @cuda_kernel
    def fluid_contacts_cuda(fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx,
                            strad, st_start, near_static, fgrid_f, fgrid_i, dem_c, step,
                            # outputs
                            a, f_rigid, group):
        sh = cuda.shared.array((6, BLOCK), np.float32)
        i, lane, t, live = group_thread(sh, 6, group, fx.shape[0])
        put_sum(sh, t, group, live, fluid_contacts_at(
            i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx, strad,
            st_start, near_static, fgrid_f, fgrid_i, dem_c,
            np.float32(0.5) * step[0], lane, group))
        if not (live and lane == 0):
            return
        inv_m = dem_c[C_INV_MF]
        ux, uy, uz, tx, ty, tz = sh[0, t], sh[1, t], sh[2, t], sh[3, t], sh[4, t], sh[5, t]
        f_rigid[i, 0], f_rigid[i, 1], f_rigid[i, 2] = ux, uy, uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m

    @cuda_kernel
    def damper_mass_cuda(mass, kinematic,
                         # outputs
                         out):
        """dem.damper_mass_kg on the device: body.mass_kg, inf for a kinematic body."""
        b = cuda.grid(1)
        if b < out.shape[0]:
            out[b] = INF32 if kinematic[b] != 0 else mass[b]

    return dict(rigid_contacts=rigid_contacts_cuda,
                fluid_contacts=fluid_contacts_cuda, damper_mass=damper_mass_cuda)


def _damper_mass(world, system):
    """dem.damper_mass_kg into a scratch of this system's own (the two DEM systems may run
    on separate lanes): one small launch, so a graph replay sees body.kinematic as it is."""
    ctx, body = world.cuda, world.tables["body"]
    out = ctx.scratch_array(f"{system}.damper_mass_kg", (len(body),), np.float32)
    ctx.launch(cuda_kernels()["damper_mass"], len(body), body["mass_kg"].on("cuda"),
               body["kinematic"].on("cuda"), out)
    return out


def _common(world):
    """The two DEM kernels' shared arguments: both hash grids' constants, the static
    particles and grid, the fluid grid, the DEM constants."""
    ctx, r = world.cuda, world.rigid
    st = world.tables["static_particle"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    return dict(
        hashes=ctx.const("rigid.hashes", gather.hash_grids(world)),
        st=(st["x"].on("cuda"), st["radius_m"].on("cuda"),
            world.tables["static_grid"]["cell_start"].on("cuda")),
        fgrid=(ctx.const("fluid.grid_f", fgrid_f), ctx.const("fluid.grid_i", fgrid_i)),
        dem=ctx.const("dem", r.packed))


def dem_rigid_cuda(world, dt_s):
    ctx = world.cuda
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    if len(rp) == 0:
        return
    c = _common(world)
    body = world.tables["body"]
    coop_cuda.launch(ctx, cuda_kernels()["rigid_contacts"], len(srt), srt["x"].on("cuda"),
                     srt["v"].on("cuda"), srt["body"].on("cuda"), srt["particle"].on("cuda"),
                     world.tables["rigid_grid"]["cell_start"].on("cuda"), c["hashes"],
                     body["flags"].on("cuda"), body["overlap_box"].on("cuda"),
                     body["radius_m"].on("cuda"), _damper_mass(world, "dem_rigid"), *c["st"],
                     ctx.const_ref("static_marks", world.rigid.static_marks),
                     f["x"].on("cuda"), f["v"].on("cuda"),
                     world.tables["fluid_grid"]["cell_start"].on("cuda"),
                     *c["fgrid"], c["dem"], ctx.step, rp["force"].on("cuda"),
                     rp["force_fluid"].on("cuda"))


def dem_fluid_cuda(world, dt_s):
    ctx, r = world.cuda, world.rigid
    f, bins = world.fluid, world.tables["body_bin"]
    nf = len(f)
    if nf == 0:
        return
    c = _common(world)
    coop_cuda.launch(ctx, cuda_kernels()["fluid_contacts"], nf, f["x"].on("cuda"),
                     f["v"].on("cuda"), broadphase.narrow_box(world, "cuda"),
                     bins["x"].on("cuda"), bins["v"].on("cuda"), bins["radius_m"].on("cuda"),
                     bins["body"].on("cuda"), _damper_mass(world, "dem_fluid"),
                     world.tables["body_bin_grid"]["cell_start"].on("cuda"), c["hashes"],
                     *c["st"], ctx.const_ref("near_static", r.near_static), *c["fgrid"],
                     c["dem"], ctx.step, f["a"].on("cuda"), f["f_rigid"].on("cuda"),
                     rows=coop_cuda.FLUID_GRID_ROWS)  # the F bodies' part: fluid-grid rows
