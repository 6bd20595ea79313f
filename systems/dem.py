"""DEM contacts (paper section 5.4, eq. 12-13) between particle pairs:
fluid-rigid, rigid-rigid, rigid-static and fluid-static, and between rigid particles and
the container faces where BoxContainer.rigid_walls is set (`wall_at`: a face is static
matter, the contact runs along its normal).

One pure function, `contact_force`, gives the force on particle a from particle b:
    f = k (t_rad - |r|) n + eta (v_ab . n) n + f_t        (eq. 12 spring, eq. 13 damper)
with r = x_a - x_b, n = r / |r|, v_ab = v_b - v_a, t_rad = R_a + R_b, and a tangential
friction f_t = min(kt |v_t|, mu |f_n|) v_t / |v_t| (v_t the tangential part of v_ab).
Every pair is evaluated in a canonical order (a = the rigid particle of a fluid-rigid or
rigid-static pair, the lower rigid_particle row of a rigid-rigid pair, the fluid particle of
a fluid-static pair) by the same arithmetic on the same inputs, so the two sides get exactly
opposite forces (Newton's third law) without any scatter or atomics: each particle gathers
its own sum in parallel.

Per-particle physics (`build`, shared with systems/dem_cuda.py): rigid_contacts_at (one
sorted dynamic particle: dynamic grid R near the body's overlap box, static grid S, fluid
grid F, each queried only if the body's broad-phase flag has it) and fluid_contacts_at (one
fluid particle: the F bodies' particles by fluid-grid cell, body_bin (systems/body_bins.py),
inside narrow.box, the broad phase's padded union of the F bodies; static grid where the
fluid cell is marked near a static particle). Two systems, one per gather, with no hazard
between them (they may run side by side on CUDA lanes): dem_rigid (rigid_contacts ->
rigid_particle.force) and dem_fluid (fluid_contacts adds f / m to fluid.a, so it runs after
sph_forces and before integrate_fluid). The kernels only pick the particle and store.
Compiled without fastmath on both targets (`for_target(build, "cpu_exact")`), so the two
sides of a pair round alike.

The kernels' `bmass` is `damper_mass_kg` (body.mass_kg, inf for a kinematic body), read
only by the damper's h_over_m: a kinematic body is infinite mass to its contacts.

Constants travel as one float32 array (`pack_dem`): per pair kind (K_RR, K_RS, K_FR, K_FS)
four values [k, eta, mu, kt] at kind * 4, then C_RF (fluid particle contact radius, FLUID_CONTACT_SCALE x its radius), C_INV_MF
(1 / fluid particle mass), C_RMAX (largest rigid particle radius), C_SMAX (largest static
particle radius), C_WALLS (1: the container faces hold bodies), C_WALL_LO / C_WALL_HI
(the faces, 3 values each): Model, never written in a step. The damper's dt / 2 is
0.5 * step[S_DT] of the step constants (integrate.pack_step) on both devices.
"""
import math

import numpy as np
from numba import prange

from hetflow.schema import BODY_F, BODY_R, BODY_S

from . import broadphase, gather, grid, rigidgrid
from .gather import H_DYNAMIC, H_STATIC, H_STATIC_MARKS
from .integrate import S_DT, step_constants
from .jit import CPU_KERNEL_EXACT, for_target
from .rigidgrid import flagged_rows

