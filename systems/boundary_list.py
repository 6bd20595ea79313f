"""The boundary passes' list form on the CPU (systems/boundary.py): boundary_density lists
each fluid particle's boundary particles within h (body_bin's and the static set's) while it
sums their density shares, and boundary_pressure_fluid of the same substep reads that list
instead of scanning the cells again, as sph.py's density and force passes do. The pairs, and
their order, are the scan's (boundary.list_set keeps fluid_reach_gather's order and those
past h add nothing to the scan's sums), so the list form gives the scan's bits.

dem_fluid reads the same list where every contact reach is inside h (contacts_within_h):
the same pairs as its grid search (the static hash grid, the body bins), in the list's
order.

A particle with more boundary particles within h than the list holds (its width less one:
list_set's last place takes the writes past it) gets the scan in both passes; the launcher
widens the list for the next substep. CUDA scans the cells in both passes (boundary_cuda.py):
a list there would add a write and a read per particle to memory-bound passes, as for the SPH
list (sph.py's comment).

Measured at settled S4 on the 2-core CPU (docs/results.md): boundary_pressure_fluid 1.47 ->
0.52 ms, boundary_density 1.35 -> 1.05 ms (its listing is branch-free), the substep 12.0 ->
10.6 ms.
"""
import numpy as np
from numba import prange

from .boundary import (BOUNDARY_KERNEL, _common, add_pressure, boundary_pressure_fluid_cpu,
                       finish_density, fluid_density_share, fluid_pressure_share, list_set,
                       listed_density, listed_pressure, near_gates, static_set)
from .dem import (C_INV_MF, C_RF, C_RMAX, C_SMAX, DEM_KERNEL, fluid_contacts_at,
                  fluid_contacts_listed)
from .integrate import S_DT, step_constants
from .sph import NeighbourList

LIST_WIDTH = 32  # places per fluid particle at first (settled S4: at most 21, 8.2 on average)
CONTACT_MARGIN = 0.999  # contacts_within_h: the reach under h by more than float32 rounding


class BoundaryList(NeighbourList):
    """world.resources["boundary.neighbours"]: sph.NeighbourList's arrays, per fluid
    particle the boundary particles within h as boundary.list_set writes them (-(j + 1):
    body_bin row j; j + 1: row j of the static set the particle's gate reads) and their
    count (from the width less one on: the scan was used), and what it was built from
    (`built_from`: list_key), so a list from another substep, or from before a pass that ran
    on CUDA, is never read. `wanted_width`: the next substep's width, widened where a
    particle of this one had more."""
    def __init__(self):
        super().__init__(LIST_WIDTH)
        self.wanted_width = LIST_WIDTH


@BOUNDARY_KERNEL
def boundary_density_list_cpu(fx, box, bx, brad, b_start, stx, strad, st_start, wx, wrad,
                              w_start, near_h, fgrid_f, fgrid_i, mat,
                              # in/out
                              rho, p, moment, ps,
                              # outputs
                              nbr, count):
    """rho += the boundary share for fluid particles within h of a boundary particle (F
    bodies' particles inside `box`, static particles where the fluid cell is marked
    near_h: near_gates); p, the moment and p / S again. Each particle's boundary particles
    within h are listed into nbr[i] (count[i] of them) and summed over that list; past the
    list's places, the scan (fluid_density_share, as CUDA's pass)."""
    last = np.uint64(nbr.shape[1] - 1)
    for i in prange(fx.shape[0]):
        near_dyn, near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        row = nbr[i]
        c = np.uint64(0)
        if near_dyn:
            c = list_set(xi, yi, zi, bx, b_start, fgrid_f, fgrid_i, mat, -1, row, last, c)
        sx, srad, s_start = static_set(near_st, stx, strad, st_start, wx, wrad, w_start)
        if near_st != 0:
            c = list_set(xi, yi, zi, sx, s_start, fgrid_f, fgrid_i, mat, 1, row, last, c)
        count[i] = c
        if c <= last:
            s = listed_density(row, c, xi, yi, zi, bx, brad, sx, srad, mat)
        else:
            s = fluid_density_share(i, near_dyn, near_st, fx, bx, brad, b_start, stx, strad,
                                    st_start, wx, wrad, w_start, fgrid_f, fgrid_i, mat, 0, 1)
        if s[0] > 0:  # fluid away from boundary particles keeps rho, p, moment, ps bit for bit
            rho[i], p[i], moment[i], ps[i] = finish_density(rho[i], moment[i], s, mat)


