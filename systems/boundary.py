"""Rigid particles as SPH boundary particles (after Akinci et al. 2012, "Versatile rigid-fluid
coupling for incompressible SPH"), on top of the DEM coupling of dem.py.

The particles of the F-flagged dynamic bodies and the static particles enter the fluid's
density sum and push on the fluid with the fluid particle's own pressure (pressure mirroring,
the same as the container faces of sph.py do):

    rho_i += sum_k Psi_k W_poly6(x_i - x_k)                                      (density)
    F_i<-k = -m_i Psi_k (p_i / (S rho_i^2)) M_PGRAD grad W_spiky(x_i - x_k)      (pressure)
    F_k<-i = -F_i<-k                                                            (two-way)

Psi_k = rho0 V_k is the boundary particle's "mass". V_k is the voxelizer's cube (2 r_k)^3 in
the fluid's lattice measure: Psi_k = m_f (2 r_k / s)^3 (m_f = rho0 / sum_lattice W is the
fluid particle mass, s the fluid spacing), so a body voxel at the fluid's pitch counts exactly
as one fluid particle of the seeded lattice (the plain cube (2r)^3 rho0 is 1% heavier at
h = 2 s). Akinci's estimate V_k = 1 / sum_l W(x_k - x_l) over the body's own particles is
meant for one-layer surface samplings: it inflates the volume of a solid voxel body's face
particles by ~1.6-2x while the layers behind them also count, so it is not used.

With p_k = p_i the pressure pair equals eq. 7 (x2: sph.M_PGRAD) between two fluid particles
of the seeded lattice at the same pressure, so the body gets the hydrostatic push. S is the
seeded lattice's gradient sum (sph.M_SLAT), the normalisation the body's own particles, voxels
at the fluid's pitch, are made for, not the fluid particle's own S_i (sph.gradient_sum):
scaled by S_i the plank of tests/test_capsize.py came to rest 1.6-5.0 deg off flat (7 runs),
with S 0.6-4.5 (9 runs; why S_i spreads it wider is not settled, docs/physics.md section 4).
The fluid's S_i still counts the boundary particles' shares (boundary_density), so the
fluid-fluid pairs near a body are normalised over the whole neighbourhood.

Three systems: `boundary_density` (after sph_density: += rho, p recomputed with sph's eq. 9,
only where a boundary particle is within h, so fluid away from bodies is unchanged bit for
bit), `boundary_pressure_fluid` (after dem_fluid: += fluid.a, fluid_force_from_rigid) and
`boundary_pressure_rigid` (after dem_rigid, before reduce_bodies: += rigid_particle.force,
force_from_fluid); the two pressure sides have no hazard between them.
Each pressure pair is one pure function (`boundary_force`) of (x_i - x_k, p_i, rho_i, Psi_k)
evaluated by the fluid gather and the rigid gather on the same inputs (no fastmath in these
kernels), so the two sides get exactly opposite forces without atomics, as in dem.py.

Where the boundary particles are found: both sets binned by fluid-grid cell, so a fluid
particle reads its 9 rows of contiguous cells of each, like its fluid query
(gather.fluid_reach_gather): the F bodies' particles each substep (body_bin,
systems/body_bins.py), the static particles within h of the fluid once (rigidgrid.
bin_static_by_fluid_cell, Model). The rigid side gathers the fluid from the fluid grid.
On the CPU the two fluid-side passes share a list of the boundary particles within h
(systems/boundary_list.py: the density pass writes it, the pressure pass reads it), as the
SPH passes do; CUDA scans the cells in both.

Constants: one float32 array (`pack_boundary`), sph's material array (h, poly6, spiky,
M_PGRAD, mass, eq. 9) followed by B_PSI = m_f / s^3: Psi_k = B_PSI (2 r_k)^3.
"""
import math
from collections import namedtuple

import numpy as np
from numba import prange

from hetflow.schema import BODY_F

from . import broadphase, gather, grid, sph
from .integrate import step_constants
from .jit import CPU_KERNEL_EXACT, for_target
from .rigidgrid import flagged_rows
from .integrate import S_GX, S_GY, S_GZ
from .sph import (M_SLAT, M_H, M_H2, M_MASS, M_PGRAD, M_POLY6, M_RHO0, M_SPIKY, M_TENSION, M_VISC,
                  M_WALL_MU, MATERIAL_SIZE)