K_RR, K_RS, K_FR, K_FS = 0, 1, 2, 3
C_RF, C_INV_MF, C_RMAX, C_SMAX = 16, 17, 18, 19
C_WALLS, C_WALL_LO, C_WALL_HI = 20, 21, 24  # BoxContainer.rigid_walls (1/0), faces min, max
DEM_SIZE = 27
# The contact normal of a coincident pair (r = 0), for particle a of its canonical order.
COINCIDENT_NORMAL = (0.0, 1.0, 0.0)
# The contact radius of a fluid particle (C_RF) as a fraction of its radius (half the
# spacing). Rigid and static particles are SPH boundary particles (systems/boundary.py): their
# pressure keeps the fluid at its own spacing from them, so the DEM contact is only a guard
# against penetration. At the full radius, t_rad = R + s/2 equals the rest distance and the
# spring pushes on every slightly compressed neighbour, on top of the boundary pressure (~3%
# more lift under a floating box: it sat ~0.15-0.2 spacing higher). That the contact must start
# inside the rest distance follows from the boundary particles; where (here: past a quarter
# spacing of penetration) is a choice, not fitted to a draft: any radius well inside the rest
# distance and beyond the fluid's noise does the same (issue 14: DEM 0.6-0.8% of a floating
# box's lift now, docs/rigid.md).
FLUID_CONTACT_SCALE = 0.5

# No fastmath here (nor in the "cpu_exact" helpers): the two sides of a pair must round
# identically (no FMA contraction that could differ between the rigid and the fluid kernel).
DEM_KERNEL = CPU_KERNEL_EXACT


def pack_dem(dem_params, fluid_radius_m, fluid_mass_kg, rigid_radius_max_m,
             static_radius_max_m, container=None) -> np.ndarray:
    out = np.zeros(DEM_SIZE, np.float32)
    for kind, c in enumerate(dem_params.kinds()):
        out[kind * 4:kind * 4 + 4] = (c.stiffness_n_m, c.damping_n_s_m, c.friction,
                                      c.tangential_damping_n_s_m)
    out[C_RF], out[C_INV_MF] = FLUID_CONTACT_SCALE * fluid_radius_m, 1.0 / fluid_mass_kg
    out[C_RMAX], out[C_SMAX] = rigid_radius_max_m, static_radius_max_m
    if container is not None and container.rigid_walls:
        out[C_WALLS] = 1.0
        out[C_WALL_LO:C_WALL_LO + 3], out[C_WALL_HI:C_WALL_HI + 3] = container.min_m, \
            container.max_m
    return out