@BOUNDARY_KERNEL
def boundary_pressure_fluid_list_cpu(fx, fv, p, rho, box, bx, bv, brad, b_start, stx, strad,
                                     st_start, wx, wrad, w_start, near_h, fgrid_f, fgrid_i,
                                     mat, step, nbr, count,
                                     # in/out
                                     a, f_rigid):
    """boundary.boundary_pressure_fluid_cpu over boundary_density_list_cpu's list (the scan
    past its places)."""
    last = nbr.shape[1] - 1
    for i in prange(fx.shape[0]):
        near_dyn, near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)
        if near_dyn or near_st:
            if count[i] <= last:
                sx, srad, _ = static_set(near_st, stx, strad, st_start, wx, wrad, w_start)
                fluid = (fv[i, 0], fv[i, 1], fv[i, 2], p[i], rho[i], step, mat)
                ux, uy, uz, tx, ty, tz = listed_pressure(
                    nbr[i], count[i], fx[i, 0], fx[i, 1], fx[i, 2], bx, bv, brad, sx, srad,
                    mat, fluid)
            else:
                ux, uy, uz, tx, ty, tz = fluid_pressure_share(
                    i, near_dyn, near_st, fx, fv, p, rho, bx, bv, brad, b_start, stx, strad,
                    st_start, wx, wrad, w_start, fgrid_f, fgrid_i, step, mat, 0, 1)
            add_pressure(i, ux, uy, uz, tx, ty, tz, mat, a, f_rigid)


# --- host side ------------------------------------------------------------------------


def list_key(world):
    """What the list is made from: a list of another substep or state is not read."""
    r = world.rigid
    return (world.fluid["x"].version, len(world.fluid), world.tables["body_bin"]["x"].version,
            id(r.fluid_static_x), id(r.fluid_static_wide[1]))


def boundary_density_system_cpu(world, dt_s):
    f = world.fluid
    if len(f) == 0:
        return
    bl = world.resources["boundary.neighbours"]
    bl.ensure(len(f), width=bl.wanted_width)
    boundary_density_list_cpu(f["x"].host, *_common(world), f["rho"].host, f["p"].host,
                              f["moment"].host, f["ps"].host, bl.nbr, bl.count)
    bl.built_from = list_key(world)
    widest = int(bl.count.max())
    if widest >= bl.nbr.shape[1]:  # those got the scan; the next substep's list is wider
        bl.wanted_width = 1 << widest.bit_length()


def boundary_pressure_fluid_system_cpu(world, dt_s):
    f = world.fluid
    if len(f) == 0:
        return
    c = _common(world)
    bv = world.tables["body_bin"]["v"].host
    bl = world.resources["boundary.neighbours"]
    args = (f["x"].host, f["v"].host, f["p"].host, f["rho"].host, *c[:2], bv, *c[2:],
            step_constants(world, dt_s))
    if bl.built_from == list_key(world):
        boundary_pressure_fluid_list_cpu(*args, bl.nbr, bl.count, f["a"].host,
                                         f["f_rigid"].host)
    else:  # no list of this state (e.g. the density pass ran on CUDA): the scan
        boundary_pressure_fluid_cpu(*args, f["a"].host, f["f_rigid"].host)


@DEM_KERNEL
def fluid_contacts_list_cpu(fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx,
                            strad, st_start, near_static, fgrid_f, fgrid_i, dem, step, near_h,
                            sets, nbr, count,
                            # outputs
                            a, f_rigid):
    """dem.fluid_contacts_cpu over the boundary list (dem.fluid_contacts_listed) where every
    contact partner lies within h, so in the list: sets = the static sets the list's entries
    index (boundary.fluid_static); past the list's places, the hash grid search
    (dem.fluid_contacts_at)."""
    last = nbr.shape[1] - 1
    inv_m = dem[C_INV_MF]
    half_dt = np.float32(0.5) * step[S_DT]
    for i in prange(fx.shape[0]):
        if count[i] <= last:
            near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)[1]
            sx, srad, _ = static_set(near_st, sets[0], sets[1], sets[2], sets[3], sets[4],
                                     sets[5])
            ux, uy, uz, tx, ty, tz = fluid_contacts_listed(
                i, fx, fv, nbr[i], count[i], bx, bv, brad, bbody, bmass, sx, srad, dem, half_dt)
        else:
            ux, uy, uz, tx, ty, tz = fluid_contacts_at(
                i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx, strad,
                st_start, near_static, fgrid_f, fgrid_i, dem, half_dt, 0, 1)
        f_rigid[i, 0], f_rigid[i, 1], f_rigid[i, 2] = ux, uy, uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m


def contacts_within_h(world):
    """Every fluid contact partner lies within h (the fluid's contact radius plus the largest
    rigid and static radius, dem.pack_dem's, with a margin for float32 rounding), so the
    boundary list holds them all."""
    dem = world.rigid.packed
    reach = float(dem[C_RF]) + max(float(dem[C_RMAX]), float(dem[C_SMAX]))
    return reach < CONTACT_MARGIN * world.params.fluid.smoothing_length_m