B_PSI = MATERIAL_SIZE  # after sph's material constants (pack_boundary)
BOUNDARY_SIZE = MATERIAL_SIZE + 1

# No fastmath: both gathers of a pressure pair must round identically (see dem.py).
BOUNDARY_KERNEL = CPU_KERNEL_EXACT


def pack_boundary(material, material_array) -> np.ndarray:
    """sph.pack_material's array (material_array) followed by B_PSI."""
    s = material.particle_spacing_m
    return np.append(material_array, np.float32(material.particle_mass_kg / s ** 3))


def build(jit):
    zero, one, eight, half = np.float32(0.0), np.float32(1.0), np.float32(8.0), np.float32(0.5)
    third = np.float32(1.0 / 3.0)
    sph_fns = sph.build(jit)
    poly6_sum_term, pressure = sph_fns.poly6_sum_term, sph_fns.pressure
    moment_sum_term = sph_fns.moment_sum_term
    scaled_pressure = sph_fns.scaled_pressure
    _, cell_coords, linear_cell, _, grid_rows, reach_cells = grid.build(jit)
    in_box = broadphase.build(jit)[3]

    @jit
    def boundary_psi(radius, mat):
        """Psi_k = rho0 V_k, V_k the voxel cube (2 r)^3 in the fluid's lattice measure."""
        return mat[B_PSI] * (eight * radius * radius * radius)

    @jit
    def boundary_density_term(s, dx, dy, dz, psi, mat):
        """s = (poly6, moment) sums + Psi_k (h^2 - r^2)^3, Psi_k r (h - r)^2 (times M_POLY6,
        M_SPIKY / 3: boundary particle k's shares of the density and of the gradient moment,
        sph.density_from_sum)."""
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= mat[M_H2]:  # one test for both terms (each is 0 there): fewer mispredictions
            return s
        return s[0] + psi * poly6_sum_term(r2, mat[M_H2]), s[1] + psi * moment_sum_term(r2, mat)

    @jit
    def boundary_pressure(dx, dy, dz, p_i, rho_i, gx, gy, gz, mat):
        """p_k of boundary particle k seen from fluid particle i (d = x_i - x_k): p_i carried
        along the hydrostatic gradient, p_k = p_i + rho_i g . (x_k - x_i) (Adami et al. 2012,
        the body's own acceleration left out), with eq. 9's tension scaling below zero."""
        pk = p_i - rho_i * (gx * dx + gy * dy + gz * dz)
        if pk < zero:
            pk = pk * mat[M_TENSION]
        return pk

    @jit
    def boundary_force(dx, dy, dz, dvx, dvy, dvz, p_i, rho_i, psi, gx, gy, gz, mat):
        """Force on fluid particle i from boundary particle k, d = x_i - x_k, dv = v_k - v_i:
        pressure -m_i Psi_k ((p_i + p_k) / (2 S rho_i^2)) M_PGRAD grad W_spiky(d) (eq. 7
        with p_k = boundary_pressure, S the seeded lattice's gradient sum M_SLAT: see the
        module's docstring), grad W = -C (h - r)^2 d/r, and no-slip viscosity
        (m_i / rho_i) mu_wall (Psi_k / rho0) dv lap W_visc(d) (eq. 8 with the boundary
        particle's velocity and the container walls' viscosity)."""
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= mat[M_H2] or r2 <= zero:
            return zero, zero, zero
        r = math.sqrt(r2)
        q = mat[M_H] - r
        m_over_rho = mat[M_MASS] / rho_i
        p_mid = half * (p_i + boundary_pressure(dx, dy, dz, p_i, rho_i, gx, gy, gz, mat))
        sp = m_over_rho * psi * (p_mid / (mat[M_SLAT] * rho_i)) * (mat[M_SPIKY] * mat[M_PGRAD]) \
            * q * q / r
        sv = m_over_rho * mat[M_WALL_MU] * (psi / mat[M_RHO0]) * mat[M_VISC] * q
        return sp * dx + sv * dvx, sp * dy + sv * dvy, sp * dz + sv * dvz

    @jit
    def finish_density(rho_i, moment_i, bsum, mat):
        """rho_i and moment_i plus the boundary shares bsum (boundary_density_term), eq. 9
        again and the scaled pressure p / S (sph.density_from_sum)."""
        rho = rho_i + mat[M_POLY6] * bsum[0]
        p = pressure(rho, mat)
        moment = moment_i + mat[M_SPIKY] * third * bsum[1]
        return rho, p, moment, scaled_pressure(p, rho, moment, mat)

    @jit
    def density_pair(s, j, env):
        """s + boundary_density_term of binned boundary particle j (an F body's or a static
        one); env = (xi, yi, zi, bx, brad, mat): the set's positions and radii."""
        xi, yi, zi, bx, brad, mat = env
        return boundary_density_term(s, xi - bx[j, 0], yi - bx[j, 1], zi - bx[j, 2],
                                     boundary_psi(brad[j], mat), mat)

    @jit
    def fluid_side_force(u, dx, dy, dz, dvx, dvy, dvz, psi, fluid):
        """u + boundary_force on fluid particle i (fluid = (vxi, vyi, vzi, p_i, rho_i, step,
        mat)) from a boundary particle at x_i - d moving at v_i + dv."""
        _, _, _, p_i, rho_i, step, mat = fluid
        gx, gy, gz = boundary_force(dx, dy, dz, dvx, dvy, dvz, p_i, rho_i, psi,
                                    step[S_GX], step[S_GY], step[S_GZ], mat)
        return u[0] + gx, u[1] + gy, u[2] + gz

    @jit
    def dynamic_pressure_pair(u, j, env):
        """u + boundary_force on fluid particle i from F-body particle j (body_bin); env =
        (xi, yi, zi, bx, bv, brad, mat, fluid) (fluid: fluid_side_force's)."""
        xi, yi, zi, bx, bv, brad, mat, fluid = env
        return fluid_side_force(u, xi - bx[j, 0], yi - bx[j, 1], zi - bx[j, 2],
                                bv[j, 0] - fluid[0], bv[j, 1] - fluid[1], bv[j, 2] - fluid[2],
                                boundary_psi(brad[j], mat), fluid)

    @jit
    def static_pressure_pair(t, j, env):
        """t + boundary_force on fluid particle i from static particle j (at rest); env =
        (xi, yi, zi, stx, strad, mat, fluid)."""
        xi, yi, zi, stx, strad, mat, fluid = env
        return fluid_side_force(t, xi - stx[j, 0], yi - stx[j, 1], zi - stx[j, 2], -fluid[0],
                                -fluid[1], -fluid[2], boundary_psi(strad[j], mat), fluid)

    @jit
    def rigid_pressure_pair(u, j, env):
        """u minus boundary_force on fluid particle j from the rigid particle at xk, vk;
        env = (xk, yk, zk, vxk, vyk, vzk, psi, fx, fv, p, rho, step, mat)."""
        xk, yk, zk, vxk, vyk, vzk, psi, fx, fv, p, rho, step, mat = env
        gx, gy, gz = boundary_force(fx[j, 0] - xk, fx[j, 1] - yk, fx[j, 2] - zk,
                                    vxk - fv[j, 0], vyk - fv[j, 1], vzk - fv[j, 2], p[j],
                                    rho[j], psi, step[S_GX], step[S_GY], step[S_GZ], mat)
        return u[0] - gx, u[1] - gy, u[2] - gz

    density_gather = gather.fluid_reach_gather(jit, density_pair)
    dynamic_pressure_gather = gather.fluid_reach_gather(jit, dynamic_pressure_pair)
    static_pressure_gather = gather.fluid_reach_gather(jit, static_pressure_pair)
    rigid_pressure_gather = gather.fluid_reach_gather(jit, rigid_pressure_pair)

    @jit
    def rigid_pressure_at(k, sx, sv, b, bradius, fx, fv, p, rho, f_start, fgrid_f, fgrid_i,
                          mat, step, lane, lanes):
        """Force on sorted rigid particle k (of F body b) from the fluid within h: the
        opposite of each pair's boundary_force, gathered from the fluid grid (cell h), cell
        rows lane, lane + lanes, ..."""
        xk, yk, zk = sx[k, 0], sx[k, 1], sx[k, 2]
        env = (xk, yk, zk, sv[k, 0], sv[k, 1], sv[k, 2], boundary_psi(bradius[b], mat), fx, fv,
               p, rho, step, mat)
        return rigid_pressure_gather((zero, zero, zero), xk, yk, zk, mat[M_H], f_start,
                                     fgrid_f, fgrid_i, env, lane, lanes)

    @jit
    def add_rigid_pressure(q, ux, uy, uz, pforce, pforce_fluid):
        """rigid_particle q's force and force_from_fluid += (ux, uy, uz)."""
        pforce[q, 0] += ux
        pforce[q, 1] += uy
        pforce[q, 2] += uz
        pforce_fluid[q, 0] += ux
        pforce_fluid[q, 1] += uy
        pforce_fluid[q, 2] += uz

    @jit
    def inside_grid(px, py, pz, grid_f, grid_i):
        """The point lies in the fluid grid's box (no coordinate clamped by cell_coords); the
        bounds compared as float32, as grid.clamp_cell does (no float64 on the GPU)."""
        inv = grid_f[3]
        qx, qy, qz = (px - grid_f[0]) * inv, (py - grid_f[1]) * inv, (pz - grid_f[2]) * inv
        return (zero <= qx and qx < np.float32(grid_i[0]) and zero <= qy
                and qy < np.float32(grid_i[1]) and zero <= qz and qz < np.float32(grid_i[2]))

    @jit
    def near_gates(fx, i, box, near_h, fgrid_f, fgrid_i):
        """(near_dynamic, near_static) of fluid particle i, the gates of its two boundary
        queries on both devices: inside `box` (narrow.box: the F bodies' union AABB padded
        by the narrow reach, made by the broad phase; where no F particle lies in its 27
        cells the query reads 9 empty rows), and in a fluid-grid cell marked within h of a
        static particle (near_h: near_static_h, Model): near_static is 0 (no), 1 (inside
        the grid's box: the compact static set) or 2 (outside it: the wide set;
        rigidgrid.bin_static_by_fluid_cell)."""
        px, py, pz = fx[i, 0], fx[i, 1], fx[i, 2]
        c0, c1, c2 = cell_coords(px, py, pz, fgrid_f, fgrid_i)
        c = linear_cell(c0, c1, c2, fgrid_i)
        near = 0
        if c < near_h.shape[0] and near_h[c] != 0:
            near = 1 if inside_grid(px, py, pz, fgrid_f, fgrid_i) else 2
        return in_box(box, fx, i), near

    @jit
    def static_set(near_static, stx, strad, st_start, wx, wrad, w_start):
        """(x, radius_m, cell_start) of the static set near_gates' near_static reads: the
        compact set for 1, the wide one for 2 (for 0: the compact, read by no one). The CPU
        list kernels' choice (boundary_list.py); the CUDA shares branch instead (registers,
        ptx_check --registers)."""
        if near_static == 2:
            return wx, wrad, w_start
        return stx, strad, st_start

    @jit
    def fluid_density_share(i, near_dynamic, near_static, fx, bx, brad, b_start, stx, strad,
                            st_start, wx, wrad, w_start, fgrid_f, fgrid_i, mat, lane, lanes):
        """Fluid particle i's boundary (density, moment) sums (boundary_density_term) over
        the F bodies' particles (body_bin: bx, brad, b_start) and/or the static ones within
        h (the compact set stx, strad, st_start, or for near_static 2 the wide set wx, wrad,
        w_start), as the caller's gate says, over cell rows lane, lane + lanes, ... (lane 0
        of 1: all)."""
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        h = mat[M_H]
        s = (zero, zero)
        if near_dynamic:
            s = density_gather(s, xi, yi, zi, h, b_start, fgrid_f, fgrid_i,
                               (xi, yi, zi, bx, brad, mat), lane, lanes)
        # two calls, not one on static_set's choice: 70 registers on CUDA instead of 72
        if near_static == 1:
            s = density_gather(s, xi, yi, zi, h, st_start, fgrid_f, fgrid_i,
                               (xi, yi, zi, stx, strad, mat), lane, lanes)
        elif near_static == 2:
            s = density_gather(s, xi, yi, zi, h, w_start, fgrid_f, fgrid_i,
                               (xi, yi, zi, wx, wrad, mat), lane, lanes)
        return s

    @jit
    def fluid_pressure_share(i, near_dynamic, near_static, fx, fv, p, rho, bx, bv, brad,
                             b_start, stx, strad, st_start, wx, wrad, w_start, fgrid_f,
                             fgrid_i, step, mat, lane, lanes):
        """Boundary pressure force on fluid particle i from the dynamic (u: body_bin) and
        the static (t: the compact set, or the wide one for near_static 2) particles within
        h, as the caller's gate says, over cell rows lane, lane + lanes, ..."""
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        h = mat[M_H]
        fluid = (fv[i, 0], fv[i, 1], fv[i, 2], p[i], rho[i], step, mat)
        ux = uy = uz = tx = ty = tz = zero
        if near_dynamic:
            ux, uy, uz = dynamic_pressure_gather(
                (zero, zero, zero), xi, yi, zi, h, b_start, fgrid_f, fgrid_i,
                (xi, yi, zi, bx, bv, brad, mat, fluid), lane, lanes)
        # two calls, as in fluid_density_share: 82 registers on CUDA instead of 87
        if near_static == 1:
            tx, ty, tz = static_pressure_gather(
                (zero, zero, zero), xi, yi, zi, h, st_start, fgrid_f, fgrid_i,
                (xi, yi, zi, stx, strad, mat, fluid), lane, lanes)
        elif near_static == 2:
            tx, ty, tz = static_pressure_gather(
                (zero, zero, zero), xi, yi, zi, h, w_start, fgrid_f, fgrid_i,
                (xi, yi, zi, wx, wrad, mat, fluid), lane, lanes)
        return ux, uy, uz, tx, ty, tz

    @jit
    def list_set(xi, yi, zi, gx, start, fgrid_f, fgrid_i, mat, sign, row, last, c):
        """The CPU list form (boundary_list.py): the binned set's particles within h of the
        point, in fluid_reach_gather's order, appended to `row` from its c-th place as
        sign * (j + 1) (-1: body_bin, 1: a static set); every candidate is written at the
        next place, which moves on only for one within h (no branch on the test), and past
        `last` the writes go to `last`. Returns the new c (unsigned). fluid_reach_gather's
        rows written out, and sph.list_within's listing idiom: a gather's pair would hold
        `row` in its env tuple, whose stores numba's parfors drop (sph.py's comment)."""
        h2 = mat[M_H2]
        x0, x1, y0, ny, z0, rows = grid_rows(xi, yi, zi, reach_cells(mat[M_H], fgrid_f),
                                             fgrid_f, fgrid_i)
        for r in range(rows):
            base = fgrid_i[0] * (y0 + r % ny + fgrid_i[1] * (z0 + r // ny))
            for j in range(start[base + x0], start[base + x1 + 1]):
                dx, dy, dz = xi - gx[j, 0], yi - gx[j, 1], zi - gx[j, 2]
                row[min(c, last)] = sign * (j + 1)
                c += np.uint64(dx * dx + dy * dy + dz * dz < h2)
        return c

    listed_density_gather = gather.list_gather(jit, density_pair, density_pair)
    listed_pressure_gather = gather.list_gather(
        jit, gather.first_of_two(jit, dynamic_pressure_pair),
        gather.second_of_two(jit, static_pressure_pair))

    @jit
    def listed_density(row, count, xi, yi, zi, bx, brad, sx, srad, mat):
        """fluid_density_share's sums over a list of list_set: the same pairs in the same
        order (those past h add nothing there), so the same bits."""
        return listed_density_gather((zero, zero), row, count, (xi, yi, zi, bx, brad, mat),
                                     (xi, yi, zi, sx, srad, mat))

    @jit
    def listed_pressure(row, count, xi, yi, zi, bx, bv, brad, sx, srad, mat, fluid):
        """fluid_pressure_share over a list of list_set (the same bits, as listed_density)."""
        return listed_pressure_gather((zero, zero, zero, zero, zero, zero), row, count,
                                      (xi, yi, zi, bx, bv, brad, mat, fluid),
                                      (xi, yi, zi, sx, srad, mat, fluid))

    @jit
    def add_pressure(i, ux, uy, uz, tx, ty, tz, mat, a, f_rigid):
        """a[i] += the boundary pressure force / m; f_rigid[i] += the dynamic bodies' part."""
        inv_m = one / mat[M_MASS]
        f_rigid[i, 0] += ux
        f_rigid[i, 1] += uy
        f_rigid[i, 2] += uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m

    return BoundaryFunctions(boundary_psi, boundary_density_term, boundary_force,
                             finish_density, rigid_pressure_at, add_rigid_pressure,
                             near_gates, static_set, fluid_density_share,
                             fluid_pressure_share, add_pressure, list_set, listed_density,
                             listed_pressure)


BoundaryFunctions = namedtuple("BoundaryFunctions", (
    "boundary_psi", "boundary_density_term", "boundary_force", "finish_density",
    "rigid_pressure_at", "add_rigid_pressure", "near_gates", "static_set",
    "fluid_density_share", "fluid_pressure_share", "add_pressure", "list_set",
    "listed_density", "listed_pressure"))
(boundary_psi, boundary_density_term, boundary_force, finish_density, rigid_pressure_at,
 add_rigid_pressure, near_gates, static_set, fluid_density_share, fluid_pressure_share,
 add_pressure, list_set, listed_density, listed_pressure) = for_target(build, "cpu_exact")


@BOUNDARY_KERNEL
def boundary_pressure_fluid_cpu(fx, fv, p, rho, box, bx, bv, brad, b_start, stx, strad,
                                st_start, wx, wrad, w_start, near_h, fgrid_f, fgrid_i, mat,
                                step,
                                # in/out
                                a, f_rigid):
    """Boundary pressure force on each fluid particle: a += F / m; f_rigid += the dynamic
    bodies' part (the fluid side of the fluid-rigid exchange)."""
    for i in prange(fx.shape[0]):
        near_dyn, near_st = near_gates(fx, i, box, near_h, fgrid_f, fgrid_i)
        if near_dyn or near_st:
            ux, uy, uz, tx, ty, tz = fluid_pressure_share(
                i, near_dyn, near_st, fx, fv, p, rho, bx, bv, brad, b_start, stx, strad,
                st_start, wx, wrad, w_start, fgrid_f, fgrid_i, step, mat, 0, 1)
            add_pressure(i, ux, uy, uz, tx, ty, tz, mat, a, f_rigid)


@BOUNDARY_KERNEL
def boundary_pressure_rigid_cpu(sx, sv, sbody, spart, dyn_start, bflags, bradius, fx, fv, p,
                                rho, f_start, fgrid_f, fgrid_i, mat, step,
                                # in/out
                                pforce, pforce_fluid):
    """The opposite of boundary_force on each F-flagged body's particles, gathered from the
    fluid grid (cell h): += rigid_particle.force and force_from_fluid. Only the flagged
    prefix of the sorted slots (rigidgrid.flagged_rows of the dynamic grid's dyn_start) can
    hold an F body's particle."""
    for k in prange(flagged_rows(dyn_start)):
        b = sbody[k]
        if bflags[b] & BODY_F:
            ux, uy, uz = rigid_pressure_at(k, sx, sv, b, bradius, fx, fv, p, rho, f_start,
                                           fgrid_f, fgrid_i, mat, step, 0, 1)
            add_rigid_pressure(spart[k], ux, uy, uz, pforce, pforce_fluid)


# --- host side ------------------------------------------------------------------------


def packed(world):
    """The boundary kernels' constants: sph's material array and B_PSI (pack_boundary)."""
    return pack_boundary(world.params.fluid, world.material)


def near_static_h(world):
    """Fluid-grid cells within h of a static particle (Model: rigidgrid.build_static_grid)."""
    return world.rigid.near_static_h


def fluid_static(world):
    """(x, radius_m, cell_start) of the static particles near the fluid grid, then of those
    near the world (x, radius_m, cell_start), by fluid-grid cell (Model:
    rigidgrid.bin_static_by_fluid_cell), what the fluid's static queries read."""
    r = world.rigid
    w_start, wx, wrad = r.fluid_static_wide
    return r.fluid_static_x, r.fluid_static_radius_m, r.fluid_static_start, wx, wrad, w_start


def _common(world):
    """(narrow.box, body_bin x, radius, cell_start, the static set, near_static_h, the fluid
    grid, the constants): the fluid-side boundary kernels' arguments; the pressure pass
    adds body_bin.v after x."""
    bins = world.tables["body_bin"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    return (broadphase.narrow_box(world, "cpu"), bins["x"].host, bins["radius_m"].host,
            world.tables["body_bin_grid"]["cell_start"].host, *fluid_static(world),
            near_static_h(world), fgrid_f, fgrid_i, packed(world))


def boundary_pressure_rigid_system_cpu(world, dt_s):
    f = world.fluid
    srt, body = world.tables["rigid_sorted"], world.tables["body"]
    if len(f) == 0 or len(srt) == 0:
        return
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    boundary_pressure_rigid_cpu(srt["x"].host, srt["v"].host, srt["body"].host,
                                srt["particle"].host,
                                world.tables["rigid_grid"]["cell_start"].host,
                                body["flags"].host, body["radius_m"].host,
                                f["x"].host, f["v"].host, f["p"].host, f["rho"].host,
                                world.tables["fluid_grid"]["cell_start"].host,
                                fgrid_f, fgrid_i, packed(world), step_constants(world, dt_s),
                                world.tables["rigid_particle"]["force"].host,
                                world.tables["rigid_particle"]["force_fluid"].host)


def _systems():
    from hetflow.scheduler import System
    from .boundary_list import boundary_density_system_cpu, boundary_pressure_fluid_system_cpu
    from .cuda_path import cuda_path
    rigid_reads = ("body_bin.x", "body_bin.radius_m", "body_bin_grid.cell_start",
                   "narrow.box")  # the static particles: Model (fluid_static)
    fluid_side = ("fluid.x", "fluid.v", "fluid.p", "fluid.rho")
    model = ("rigid", "params", "material", "fluid_grid_spec")
    return (System("boundary_density",
                   reads=("fluid.x", "fluid.rho", "fluid.p", "fluid.moment", "fluid.ps")
                   + rigid_reads,
                   writes=("fluid.rho", "fluid.p", "fluid.moment", "fluid.ps"),
                   cpu=boundary_density_system_cpu,
                   cuda=cuda_path("boundary_cuda", "boundary_density_cuda"),
                   checks=("fluid.rho",), model=model, resources=("boundary.neighbours",),
                   doc="rigid and static particles in the SPH density (Akinci 2012); eq. 9"),
            System("boundary_pressure_fluid",
                   reads=fluid_side + ("fluid.a", "fluid.f_rigid", "body_bin.v")
                   + rigid_reads,
                   writes=("fluid.a", "fluid.f_rigid"), cpu=boundary_pressure_fluid_system_cpu,
                   cuda=cuda_path("boundary_cuda", "boundary_pressure_fluid_cuda"),
                   checks=("fluid.a",), model=model, resources=("boundary.neighbours",),
                   doc="boundary pressure force on the fluid from rigid and static particles "
                       "(Akinci 2012)"),
            System("boundary_pressure_rigid",
                   reads=fluid_side + ("fluid_grid.cell_start", "rigid_sorted.x",
                                       "rigid_sorted.v", "rigid_sorted.body",
                                       "rigid_sorted.particle", "body.flags", "body.radius_m",
                                       "rigid_particle.force", "rigid_particle.force_fluid",
                                       "rigid_grid.cell_start"),
                   writes=("rigid_particle.force", "rigid_particle.force_fluid"),
                   cpu=boundary_pressure_rigid_system_cpu,
                   cuda_unread=("rigid_grid.cell_start",),  # CUDA: every slot, by body flag
                   cuda=cuda_path("boundary_cuda", "boundary_pressure_rigid_cuda"), model=model,
                   doc="its opposite on the F bodies' particles (Akinci 2012)"))


BOUNDARY_DENSITY, BOUNDARY_PRESSURE_FLUID, BOUNDARY_PRESSURE_RIGID = _systems()