def build(jit):
    zero = np.float32(0.0)
    one = np.float32(1.0)
    _, cell_coords, linear_cell, _, _, _ = grid.build(jit)
    in_box = broadphase.build(jit)[3]
    cell_of, hash_cell = rigidgrid.build(jit)[:2]

    @jit
    def normal_contact(nx, ny, nz, r, dvx, dvy, dvz, t_rad, dem, kind, h_over_m):
        """contact_force along the unit normal n (b to a) at centre distance r < t_rad."""
        base = kind * 4
        vn = dvx * nx + dvy * ny + dvz * nz
        spring = dem[base] * (t_rad - r)  # eq. 12
        vh = vn - h_over_m * (spring + dem[base + 1] * vn)
        fn = spring + dem[base + 1] * vh  # eq. 13 damper at the half-step velocity
        fx, fy, fz = fn * nx, fn * ny, fn * nz
        kt = dem[base + 3]
        if kt > zero:
            tx, ty, tz = dvx - vn * nx, dvy - vn * ny, dvz - vn * nz
            vt = math.sqrt(tx * tx + ty * ty + tz * tz)
            if vt > zero:
                ft = kt * vt
                cap = dem[base + 2] * abs(fn)
                if ft > cap:
                    ft = cap
                s = ft / vt
                fx, fy, fz = fx + s * tx, fy + s * ty, fz + s * tz
        return fx, fy, fz

    @jit
    def contact_force(dx, dy, dz, dvx, dvy, dvz, t_rad, dem, kind, h_over_m):
        """Force on a from b (eq. 12-13): d = x_a - x_b, dv = v_b - v_a, t_rad = R_a + R_b.
        h_over_m = (dt / 2) (1/m_a + 1/m_b): the damper reads the normal velocity predicted
        half a step ahead under this pair's force (first-order explicit damping loses or
        gains up to ~10% of the restitution at 20 steps per contact; this keeps it < 1%).
        At r = 0 the normal is COINCIDENT_NORMAL (+y for a): every pair is evaluated in its
        canonical order, so b gets exactly the opposite and coincident particles separate
        (full spring k t_rad) deterministically, on both targets."""
        r2 = dx * dx + dy * dy + dz * dz
        if r2 >= t_rad * t_rad:
            return zero, zero, zero
        if r2 <= zero:  # coincident: a is pushed along +y, b along -y (COINCIDENT_NORMAL)
            return normal_contact(zero, one, zero, zero, dvx, dvy, dvz, t_rad, dem, kind,
                                  h_over_m)
        r = math.sqrt(r2)
        inv = one / r
        return normal_contact(dx * inv, dy * inv, dz * inv, r, dvx, dvy, dvz, t_rad, dem, kind,
                              h_over_m)

    @jit
    def other_body(j, env):
        """accept of the rigid-rigid gather: candidate j is not of body b; env = (sbody, b,
        ...)."""
        sbody, b = env[0], env[1]
        return sbody[j] != b

    @jit
    def own_bucket(lo, hi, env):
        """skip of the rigid-rigid gather: the bucket's rows lo .. hi - 1 hold only body
        b's particles; env = (sbody, b, ...). A body's particles are one block of
        rigid_particle rows and a bucket keeps row order (rigidgrid), so its particles of b
        are one run: first and last of b means all of b. Settled S4: most of the buckets a
        rigid particle's search visits are its own body's."""
        sbody, b = env[0], env[1]
        return lo < hi and sbody[lo] == b and sbody[hi - 1] == b

    @jit
    def rigid_rigid_pair(a, j, env):
        """a + the force on sorted rigid particle k (row p, body b) from particle j of
        another body, the pair in canonical order (lower rigid_particle row is a); env =
        (sbody, b, p, xi, yi, zi, vxi, vyi, vzi, ri, inv_mb, sx, sv, spart, bradius, bmass,
        dem, half_dt)."""
        (sbody, _, p, xi, yi, zi, vxi, vyi, vzi, ri, inv_mb, sx, sv, spart, bradius, bmass,
         dem, half_dt) = env
        bj = sbody[j]
        t_rad = ri + bradius[bj]
        hm = half_dt * (inv_mb + one / bmass[bj])
        if p < spart[j]:
            gx, gy, gz = contact_force(xi - sx[j, 0], yi - sx[j, 1], zi - sx[j, 2],
                                       sv[j, 0] - vxi, sv[j, 1] - vyi, sv[j, 2] - vzi,
                                       t_rad, dem, K_RR, hm)
            return a[0] + gx, a[1] + gy, a[2] + gz
        gx, gy, gz = contact_force(sx[j, 0] - xi, sx[j, 1] - yi, sx[j, 2] - zi,
                                   vxi - sv[j, 0], vyi - sv[j, 1], vzi - sv[j, 2],
                                   t_rad, dem, K_RR, hm)
        return a[0] - gx, a[1] - gy, a[2] - gz

    @jit
    def static_pair(a, j, env):
        """a + the force on a particle at x (velocity v, radius ri) from static particle j
        (pair kind K_RS or K_FS; static is b); env = (xi, yi, zi, vxi, vyi, vzi, ri, stx,
        strad, dem, kind, h_over_m)."""
        xi, yi, zi, vxi, vyi, vzi, ri, stx, strad, dem, kind, h_over_m = env
        gx, gy, gz = contact_force(xi - stx[j, 0], yi - stx[j, 1], zi - stx[j, 2], -vxi, -vyi,
                                   -vzi, ri + strad[j], dem, kind, h_over_m)
        return a[0] + gx, a[1] + gy, a[2] + gz

    @jit
    def rigid_fluid_pair(a, j, env):
        """a + the force on a rigid particle at x (velocity v) from fluid particle j (K_FR;
        contact radius t_rad); env = (xi, yi, zi, vxi, vyi, vzi, t_rad, fx, fv, dem,
        h_over_m)."""
        xi, yi, zi, vxi, vyi, vzi, t_rad, fx, fv, dem, h_over_m = env
        gx, gy, gz = contact_force(xi - fx[j, 0], yi - fx[j, 1], zi - fx[j, 2],
                                   fv[j, 0] - vxi, fv[j, 1] - vyi, fv[j, 2] - vzi, t_rad, dem,
                                   K_FR, h_over_m)
        return a[0] + gx, a[1] + gy, a[2] + gz

    @jit
    def fluid_rigid_pair(a, j, env):
        """a + the force on fluid particle i from F-body particle j (body_bin row), the
        rigid particle being a of the pair (K_FR); env = (xi, yi, zi, vxi, vyi, vzi, rf, bx,
        bv, brad, bbody, bmass, dem, half_dt)."""
        xi, yi, zi, vxi, vyi, vzi, rf, bx, bv, brad, bbody, bmass, dem, half_dt = env
        gx, gy, gz = contact_force(bx[j, 0] - xi, bx[j, 1] - yi, bx[j, 2] - zi,
                                   vxi - bv[j, 0], vyi - bv[j, 1], vzi - bv[j, 2],
                                   brad[j] + rf, dem, K_FR,
                                   half_dt * (one / bmass[bbody[j]] + dem[C_INV_MF]))
        return a[0] - gx, a[1] - gy, a[2] - gz

    rigid_rigid_gather = gather.hash_gather(jit, rigid_rigid_pair, other_body, own_bucket)
    static_gather = gather.hash_gather(jit, static_pair)
    rigid_fluid_gather = gather.fluid_reach_gather(jit, rigid_fluid_pair)
    fluid_rigid_gather = gather.fluid_reach_gather(jit, fluid_rigid_pair)
    listed_contacts_gather = gather.list_gather(jit, gather.first_of_two(jit, fluid_rigid_pair),
                                                gather.second_of_two(jit, static_pair))

    @jit
    def near_overlap(obox, b, xi, yi, zi, pad):
        """The point lies within pad of body b's overlap box (body.overlap_box, the union of
        its AABB's overlaps with other bodies'): a particle of b farther out touches no other
        body's, whose AABB it would have to reach."""
        return (obox[b, 0] - pad <= xi and xi <= obox[b, 3] + pad
                and obox[b, 1] - pad <= yi and yi <= obox[b, 4] + pad
                and obox[b, 2] - pad <= zi and zi <= obox[b, 5] + pad)

    @jit
    def rigid_rigid_at(k, sx, sv, sbody, spart, dyn_start, hashes, obox, bradius, bmass, dem,
                       half_dt, ax, ay, az, lane, lanes):
        """(ax, ay, az) plus the force on sorted rigid particle k from other bodies'
        particles in the dynamic grid (rigid_rigid_pair), searched only near its body's
        overlap box; cell rows lane, lane + lanes, ..."""
        xi, yi, zi = sx[k, 0], sx[k, 1], sx[k, 2]
        b = sbody[k]
        ri = bradius[b]
        reach = ri + dem[C_RMAX]
        if not near_overlap(obox, b, xi, yi, zi, reach):
            return ax, ay, az
        env = (sbody, b, spart[k], xi, yi, zi, sv[k, 0], sv[k, 1], sv[k, 2], ri,
               one / bmass[b], sx, sv, spart, bradius, bmass, dem, half_dt)
        return rigid_rigid_gather((ax, ay, az), xi, yi, zi, reach, sx, dyn_start, hashes,
                                  H_DYNAMIC, env, lane, lanes)

    @jit
    def near_static_cell(marks, hashes, xi, yi, zi):
        """The point's cell is marked in the static marks (rigidgrid.near_static_marks): else
        no static particle lies within a rigid particle's contact reach of it."""
        inv, mask = hashes[H_STATIC_MARKS], int(hashes[H_STATIC_MARKS + 1]) - 1
        h = hash_cell(cell_of(xi, inv), cell_of(yi, inv), cell_of(zi, inv), mask)
        return (marks[h >> 5] >> (h & 31)) & 1 != 0  # bit h of the uint32 words

    @jit
    def static_at(xi, yi, zi, vxi, vyi, vzi, ri, stx, strad, st_start, hashes, dem, kind,
                  h_over_m, ax, ay, az, lane, lanes):
        """(ax, ay, az) plus the force on a particle at x (velocity v, radius ri) from the
        static particles in the static grid (static_pair); cell rows lane, lane + lanes..."""
        env = (xi, yi, zi, vxi, vyi, vzi, ri, stx, strad, dem, kind, h_over_m)
        return static_gather((ax, ay, az), xi, yi, zi, ri + dem[C_SMAX], stx, st_start,
                             hashes, H_STATIC, env, lane, lanes)

    @jit
    def wall_at(xi, yi, zi, vxi, vyi, vzi, ri, dem, h_over_m, ax, ay, az):
        """(ax, ay, az) plus the push of the container faces that hold bodies
        (BoxContainer.rigid_walls) on a rigid particle at x (velocity v, radius ri): each face
        is static matter, a rigid-static contact (K_RS, eq. 12-13) along its inward normal
        at the particle centre's distance d from it, for d < ri (d <= 0: past the face)."""
        if dem[C_WALLS] == zero:
            return ax, ay, az
        for axis in range(3):
            c = xi if axis == 0 else (yi if axis == 1 else zi)
            for side in range(2):
                d = c - dem[C_WALL_LO + axis] if side == 0 else dem[C_WALL_HI + axis] - c
                if d < ri:
                    inward = one if side == 0 else -one
                    gx, gy, gz = normal_contact(
                        inward if axis == 0 else zero, inward if axis == 1 else zero,
                        inward if axis == 2 else zero, d, -vxi, -vyi, -vzi, ri, dem, K_RS,
                        h_over_m)
                    ax, ay, az = ax + gx, ay + gy, az + gz
        return ax, ay, az

    @jit
    def rigid_fluid_at(k, sx, sv, sbody, bradius, bmass, fx, fv, f_start, fgrid_f, fgrid_i,
                       dem, half_dt, lane, lanes):
        """Force on sorted rigid particle k from the fluid particles (fluid grid,
        rigid_fluid_pair), cell rows lane, lane + lanes, ..."""
        if fx.shape[0] == 0:
            return zero, zero, zero
        xi, yi, zi = sx[k, 0], sx[k, 1], sx[k, 2]
        b = sbody[k]
        t_rad = bradius[b] + dem[C_RF]
        env = (xi, yi, zi, sv[k, 0], sv[k, 1], sv[k, 2], t_rad, fx, fv, dem,
               half_dt * (one / bmass[b] + dem[C_INV_MF]))
        return rigid_fluid_gather((zero, zero, zero), xi, yi, zi, t_rad, f_start, fgrid_f,
                                  fgrid_i, env, lane, lanes)

    @jit
    def rigid_contacts_at(k, sx, sv, sbody, spart, dyn_start, hashes, bflags, obox, bradius,
                          bmass, stx, strad, st_start, marks, fx, fv, f_start, fgrid_f,
                          fgrid_i, dem, half_dt, lane, lanes):
        """Total DEM force on sorted rigid particle k and the fluid's part of it (6 values),
        each kind of neighbour only where the body's broad-phase flag has it (other bodies
        only near its overlap box, obox; static particles only from a cell of the static
        marks); cell rows lane, lane + lanes, ... of each query."""
        b = sbody[k]
        flags = bflags[b]
        ax = zero
        ay = zero
        az = zero
        if flags == 0:
            return ax, ay, az, ax, ay, az
        if flags & BODY_R:
            ax, ay, az = rigid_rigid_at(k, sx, sv, sbody, spart, dyn_start, hashes, obox,
                                        bradius, bmass, dem, half_dt, ax, ay, az, lane, lanes)
        if flags & BODY_S:
            if near_static_cell(marks, hashes, sx[k, 0], sx[k, 1], sx[k, 2]):
                ax, ay, az = static_at(sx[k, 0], sx[k, 1], sx[k, 2], sv[k, 0], sv[k, 1],
                                       sv[k, 2], bradius[b], stx, strad, st_start, hashes,
                                       dem, K_RS, half_dt * (one / bmass[b]), ax, ay, az,
                                       lane, lanes)
            if lane == 0:  # once per particle, not once per thread of its group
                ax, ay, az = wall_at(sx[k, 0], sx[k, 1], sx[k, 2], sv[k, 0], sv[k, 1],
                                     sv[k, 2], bradius[b], dem, half_dt * (one / bmass[b]),
                                     ax, ay, az)
        ux = zero
        uy = zero
        uz = zero
        if flags & BODY_F:
            ux, uy, uz = rigid_fluid_at(k, sx, sv, sbody, bradius, bmass, fx, fv, f_start,
                                        fgrid_f, fgrid_i, dem, half_dt, lane, lanes)
        return ax + ux, ay + uy, az + uz, ux, uy, uz

    @jit
    def fluid_rigid_at(i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start, fgrid_f, fgrid_i,
                       dem, half_dt, lane, lanes):
        """Force on fluid particle i from the F-flagged bodies' particles (body_bin, by
        fluid-grid cell: fluid_rigid_pair), zero outside `box` (their union AABB); cell rows
        lane, lane + lanes, ..."""
        if not in_box(box, fx, i):
            return zero, zero, zero
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        rf = dem[C_RF]
        env = (xi, yi, zi, fv[i, 0], fv[i, 1], fv[i, 2], rf, bx, bv, brad, bbody, bmass, dem,
               half_dt)
        return fluid_rigid_gather((zero, zero, zero), xi, yi, zi, rf + dem[C_RMAX], b_start,
                                  fgrid_f, fgrid_i, env, lane, lanes)

    @jit
    def fluid_contacts_at(i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx,
                          strad, st_start, near_static, fgrid_f, fgrid_i, dem, half_dt, lane,
                          lanes):
        """DEM force on fluid particle i from rigid and from static particles (6 values);
        static ones only from fluid cells marked near one; cell rows lane, lane + lanes..."""
        ux, uy, uz = fluid_rigid_at(i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start,
                                    fgrid_f, fgrid_i, dem, half_dt, lane, lanes)
        tx = zero
        ty = zero
        tz = zero
        xi, yi, zi = fx[i, 0], fx[i, 1], fx[i, 2]
        ci, cj, ck = cell_coords(xi, yi, zi, fgrid_f, fgrid_i)
        c = linear_cell(ci, cj, ck, fgrid_i)
        if stx.shape[0] > 0 and c < near_static.shape[0] and near_static[c] != 0:
            tx, ty, tz = static_at(xi, yi, zi, fv[i, 0], fv[i, 1], fv[i, 2], dem[C_RF], stx,
                                   strad, st_start, hashes, dem, K_FS,
                                   half_dt * dem[C_INV_MF], tx, ty, tz, lane, lanes)
        return ux, uy, uz, tx, ty, tz

    @jit
    def fluid_contacts_listed(i, fx, fv, row, count, bx, bv, brad, bbody, bmass, sx, srad, dem,
                              half_dt):
        """fluid_contacts_at over the boundary list of fluid particle i (boundary_list.py:
        -(j + 1) body_bin row j, j + 1 row j of the static set `sx`, `srad` its gate read),
        the CPU form where every contact partner lies within h (dem_fluid_cpu checks the
        reaches): the same pairs, in the list's order instead of the hash grid's."""
        xi, yi, zi, vxi, vyi, vzi = fx[i, 0], fx[i, 1], fx[i, 2], fv[i, 0], fv[i, 1], fv[i, 2]
        rf = dem[C_RF]
        to_body = (xi, yi, zi, vxi, vyi, vzi, rf, bx, bv, brad, bbody, bmass, dem, half_dt)
        to_static = (xi, yi, zi, vxi, vyi, vzi, rf, sx, srad, dem, K_FS,
                     half_dt * dem[C_INV_MF])
        return listed_contacts_gather((zero, zero, zero, zero, zero, zero), row, count,
                                      to_body, to_static)

    return contact_force, rigid_contacts_at, fluid_contacts_at, fluid_contacts_listed


contact_force, rigid_contacts_at, fluid_contacts_at, fluid_contacts_listed = for_target(
    build, "cpu_exact")


@DEM_KERNEL
def rigid_contacts_cpu(sx, sv, sbody, spart, dyn_start, hashes, bflags, obox, bradius, bmass,
                       stx, strad, st_start, marks, fx, fv, f_start, fgrid_f, fgrid_i, dem,
                       step,
                       # outputs
                       pforce, pforce_fluid):
    """Total DEM force on each rigid particle (sorted slot k -> rigid_particle row), and
    separately the fluid's part of it: rigid_contacts_at over the flagged prefix
    (rigidgrid.flagged_rows), zero for the culled tail. Looping over every slot instead
    gave one thread the whole prefix (prange's equal static chunks: the prefix is the first
    ~22% of the slots at S4) and cost 0.13 ms at S4 in the culled slots' calls alone."""
    n_flagged = flagged_rows(dyn_start)
    for k in prange(n_flagged):
        p = spart[k]
        (pforce[p, 0], pforce[p, 1], pforce[p, 2], pforce_fluid[p, 0], pforce_fluid[p, 1],
         pforce_fluid[p, 2]) = rigid_contacts_at(
            k, sx, sv, sbody, spart, dyn_start, hashes, bflags, obox, bradius, bmass, stx,
            strad, st_start, marks, fx, fv, f_start, fgrid_f, fgrid_i, dem,
            np.float32(0.5) * step[S_DT], 0, 1)
    zero = np.float32(0.0)
    for k in prange(n_flagged, sx.shape[0]):  # culled: rigid_contacts_at's flags == 0
        p = spart[k]
        for d in range(3):
            pforce[p, d] = zero
            pforce_fluid[p, d] = zero


@DEM_KERNEL
def fluid_contacts_cpu(fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx, strad,
                       st_start, near_static, fgrid_f, fgrid_i, dem, step,
                       # outputs
                       a, f_rigid):
    """DEM acceleration of each fluid particle from rigid (F-flagged bodies inside `box`,
    their union AABB) and static particles, added to `a`; f_rigid gets the rigid part."""
    inv_m = dem[C_INV_MF]
    for i in prange(fx.shape[0]):
        ux, uy, uz, tx, ty, tz = fluid_contacts_at(
            i, fx, fv, box, bx, bv, brad, bbody, bmass, b_start, hashes, stx, strad,
            st_start, near_static, fgrid_f, fgrid_i, dem, np.float32(0.5) * step[S_DT], 0, 1)
        f_rigid[i, 0], f_rigid[i, 1], f_rigid[i, 2] = ux, uy, uz
        a[i, 0] += (ux + tx) * inv_m
        a[i, 1] += (uy + ty) * inv_m
        a[i, 2] += (uz + tz) * inv_m


def damper_mass_kg(body):
    """The per-body mass the DEM damper's half-step prediction divides by (h_over_m =
    dt/2 (1/m_a + 1/m_b), 1/m_b = 0 for static matter): body.mass_kg, and inf for a
    kinematic body (body.kinematic = 1: host-driven, contacts do not move it, so 1/m = 0 and
    a pair with it damps as m_eff = the other body's mass). Only the damper reads it."""
    mass, kinematic = body["mass_kg"].host, body["kinematic"].host
    if not kinematic.any():
        return mass
    return np.where(kinematic != 0, np.float32(np.inf), mass).astype(np.float32)


def dem_rigid_cpu(world, dt_s):
    """dem_rigid: the DEM force on every sorted rigid particle -> rigid_particle.force."""
    r = world.rigid
    f, srt, rp = world.fluid, world.tables["rigid_sorted"], world.tables["rigid_particle"]
    body, st = world.tables["body"], world.tables["static_particle"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    rigid_contacts_cpu(srt["x"].host, srt["v"].host, srt["body"].host, srt["particle"].host,
                       world.tables["rigid_grid"]["cell_start"].host,
                       gather.hash_grids(world), body["flags"].host,
                       body["overlap_box"].host, body["radius_m"].host, damper_mass_kg(body),
                       st["x"].host, st["radius_m"].host,
                       world.tables["static_grid"]["cell_start"].host, r.static_marks,
                       f["x"].host, f["v"].host, world.tables["fluid_grid"]["cell_start"].host,
                       fgrid_f, fgrid_i, r.packed, step_constants(world, dt_s), rp["force"].host,
                       rp["force_fluid"].host)


def dem_fluid_cpu(world, dt_s):
    """dem_fluid: the DEM acceleration of every fluid particle from rigid and static
    particles, added to fluid.a. Where the boundary density pass of this substep listed
    each fluid particle's boundary particles within h (systems/boundary_list.py) and every
    contact reach is inside h, the contacts come from that list; else from the grids."""
    from .boundary import fluid_static
    from .boundary_list import contacts_within_h, fluid_contacts_list_cpu, list_key
    r, f = world.rigid, world.fluid
    if len(f) == 0:
        return
    bins, body, st = world.tables["body_bin"], world.tables["body"], \
        world.tables["static_particle"]
    fgrid_f, fgrid_i = world.fluid_grid_spec.packed()
    args = (f["x"].host, f["v"].host, broadphase.narrow_box(world, "cpu"), bins["x"].host,
            bins["v"].host, bins["radius_m"].host, bins["body"].host, damper_mass_kg(body),
            world.tables["body_bin_grid"]["cell_start"].host, gather.hash_grids(world),
            st["x"].host, st["radius_m"].host, world.tables["static_grid"]["cell_start"].host,
            r.near_static, fgrid_f, fgrid_i, r.packed, step_constants(world, dt_s))
    bl = world.resources["boundary.neighbours"]
    if bl.built_from == list_key(world) and contacts_within_h(world):
        fluid_contacts_list_cpu(*args, r.near_static_h, fluid_static(world), bl.nbr, bl.count,
                                f["a"].host, f["f_rigid"].host)
    else:
        fluid_contacts_cpu(*args, f["a"].host, f["f_rigid"].host)


def _systems():
    from hetflow.scheduler import System
    from .cuda_path import cuda_path
    grids = ("rigid_grid.cell_start", "static_grid.cell_start", "fluid_grid.cell_start")
    bodies = ("body.flags", "body.radius_m", "body.mass_kg", "body.kinematic")
    statics = ("static_particle.x", "static_particle.radius_m")
    return (System("dem_rigid",
                   reads=("rigid_sorted.x", "rigid_sorted.v", "rigid_sorted.body",
                          "rigid_sorted.particle", "fluid.x", "fluid.v", "body.overlap_box")
                   + grids + bodies + statics,
                   writes=("rigid_particle.force", "rigid_particle.force_fluid"),
                   cpu=dem_rigid_cpu, cuda=cuda_path("dem_cuda", "dem_rigid_cuda"),
                   model=("rigid", "fluid_grid_spec", "params"),
                   doc="DEM forces on rigid particles from bodies, static and fluid particles, "
                       "eq. 12-13 (section 5.4)"),
            System("dem_fluid",
                   reads=("fluid.x", "fluid.v", "fluid.a", "narrow.box", "body_bin.x",
                          "body_bin.v", "body_bin.radius_m", "body_bin.body",
                          "body_bin_grid.cell_start", "static_grid.cell_start",
                          "body.mass_kg", "body.kinematic") + statics,
                   writes=("fluid.a", "fluid.f_rigid"), cpu=dem_fluid_cpu,
                   cuda=cuda_path("dem_cuda", "dem_fluid_cuda"),
                   model=("rigid", "fluid_grid_spec", "params"),
                   resources=("boundary.neighbours",),
                   doc="DEM forces on fluid particles from rigid and static particles, "
                       "eq. 12-13 (section 5.4)"))


DEM_RIGID, DEM_FLUID = _systems()
